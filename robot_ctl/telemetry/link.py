"""Whether a zenoh session reaches what it was told to connect to, followed over time.

zenoh retries a lost or unreached --zenoh-connect endpoint by itself, silently. `LinkWatch`
turns the session's view of its links into the few events a user must hear of: the endpoint
was not reached at start, the link was lost, the link is back (and after how long).

    watch = LinkWatch(session, ["tcp/192.168.1.10:7447"])
    while running:
        event = watch.poll()      # None, "unreached", "lost" or "back"
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Literal

import zenoh

from robot_ctl.telemetry.session import tcp_listener_at

UNREACHED_AFTER_S = 5.0  # a peer's endpoint still unreached this long after open is reported
LinkEvent = Literal["unreached", "lost", "back"]


class LinkWatch:
    """Follows whether `session` has a link towards its `connect` endpoints.

    A link is a router the session holds a transport to, or with `count_peers` a peer: any
    peer of a session that does not listen (a client), else only while something accepts TCP
    at one of `connect` (the peer may be one that connected to the session's own listen
    endpoint). Without `count_peers` only routers count: a monitor's direct link to a run
    ends with the run, which is the robot gone, not a lost route. With no `connect` endpoint
    nothing is followed.
    `unlinked_s` totals the seconds without a link after it was first made or first reported
    unreached.
    """

    def __init__(
        self,
        session: zenoh.Session,
        connect: Sequence[str],
        *,
        count_peers: bool = True,
        listening: bool = False,
        unreached_after_s: float = UNREACHED_AFTER_S,
    ) -> None:
        self.session = session
        self.connect = list(connect)
        self._count_peers = count_peers
        self.listening = listening  # the session also listens (monitors may be on it)
        self._opened = time.monotonic()
        self._unreached_after_s = unreached_after_s
        self.ever_linked = False
        self.reported_unreached = False
        self.lost_since: float | None = None  # when the link went (or the unreached report)
        self.last_outage_s = 0.0
        self._unlinked_s = 0.0

    def linked(self) -> bool:
        """Whether the session has a link now (asks zenoh)."""
        info = self.session.info
        if list(info.routers_zid()):
            return True
        if not self._count_peers or not list(info.peers_zid()):
            return False
        return not self.listening or any(tcp_listener_at(e) for e in self.connect)

    def poll(self, now: float | None = None) -> LinkEvent | None:
        """Call periodically; returns the event that just happened, if any.

        "unreached": no link UNREACHED_AFTER_S after open (said once); "lost": the link went;
        "back": a link came after "lost" or "unreached" (`last_outage_s` says how long it was
        missing).
        """
        if not self.connect:
            return None
        now = time.monotonic() if now is None else now
        linked = self.linked()
        if linked:
            if self.lost_since is None:
                self.ever_linked = True
                return None
            self.last_outage_s = now - self.lost_since
            self._unlinked_s += self.last_outage_s
            self.lost_since = None
            self.ever_linked = True
            return "back"
        if self.lost_since is not None:
            return None
        if self.ever_linked:
            self.lost_since = now
            return "lost"
        if not self.reported_unreached and now - self._opened >= self._unreached_after_s:
            self.reported_unreached = True
            self.lost_since = self._opened
            return "unreached"
        return None

    def unlinked_s(self, now: float | None = None) -> float:
        """Seconds without a link so far (s), counting an outage still going on."""
        now = time.monotonic() if now is None else now
        ongoing = now - self.lost_since if self.lost_since is not None else 0.0
        return self._unlinked_s + ongoing
