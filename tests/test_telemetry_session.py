"""zenoh session configuration: local-only defaults, flags, config files, auth files, closing."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from ports import free_port

from robot_ctl.errors import ConfigError, UsageError
from robot_ctl.telemetry import session as zs


def value(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))


def test_default_is_local_only() -> None:
    config = zs.make_config()
    assert value(config, "mode") == "peer"
    assert value(config, "scouting/multicast/enabled") is False
    assert value(config, "scouting/gossip/enabled") is False
    assert value(config, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert value(config, "connect/endpoints") == []


def test_connect_only_listens_nowhere_and_flags_override() -> None:
    config = zs.make_config(connect=["tcp/127.0.0.1:9000"])
    assert value(config, "listen/endpoints") == []
    assert value(config, "connect/endpoints") == ["tcp/127.0.0.1:9000"]
    config = zs.make_config(listen=["tcp/0.0.0.0:7448", "tcp/[::1]:7449"], mode="client")
    assert value(config, "listen/endpoints") == ["tcp/0.0.0.0:7448", "tcp/[::1]:7449"]
    assert value(config, "mode") == "client"


@pytest.mark.parametrize(
    ("endpoint", "why"),
    [
        ("tcp/127.0.0.1", "HOST:PORT"),
        ("127.0.0.1:7447", "not a zenoh endpoint"),
        ("tcp/127.0.0.1:99999", "PORT 1..65535"),
        ("tcp/127.0.0.1:0", "port 0 lets the system pick a port"),
        ("tcp/:7447", "HOST:PORT"),
        ("bogus/127.0.0.1:7447", "unknown protocol"),
        ("tcp/[::1:7447", "unbalanced"),
        ("tcp//127.0.0.1:7447", "contains '/'"),
    ],
)
def test_bad_endpoints_name_the_flag(endpoint: str, why: str) -> None:
    with pytest.raises(UsageError, match=why) as err:
        zs.make_config(listen=[endpoint])
    assert "--zenoh-listen" in str(err.value)
    with pytest.raises(UsageError, match="--zenoh-connect"):
        zs.make_config(connect=[endpoint])


def test_port_0_in_a_config_file_is_refused_as_from_the_flags(tmp_path: Path) -> None:
    """review29M 11: `run --zenoh-config F` with `listen: tcp/127.0.0.1:0` in F ran, on a port
    no monitor could find; the same endpoint given as a flag is refused."""
    file = tmp_path / "zero.json5"
    file.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:0"] } }')
    with pytest.raises(UsageError) as err:
        zs.make_config(config_file=file)
    assert f"--zenoh-config {file}: listen/endpoints 'tcp/127.0.0.1:0': port 0" in str(err.value)
    given = f"tcp/127.0.0.1:{free_port()}"  # the flag replaces the file's endpoints: fine
    config = zs.make_config(listen=[given], config_file=file)
    assert value(config, "listen/endpoints") == [given]


def test_listening_where_it_connects_is_refused_naming_both_flags(tmp_path: Path) -> None:
    """audit19_telemetry 2: the run talked to itself and then blamed a router's --auth."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(UsageError, match="connect to itself") as err:
        zs.make_config(listen=[endpoint], connect=[endpoint])
    assert endpoint in err.value.message
    assert "--zenoh-connect" in err.value.fix and "--zenoh-listen" in err.value.fix
    config = tmp_path / "own.json5"  # the same from a config file
    config.write_text(f'{{ listen: {{ endpoints: ["{endpoint}"] }} }}')
    with pytest.raises(UsageError, match="connect to itself"):
        zs.make_config(connect=[endpoint], config_file=config)


