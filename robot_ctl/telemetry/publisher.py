"""Live telemetry of one robot: a telemetry thread publishes what the trial hands it.

The loop calls `publish(kind, payload)`, which only appends the already-encoded bytes to a
bounded in-memory queue and returns at once (about 0.2 µs: no lock, no thread wake-up). The
telemetry thread drains the queue every POLL_S and does the zenoh `put`s (50–80 µs each,
sometimes milliseconds); waking it per message instead cost the loop ~9 µs per call. When the
queue is full the message is dropped and counted; zenoh publishers use congestion control DROP,
so a slow subscriber never stalls anything.

While started, the publisher also holds the liveliness token `robotctl/<robot>/alive` and answers
queries on `robotctl/<robot>/info` with `info_payload` (robot config, gait, software version).

    with open_session(make_config()) as session:
        with TelemetryPublisher(session, "n8", info_bytes) as telemetry:
            telemetry.publish("cmd", messages.encode("cmd", body))
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from types import TracebackType

import zenoh

from robot_ctl.control.realtime import reset_to_normal
from robot_ctl.errors import UsageError
from robot_ctl.messages import KINDS
from robot_ctl.telemetry import keys

DEFAULT_QUEUE_SIZE = 4096
POLL_S = 0.002  # the telemetry thread drains the queue this often: adds at most 2 ms latency
_CLOSE_TIMEOUT_S = 5.0
NAMESAKE_TIMEOUT_S = 0.2  # how long the check for a live robot of the same name waits (s)


class TelemetryPublisher:
    """Publishes one robot's messages from a background thread; `publish` never blocks.

    session: an open zenoh.Session (the caller closes it, after this publisher). robot_name: a
    key-safe name (keys.validate_robot_name). info_payload: the bytes the `info` queryable answers
    with. queue_size: messages held before new ones are dropped. Call start() (or use `with`)
    before publishing, close() at the end: it publishes what is queued, then undeclares the
    publishers, the queryable and the liveliness token, in that order.
    """

    def __init__(
        self,
        session: zenoh.Session,
        robot_name: str,
        info_payload: bytes,
        queue_size: int = DEFAULT_QUEUE_SIZE,
    ) -> None:
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self.robot_name = keys.validate_robot_name(robot_name)
        self._session = session
        self._info_payload = bytes(info_payload)
        self._queue_size = queue_size
        self._queue: deque[tuple[str, bytes]] = deque()
        self._wake = threading.Event()
        self._closing = False
        self._accepting = False
        self._thread: threading.Thread | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._queryable: zenoh.Queryable | None = None
        self._token: zenoh.LivelinessToken | None = None
        self.published = 0
        self.dropped = 0
        self.put_errors = 0  # puts zenoh refused (a session closing under us)

    # -- lifecycle -----------------------------------------------------------------------------

    def start(self) -> TelemetryPublisher:
        """Declare the publishers, the `info` queryable and the liveliness token; start the
        telemetry thread. Returns self."""
        if self._thread is not None:
            raise RuntimeError("TelemetryPublisher already started")
        refuse_a_live_namesake(self._session, self.robot_name)
        json_encoding = zenoh.Encoding.APPLICATION_JSON
        try:
            for kind in KINDS:
                self._publishers[kind] = self._session.declare_publisher(
                    keys.data_key(self.robot_name, kind),
                    encoding=json_encoding,
                    congestion_control=zenoh.CongestionControl.DROP,
                    # Not express: messages come in bursts (the sidecar's 10 ms batches) and
                    # express ones each take a slot of zenoh's small transmit queue, so a burst
                    # was dropped under DROP (3–5 cmd of 1200 lost per 6 s run; batched: none).
                )
            self._queryable = self._session.declare_queryable(
                keys.info_key(self.robot_name), self._answer_info
            )
            self._token = self._session.liveliness().declare_token(keys.alive_key(self.robot_name))
        except BaseException:
            self._undeclare()
            raise
        self._thread = threading.Thread(
            target=self._run, name=f"telemetry-{self.robot_name}", daemon=True
        )
        self._accepting = True
        self._thread.start()
        return self

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Wait up to `timeout_s` s until some subscriber matches this robot's events; True if
        one does. A monitor that was waiting for the run connects as its listener opens, a few
        ms before the first event: without this wait it missed the `start` event."""
        publisher = self._publishers.get("event")
        if publisher is None:
            return False
        deadline = time.monotonic() + timeout_s
        # zenoh's stub types matching_status as bool; it is a MatchingStatus object.
        while not publisher.matching_status.matching:  # type: ignore[attr-defined]
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    def close(self, timeout_s: float = _CLOSE_TIMEOUT_S) -> None:
        """Publish what is queued, stop the thread, undeclare everything; safe to call twice."""
        self._accepting = False
        self._closing = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self._undeclare()

    def __enter__(self) -> TelemetryPublisher:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- the loop-side API ---------------------------------------------------------------------

    def publish(self, kind: str, payload: bytes) -> bool:
        """Queue one encoded message of `kind` for publication; never blocks.

        Returns False (and counts it in `dropped`) when the queue is full or the publisher is not
        started or already closed. Raises ValueError for an unknown kind (a programming error).
        """
        if kind not in self._publishers:
            if kind not in KINDS:
                raise ValueError(f"unknown message kind {kind!r}; expected one of {KINDS}")
            self.dropped += 1
            return False
        queue = self._queue
        if not self._accepting or len(queue) >= self._queue_size:
            self.dropped += 1
            return False
        queue.append((kind, payload))
        return True

    @property
    def queued(self) -> int:
        """Messages waiting for the telemetry thread."""
        return len(self._queue)

    # -- the telemetry thread ------------------------------------------------------------------

    def _run(self) -> None:
        reset_to_normal()
        queue = self._queue
        wake = self._wake
        publishers = self._publishers
        while True:
            closing = self._closing  # read before draining: what close() queued is sent too
            while queue:
                kind, payload = queue.popleft()
                try:
                    publishers[kind].put(payload)
                    self.published += 1
                except zenoh.ZError:
                    self.put_errors += 1
            if closing:
                return
            wake.wait(POLL_S)

    def _answer_info(self, query: zenoh.Query) -> None:
        with contextlib.suppress(zenoh.ZError):  # the querier went away: nothing to do
            query.reply(
                keys.info_key(self.robot_name),
                self._info_payload,
                encoding=zenoh.Encoding.APPLICATION_JSON,
            )

    def _undeclare(self) -> None:
        for publisher in self._publishers.values():
            with contextlib.suppress(zenoh.ZError):
                publisher.undeclare()
        self._publishers.clear()
        if self._queryable is not None:
            with contextlib.suppress(zenoh.ZError):
                self._queryable.undeclare()
            self._queryable = None
        if self._token is not None:
            with contextlib.suppress(zenoh.ZError):
                self._token.undeclare()
            self._token = None


def refuse_a_live_namesake(session: zenoh.Session, robot_name: str) -> None:
    """UsageError when another session already holds `robot_name`'s liveliness token: two runs
    (or a replay beside the live robot) of one name would merge into one view."""
    key = keys.alive_key(robot_name)
    try:
        replies = list(session.liveliness().get(key, timeout=NAMESAKE_TIMEOUT_S))
    except zenoh.ZError:
        return  # cannot tell: publish all the same
    if any(reply.ok is not None for reply in replies):
        raise UsageError(
            f"robot {robot_name!r} is already live on this zenoh network ({key} is held by "
            "another robotctl run or replay); nothing was started",
            "stop the other one, or give this robot a name of its own (`name:` in its robot "
            "YAML; `robotctl replay --robot NAME`)",
        )
