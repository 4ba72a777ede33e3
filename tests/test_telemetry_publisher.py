"""TelemetryPublisher over real zenoh sessions on loopback (no multicast, no gossip)."""

from __future__ import annotations

import queue
import time
from collections.abc import Iterator
from types import SimpleNamespace

import pytest
import zenoh
from ports import free_port
from waiting import wait_for

from robot_ctl import messages
from robot_ctl.cli.run import _print_sidecar_problems
from robot_ctl.errors import UsageError
from robot_ctl.telemetry import keys
from robot_ctl.telemetry.publisher import TelemetryPublisher
from robot_ctl.telemetry.session import make_config, open_session

INFO = b'{"robot":"n8","gait":"body60","version":"0.1.0"}'


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """A robot-side session listening on a free loopback port and a viewer connected to it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        open_session(make_config(listen=[endpoint])) as robot,
        open_session(make_config(connect=[endpoint])) as viewer,
    ):
        assert wait_for(lambda: bool(viewer.info.peers_zid()))
        yield robot, viewer


def test_messages_arrive_byte_identical_with_liveliness_and_info(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    robot, viewer = sessions
    data: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    alive: queue.SimpleQueue[tuple[str, bool]] = queue.SimpleQueue()
    viewer.declare_subscriber(
        keys.data_pattern("n8"), lambda s: data.put((str(s.key_expr), s.payload.to_bytes()))
    )
    viewer.liveliness().declare_subscriber(
        keys.alive_pattern(),
        lambda s: alive.put((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
        history=True,
    )
    telemetry = TelemetryPublisher(robot, "n8", INFO).start()
    try:
        assert alive.get(timeout=5) == ("robotctl/n8/alive", True)
        replies = list(viewer.get(keys.info_pattern(), timeout=2))
        assert [(str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in replies] == [
            ("robotctl/n8/info", INFO)
        ]
        assert str(replies[0].ok.encoding) == "application/json"  # as the data keys
        time.sleep(0.2)  # let the subscriber's declaration reach the publisher's session
        sent = [
            ("cmd", messages.encode("cmd", {"tick": 1, "phase": 0.1, "cycle": 0.0})),
            ("loop", messages.encode("loop", {"ticks": 1, "hz": 200.0, "overruns": 0})),
            ("event", messages.encode("event", {"kind": "start", "reason": "test"})),
        ]
        for kind, payload in sent:
            assert telemetry.publish(kind, payload) is True
        got = [data.get(timeout=5) for _ in sent]
        assert sorted(got) == sorted((f"robotctl/n8/{k}", p) for k, p in sent)
    finally:
        telemetry.close()
    assert alive.get(timeout=5) == ("robotctl/n8/alive", False)
    assert list(viewer.get(keys.info_pattern(), timeout=0.5)) == []
    assert telemetry.published == 3 and telemetry.dropped == 0


def test_publish_never_blocks_and_counts_drops(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    robot, _viewer = sessions
    payload = messages.encode("cmd", {"tick": 0, "goal_rad": [0.0] * 24})
    telemetry = TelemetryPublisher(robot, "n8", INFO, queue_size=1)
    assert telemetry.publish("cmd", payload) is False  # not started: dropped, not raised
    with telemetry:
        accepted = sum(telemetry.publish("cmd", payload) for _ in range(5000))
    assert telemetry.publish("cmd", payload) is False  # closed
    assert 0 < accepted < 5000
    assert telemetry.dropped == 5000 - accepted + 2
    assert telemetry.published == accepted  # close() flushed everything queued
    with pytest.raises(ValueError, match="unknown message kind"):
        telemetry.publish("bogus", payload)


def test_close_flushes_queued_messages_to_the_subscriber(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    robot, viewer = sessions
    received: list[bytes] = []
    viewer.declare_subscriber("robotctl/n8/event", lambda s: received.append(s.payload.to_bytes()))
    time.sleep(0.2)
    with TelemetryPublisher(robot, "n8", INFO) as telemetry:
        stop = messages.encode("event", {"kind": "stop", "reason": "end of trial"})
        telemetry.publish("event", stop)
    assert wait_for(lambda: received == [stop])


def test_bad_robot_name_is_refused(sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    robot, _ = sessions
    with pytest.raises(UsageError, match="cannot be used in a zenoh key"):
        TelemetryPublisher(robot, "my robot", INFO)


def test_a_put_zenoh_refuses_is_counted_and_run_says_so(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A put that fails (the session closing under the publisher) was counted in a field
    nothing read (review25B): the summary now carries it and `run` warns."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(make_config(listen=[endpoint])) as session:
        telemetry = TelemetryPublisher(session, "n8", INFO).start()
        telemetry.publish("cmd", messages.encode("cmd", {"tick": 1, "phase": 0.1, "cycle": 0.0}))
        assert wait_for(lambda: telemetry.published == 1)
        session.close()
        telemetry.publish("cmd", messages.encode("cmd", {"tick": 2, "phase": 0.2, "cycle": 0.0}))
        assert wait_for(lambda: telemetry.put_errors == 1)
        telemetry.close()
    link = SimpleNamespace(
        gone=None, lost=0, summary={"telemetry": {"published": 1, "put_errors": 1}}
    )
    _print_sidecar_problems(link, recording=True)  # type: ignore[arg-type]
    assert "zenoh refused to send 1 live telemetry messages" in capsys.readouterr().err