def test_a_run_monitor_or_replay_in_router_mode_is_refused(tmp_path: Path) -> None:
    """audit19_telemetry 3: a run in router mode took its monitors' link down when it ended,
    and they showed the robot UNKNOWN, never GONE."""
    config = tmp_path / "router_mode.json5"
    config.write_text('{ mode: "router", scouting: { multicast: { enabled: false } } }')
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    for role in ("robot", "viewer"):
        flags = argparse.Namespace(
            zenoh_listen=[endpoint], zenoh_connect=None, zenoh_config=str(config)
        )
        with pytest.raises(ConfigError, match='mode "router" is for `robotctl router`') as err:
            zs.config_from_args(flags, role)  # type: ignore[arg-type]
        assert 'mode: "peer"' in err.value.fix
    flags = argparse.Namespace(
        zenoh_listen=[endpoint], zenoh_connect=None, zenoh_config=str(config)
    )
    assert zs.mode_of(zs.config_from_args(flags, "router")) == "router"


def test_slash_in_host_shows_the_right_form() -> None:
    with pytest.raises(UsageError) as err:
        zs.make_config(connect=["tcp//127.0.0.1:27447"])
    assert "--zenoh-connect 'tcp//127.0.0.1:27447'" in str(err.value)
    assert "tcp/HOST:PORT" in err.value.fix


def test_connecting_without_listening_is_a_client_else_a_peer() -> None:
    assert value(zs.make_config(connect=["tcp/127.0.0.1:9000"]), "mode") == "client"
    both = zs.make_config(listen=["tcp/127.0.0.1:9001"], connect=["tcp/127.0.0.1:9000"])
    assert value(both, "mode") == "peer"
    assert value(zs.make_config(), "mode") == "peer"
    assert value(zs.make_config(connect=["tcp/127.0.0.1:9000"], mode="peer"), "mode") == "peer"
    robot = zs.config_from_args(parse(["--zenoh-connect", "tcp/127.0.0.1:9"]), role="robot")
    assert value(robot, "mode") == "client"
    assert value(zs.config_from_args(parse([]), role="viewer"), "mode") == "client"
    listening_viewer = zs.config_from_args(parse(["--zenoh-listen", "tcp/127.0.0.1:9"]), "viewer")
    assert value(listening_viewer, "mode") == "peer"
    assert value(listening_viewer, "connect/endpoints") == []


def test_bad_mode_is_refused() -> None:
    with pytest.raises(UsageError, match="mode"):
        zs.make_config(mode="broker")


def test_config_file_errors_name_the_flag(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"--zenoh-config .*no such file"):
        zs.make_config(config_file=tmp_path / "missing.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'peer', listen: { endpoints: [")
    with pytest.raises(ConfigError, match=r"--zenoh-config .*not a valid zenoh config"):
        zs.make_config(config_file=bad)
    unknown = tmp_path / "unknown.json5"
    unknown.write_text("{ mode: 'peer', listn: {} }")
    with pytest.raises(ConfigError, match="unknown field") as err:
        zs.make_config(config_file=unknown)
    # zenoh's serde error as a line, not Rust's debug text `Message { msg: ..., location: ...}`
    assert "line 1, column" in err.value.message and "Message {" not in err.value.message
    assert "location" not in err.value.message
    text = tmp_path / "cfg.txt"
    text.write_text("{}")
    with pytest.raises(ConfigError, match=r"\.json5"):
        zs.make_config(config_file=text)


def test_config_file_messages_say_what_is_wrong(tmp_path: Path) -> None:
    truncated = tmp_path / "truncated.json5"
    truncated.write_text('{ mode: "client",\n  connect: { endpoints: [')
    with pytest.raises(ConfigError) as err:
        zs.make_config(config_file=truncated)
    message = str(err.value)
    assert "line 2, column 26: expected array, boolean, null, number, object, or string" in message
    assert "connect: { endpoints: [" in message and "^" in message
    half_auth = tmp_path / "half_auth.json5"
    half_auth.write_text('{ mode: "client", transport: { auth: { usrpwd: { user: "alice" } } } }')
    with pytest.raises(ConfigError) as err:
        zs.make_config(config_file=half_auth)
    message = str(err.value)
    assert "transport.auth.usrpwd has a user but no password" in message
    assert len(message) < 300, "no dump of the whole config"
    folder = tmp_path / "lab.json5"
    folder.mkdir()
    with pytest.raises(ConfigError, match="is a directory"):
        zs.make_config(config_file=folder)
    with pytest.raises(ConfigError, match="empty file name"):
        zs.make_config(config_file="")
    array = tmp_path / "array.json5"  # zenoh said "expected An hex string of 1-16 bytes"
    array.write_text("// lab\n[1, 2, 3]\n")
    with pytest.raises(
        ConfigError, match=r"it must hold one object, \{ \.\.\. \}, but starts with '\['"
    ):
        zs.make_config(config_file=array)


def test_config_file_is_the_base_and_flags_override_its_endpoints(tmp_path: Path) -> None:
    file = tmp_path / "lab.json5"
    file.write_text(
        """{
          // a lab config: a client of the lab router
          mode: "client",
          connect: { endpoints: ["tcp/127.0.0.1:7500"] },
          scouting: { multicast: { enabled: false } },
        }"""
    )
    config = zs.make_config(config_file=file)
    assert value(config, "mode") == "client"
    assert value(config, "connect/endpoints") == ["tcp/127.0.0.1:7500"]
    config = zs.make_config(connect=["tcp/127.0.0.1:7600"], config_file=file)
    assert value(config, "connect/endpoints") == ["tcp/127.0.0.1:7600"]
    assert value(config, "mode") == "client"


def parse(argv: list[str], aliases: tuple[str, ...] = ()) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    zs.add_zenoh_flags(parser, listen_aliases=aliases)
    return parser.parse_args(argv)


def test_roles_pick_their_defaults() -> None:
    robot = zs.config_from_args(parse([]), role="robot")
    assert value(robot, "listen/endpoints") == [zs.DEFAULT_ENDPOINT]
    viewer = zs.config_from_args(parse([]), role="viewer")
    assert value(viewer, "listen/endpoints") == []
    assert value(viewer, "connect/endpoints") == [zs.DEFAULT_ENDPOINT]
    viewer = zs.config_from_args(parse(["--zenoh-connect", "tcp/127.0.0.1:9"]), role="viewer")
    assert value(viewer, "connect/endpoints") == ["tcp/127.0.0.1:9"]
    router = zs.config_from_args(parse(["--listen", "tcp/127.0.0.1:9"], ("--listen",)), "router")
    assert value(router, "mode") == "router"
    assert value(router, "listen/endpoints") == ["tcp/127.0.0.1:9"]
    assert value(router, "scouting/multicast/enabled") is False


def test_open_session_always_closes() -> None:
    config = zs.make_config(listen=[f"tcp/127.0.0.1:{free_port()}"])
    with zs.open_session(config) as session:
        assert not session.is_closed()
    assert session.is_closed()
    with pytest.raises(RuntimeError, match="boom"), zs.open_session(config) as session:
        raise RuntimeError("boom")
    assert session.is_closed()


@pytest.mark.slow  # waits out zenoh's close timeout after a stalled peer: 10-14 s
def test_a_session_whose_router_stalled_closes_with_a_warning_not_an_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """audit19_telemetry 1: a suspended router made zenoh's close time out (~10 s) and raise,
    which lost the recording process's summary: `run` then called a finished trial file
    unfinished and exited 8, with a traceback."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "robot_ctl", "router", "--listen", endpoint],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        config = zs.make_config(connect=[endpoint], mode="client")
        deadline = time.monotonic() + 20
        while True:  # the router takes a few seconds to listen
            try:
                with socket.create_connection(("127.0.0.1", int(endpoint.rsplit(":", 1)[1]))):
                    break
            except OSError:
                assert time.monotonic() < deadline, "the router never listened"
                time.sleep(0.2)
        with zs.open_session(config) as session:
            publisher = session.declare_publisher("robotctl/test/cmd")
            os.kill(router.pid, signal.SIGSTOP)
            for _ in range(4000):  # fill the link the stalled router no longer reads
                publisher.put(b"x" * 10_000)
            time.sleep(1.0)
        # zenoh's close timeout races the router's lease (both ~10 s): the close raised in 2 of 3
        # runs here before the fix, and closes cleanly otherwise. Either way: no error.
        err = capsys.readouterr().err
        assert err == "" or "the zenoh session did not close cleanly" in err, err
    finally:
        os.kill(router.pid, signal.SIGKILL)
        router.wait()


def test_a_close_that_zenoh_gives_up_on_is_one_warning_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The stalled-router test above cannot force zenoh's close timeout (it races the lease);
    this session's close always raises what zenoh raises then."""

    class TimingOut:
        def close(self) -> None:
            raise zenoh.ZError("close operation timed out! at zenoh/src/api/builders/close.rs:135.")

    zs.close_session(TimingOut())  # type: ignore[arg-type]
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("robotctl: warning: the zenoh session did not close cleanly (")
    assert "close operation timed out" in line and line.endswith("nothing is lost")


def test_address_in_use_is_a_usage_error_with_a_fix() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zs.open_session(zs.make_config(listen=[endpoint])):
        second = zs.make_config(listen=[endpoint])
        with pytest.raises(UsageError, match=endpoint) as err, zs.open_session(second):
            pass  # pragma: no cover
        assert "--zenoh-listen" in err.value.fix and "--zenoh-connect" in err.value.fix


def test_client_that_cannot_connect_fails_fast_with_a_fix() -> None:
    config = zs.make_config(connect=[f"tcp/127.0.0.1:{free_port()}"], mode="client")
    config.insert_json5("connect/timeout_ms", "300")
    with (
        pytest.raises(UsageError, match="cannot open the zenoh session") as err,
        zs.open_session(config),
    ):
        pass  # pragma: no cover
    assert "robotctl router" in err.value.fix


def test_read_auth_file(tmp_path: Path) -> None:
    file = tmp_path / "users.txt"
    file.write_text("# lab users\n\nalice:secret\n  bob : pass:with:colons  \n")
    assert zs.read_auth_file(file) == {"alice": "secret", "bob": "pass:with:colons"}


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("alice\n", "line 1: expected user:password"),
        ("# c\nalice:\n", "line 2: expected user:password"),
        (":pw\n", "line 1"),
        ("al ice:pw\n", "contains a space"),
        ("a:1\na:2\n", "appears twice"),
        ("# only comments\n", "no user:password line"),
    ],
)
def test_bad_auth_files_name_file_and_line(tmp_path: Path, text: str, why: str) -> None:
    file = tmp_path / "users.txt"
    file.write_text(text)
    with pytest.raises(ConfigError, match=why) as err:
        zs.read_auth_file(file)
    assert "--auth" in str(err.value)


def test_missing_auth_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"--auth .*cannot read"):
        zs.read_auth_file(tmp_path / "nope.txt")
    with pytest.raises(ConfigError, match=r"--auth '': empty file name"):
        zs.read_auth_file("")
    with pytest.raises(ConfigError, match="is a directory"):
        zs.read_auth_file(tmp_path)


def test_unreachable_reason_tells_nothing_there_from_a_refusal() -> None:
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        busy = f"tcp/127.0.0.1:{listener.getsockname()[1]}"
        nobody = f"tcp/127.0.0.1:{free_port()}"
        assert "nothing accepts connections" in zs.unreachable_reason([nobody])
        # A run had been told to "start robotctl run ... there": itself (review29M 16).
        assert (
            f"start `robotctl router --listen {nobody}` there (or the robot's run with "
            f"--zenoh-listen {nobody})"
        ) in zs.unreachable_reason([nobody])
        refused = zs.unreachable_reason([nobody, busy])
        assert f"{busy} accepts connections but refused" in refused and "--auth" in refused
        assert "check the user/password" in zs.unreachable_reason([busy], has_credentials=True)
        unknown = zs.unreachable_reason([busy], open_failed=False)  # a peer retrying silently
        assert "either it refuses this one" in unknown and "it is not zenoh" in unknown


def test_a_router_given_a_config_without_listen_endpoints_listens_on_loopback_only(
    tmp_path: Path,
) -> None:
    """zenoh's own router default is every interface; the README's client config file (which
    names only where to connect) must not open a router to the LAN."""
    client = tmp_path / "client.json5"
    client.write_text(
        "// a client: it does not listen\n"
        '{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7450"] },\n'
        "  scouting: { multicast: { enabled: false, listen: false },\n"
        "              gossip: { enabled: false } } }\n"
    )
    flags = argparse.Namespace(zenoh_listen=None, zenoh_connect=None, zenoh_config=str(client))
    config = zs.config_from_args(flags, "router")
    assert zs.endpoints(config, "listen") == [zs.DEFAULT_ENDPOINT]
    port = free_port()
    listening = tmp_path / "router.json5"
    listening.write_text(f'{{ listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }} }}\n')
    flags.zenoh_config = str(listening)
    assert zs.endpoints(zs.config_from_args(flags, "router"), "listen") == [f"tcp/127.0.0.1:{port}"]


def test_an_endpoint_given_twice_is_one_endpoint() -> None:
    """`--zenoh-listen EP --zenoh-listen EP` once failed as "another process already listens
    there": the session tried to listen on EP twice."""
    ep = "tcp/127.0.0.1:17447"
    config = zs.make_config(listen=[ep, ep], connect=[ep.replace("17447", "17448")] * 2)
    assert zs.endpoints(config, "listen") == [ep]
    assert zs.endpoints(config, "connect") == ["tcp/127.0.0.1:17448"]


def test_an_endpoint_that_accepts_tcp_but_never_speaks_zenoh_is_named_after_2_s() -> None:
    """zenoh's own 10 s handshake limit held a monitor and a run that long, and the message
    then guessed a router's --auth."""
    with socket.socket() as mute:
        mute.bind(("127.0.0.1", 0))
        mute.listen(4)  # the kernel accepts; nothing ever answers
        endpoint = f"tcp/127.0.0.1:{mute.getsockname()[1]}"
        config = zs.make_config(connect=[endpoint])
        assert value(config, "transport/unicast/open_timeout") == 2000
        began = time.monotonic()
        with pytest.raises(UsageError) as caught, zs.open_session(config):
            pass
        waited = time.monotonic() - began
    assert 1.6 <= waited < 9.0, waited
    assert f"{endpoint} accepts TCP connections but did not answer as zenoh within 2 s" in (
        caught.value.fix
    ), caught.value.fix
    assert "--auth" not in caught.value.fix


def test_a_program_that_closes_the_connection_is_not_only_blamed_on_credentials() -> None:
    """Another program that accepts and closes at once (an HTTP server, say) read as a router's
    --auth refusal only: "needs transport.auth.usrpwd user and password" (review23 README)."""
    with socket.socket() as closer:
        closer.bind(("127.0.0.1", 0))
        closer.listen(4)
        endpoint = f"tcp/127.0.0.1:{closer.getsockname()[1]}"
        stop = threading.Event()

        def close_each() -> None:
            closer.settimeout(0.1)
            while not stop.is_set():
                with contextlib.suppress(OSError):
                    connection, _ = closer.accept()
                    connection.close()

        thread = threading.Thread(target=close_each, daemon=True)
        thread.start()
        try:
            config = zs.make_config(connect=[endpoint])
            with pytest.raises(UsageError) as caught, zs.open_session(config):
                pass
        finally:
            stop.set()
            thread.join(2)
    fix = caught.value.fix
    assert f"{endpoint} accepts connections but refused the zenoh session" in fix, fix
    assert "--auth" in fix and "it is not zenoh (another program" in fix, fix
