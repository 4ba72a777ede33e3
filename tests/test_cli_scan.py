"""`robotctl scan` end to end: the real driver against the virtual U2D2, output and exit codes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from pathlib import Path

import dynamixel_sdk as sdk
import pytest

from robot_ctl.cli import main
from robot_ctl.cli.scan import scan_bus
from robot_ctl.cli.servo_ids import parse_id_ranges
from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.hal import port_discovery
from robot_ctl.hal.errors import PING_ONLY_FIX, BusTimeout, PingOnly, PortGone
from sim_backend.faults import FaultInjector
from sim_backend.loopback import LoopbackBus
from sim_backend.protocol1 import Instruction
from sim_backend.servo_model import AX12AServo
from sim_backend.virtual_u2d2 import VirtualU2D2

LATENCY = ["--latency-ms", "10"]  # tolerate a loaded test machine (timeout 22 ms, see contract)


@pytest.fixture
def u2d2() -> Iterator[VirtualU2D2]:
    """Servos 1, 2 and 5; servo 5 runs firmware 23 and is warmer."""
    servos = {1: AX12AServo(1), 2: AX12AServo(2), 5: AX12AServo(5, firmware=23)}
    servos[5].set_temperature(45.0)
    with VirtualU2D2(servos=servos, faults=FaultInjector()) as device:
        yield device


def scan(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """Run `robotctl scan ARGS`; (exit code, stdout, stderr)."""
    code = main(["scan", *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_json_lists_every_servo_with_the_documented_keys(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = scan(capsys, "--port", u2d2.port_path, "--ids", "0-8", "--json", *LATENCY)
    assert code == ExitCode.OK
    rows = json.loads(out)
    assert [row["id"] for row in rows] == [1, 2, 5]
    for row in rows:
        assert {"id", "model", "firmware", "voltage_v", "temperature_c"} <= set(row)
        assert row["model"] == 12
        assert row["voltage_v"] == 11.2
        assert row["alarms"] == []
    assert [row["firmware"] for row in rows] == [24, 24, 23]
    assert rows[0]["temperature_c"] == 32.0
    assert rows[2]["temperature_c"] == 45.0


def test_human_table_has_a_row_per_servo(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = scan(capsys, "--port", u2d2.port_path, "--ids", "1-5", *LATENCY)
    assert code == ExitCode.OK
    lines = out.strip().splitlines()
    assert lines[0].split()[:5] == ["id", "model", "firmware", "voltage", "temp"]
    assert [line.split()[0] for line in lines[1:]] == ["1", "2", "5"]
    assert "AX-12A" in lines[1] and "11.2 V" in lines[1] and "32 °C" in lines[1]


def test_scan_shows_which_servos_hold_torque(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """review29B 2: after a run killed mid-trial the servos hold torque, and scan had no way
    to show it."""
    u2d2.servos[2].write_memory(24, b"\x01")  # Torque Enable, as a killed run leaves it
    code, out, _ = scan(capsys, "--port", u2d2.port_path, "--ids", "1-5", "--json", *LATENCY)
    assert code == ExitCode.OK
    assert {row["id"]: row["torque_on"] for row in json.loads(out)} == {
        1: False,
        2: True,
        5: False,
    }
    code, out, _ = scan(capsys, "--port", u2d2.port_path, "--ids", "1-5", *LATENCY)
    lines = out.strip().splitlines()
    assert lines[0].split()[5] == "torque"
    assert [line.split()[-3] for line in lines[1:]] == ["off", "on", "off"]


def test_scan_reads_each_servos_position_for_its_zero_offset(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """review29W 1: no command read a joint's position, so a builder could not calibrate
    zero_offset_ticks (a joint held at its neutral pose, torque off: that reading)."""
    code, out, _ = scan(capsys, "--port", u2d2.port_path, "--ids", "1-5", "--json", *LATENCY)
    assert code == ExitCode.OK
    rows = {row["id"]: row["position_ticks"] for row in json.loads(out)}
    assert rows == {i: u2d2.servos[i].present_position for i in (1, 2, 5)}
    code, out, _ = scan(capsys, "--port", u2d2.port_path, "--ids", "1-5", *LATENCY)
    lines = out.strip().splitlines()
    assert lines[0].split()[6] == "position"
    assert [int(line.split()[-2]) for line in lines[1:]] == [rows[i] for i in (1, 2, 5)]


def test_no_servo_found_prints_an_empty_list_and_exits_bus(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = scan(capsys, "--port", u2d2.port_path, "--ids", "10-12", "--json", *LATENCY)
    assert code == ExitCode.BUS
    assert json.loads(out) == []
    assert "no servo answered" in err and "fix:" in err


def test_a_servo_in_alarm_is_listed_with_its_alarms_and_exits_alarm(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    u2d2.faults.set_error_bits(2, 0x24)
    code, out, err = scan(capsys, "--port", u2d2.port_path, "--ids", "1-2", "--json", *LATENCY)
    assert code == ExitCode.ALARM
    rows = {row["id"]: row for row in json.loads(out)}
    assert rows[2]["alarms"] == ["overheating", "overload"]
    assert rows[2]["voltage_v"] == 11.2  # the values still come through
    assert rows[1]["alarms"] == []
    # Exit 6 says why on stderr, with the fix (audit20_bus 4: it said nothing).
    assert "servo 2 reports alarm: overheating, overload" in err and "11.2 V" in err, err
    assert "fix: free the jammed joint" in err and "servo 1" not in err, err


def test_corrupt_replies_in_a_row_are_reported_and_exit_bus(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    u2d2.faults.corrupt_replies(count=1000, servo_id=5)
    code, out, err = scan(capsys, "--port", u2d2.port_path, "--ids", "1-5", "--json", *LATENCY)
    assert code == ExitCode.BUS
    assert [row["id"] for row in json.loads(out)] == [1, 2]
    assert "id 5:" in err and "corrupt" in err and "3 tries" in err
    assert "two servos probably share this id" in err and "firmware set-id" in err
    assert "error: 1 id(s) gave only unusable replies (above), so they are not in the list" in err


def factory_reset(u2d2: VirtualU2D2, servo_id: int) -> None:
    """Send RESET to `servo_id` through the port: it becomes a factory-default servo, id 1."""
    port = sdk.PortHandler(u2d2.port_path)
    assert port.openPort()
    try:
        sdk.PacketHandler(1.0).factoryReset(port, servo_id)
    finally:
        port.closePort()


def test_two_servos_sharing_an_id_exit_bus_naming_the_id_and_the_fix(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """A RESET turned servo 5 into a second id 1: once scan listed one healthy servo 1, exit 0."""
    factory_reset(u2d2, 5)
    code, out, err = scan(capsys, "--port", u2d2.port_path, "--ids", "0-8", "--json", *LATENCY)
    assert code == ExitCode.BUS
    assert [row["id"] for row in json.loads(out)] == [2]
    assert "robotctl scan: id 1: " in err and "two servos probably share this id" in err
    assert "connect the servos one at a time" in err and "robotctl firmware set-id" in err


def test_a_bus_of_only_garbled_replies_does_not_say_nothing_answered(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Two new servos on id 1 and nothing else: once 'no servo answered ... try the other baud
    rates', which sent the user the wrong way."""
    with VirtualU2D2(servos={1: AX12AServo(1), 101: AX12AServo(1)}) as u2d2:
        code, out, err = scan(capsys, "--port", u2d2.port_path, "--ids", "0-3", "--json", *LATENCY)
    assert code == ExitCode.BUS and json.loads(out) == []
    assert "no servo answered cleanly" in err and "other baud rates" not in err
    assert "id 1: " in err and "two servos probably share this id" in err


def test_one_corrupt_reply_is_line_noise_and_is_retried(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    u2d2.faults.corrupt_replies(count=1, servo_id=5)
    code, out, err = scan(capsys, "--port", u2d2.port_path, "--ids", "1-5", "--json", *LATENCY)
    assert code == ExitCode.OK, err
    assert [row["id"] for row in json.loads(out)] == [1, 2, 5]


def test_one_lost_reply_is_neither_a_missing_servo_nor_status_return_level_0(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """Once told to run `firmware apply` for a reply lost on the line or read late over USB."""
    u2d2.faults.drop_replies(count=1, servo_id=5)
    code, out, err = scan(capsys, "--port", u2d2.port_path, "--ids", "1-5", "--json", *LATENCY)
    assert code == ExitCode.OK, err
    assert [row["id"] for row in json.loads(out)] == [1, 2, 5]
    assert "Status Return Level" not in err


class FlakyPings(LoopbackBus):
    """Servo 2's first ping is lost; servo 3's first probe reads as PING-only (its READs lost)."""

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.pinged: list[int] = []

    def ping(self, servo_id: int):  # type: ignore[no-untyped-def]
        self.pinged.append(servo_id)
        if self.pinged.count(servo_id) == 1 and servo_id == 2:
            raise BusTimeout("servo 2 did not answer PING", servo_id=2)
        if self.pinged.count(servo_id) == 1 and servo_id == 3:
            raise PingOnly("servo 3 answers PING but not READ", PING_ONLY_FIX, servo_id=3)
        return super().ping(servo_id)


def test_a_ping_lost_once_or_one_ping_only_probe_is_line_noise_not_a_finding() -> None:
    """Audit 17: on a lossy line servos were missing from the list, and three were said to be
    at Status Return Level 0 (`firmware apply`) when only their READ replies had been lost."""
    with FlakyPings(ids=[1, 2, 3]) as bus:
        report = scan_bus(bus, [1, 2, 3, 4])
    assert [s.id for s in report.servos] == [1, 2, 3] and report.bad_ids == {}, report
    assert bus.pinged.count(4) == 2, "an absent id is pinged twice"


class LosesOneVoltageRead(LoopbackBus):
    lost = False

    def read(self, servo_id: int, item_name: str) -> int:
        if item_name == "present_voltage" and servo_id == 2 and not self.lost:
            self.lost = True
            raise BusTimeout("servo 2 did not answer READ present_voltage", servo_id=2)
        return super().read(servo_id, item_name)


class LosesOneFirmwareReply(LoopbackBus):
    """The last reply of a ping (its firmware READ) is lost once, for servo 2."""

    lost = False

    def _read_raw(self, servo_id, address, length, what):  # type: ignore[no-untyped-def]
        if servo_id == 2 and address == 2 and not self.lost:
            self.lost = True
            raise BusTimeout(f"servo 2 did not answer {what}", servo_id=2)
        return super()._read_raw(servo_id, address, length, what)


class VanishesAtServo4(LoopbackBus):
    """The U2D2 is unplugged as servo 4 is pinged."""

    def ping(self, servo_id: int):  # type: ignore[no-untyped-def]
        if servo_id == 4:
            raise PortGone("the port vanished during ping (servo 4)")
        return super().ping(servo_id)


def test_a_port_that_vanishes_mid_scan_keeps_the_servos_found_before() -> None:
    """Once the error alone: the servos already found were not listed."""
    with VanishesAtServo4(ids=[1, 2, 3, 5]) as bus:
        report = scan_bus(bus, [1, 2, 3, 4, 5])
    assert [s.id for s in report.servos] == [1, 2, 3]
    assert report.port_gone is not None and "servo 4" in report.port_gone.message


@pytest.mark.parametrize("bus_type", [LosesOneVoltageRead, LosesOneFirmwareReply])
def test_a_servo_that_answered_its_ping_is_listed_when_a_later_read_is_lost(bus_type) -> None:
    with bus_type(ids=[1, 2, 3]) as bus:
        report = scan_bus(bus, [1, 2, 3, 4])
        assert bus.lost  # the fault did fire
    rows = {s.id: s for s in report.servos}
    assert sorted(rows) == [1, 2, 3] and not report.bad_ids
    assert rows[2].model == 12 and rows[1].voltage_v == 11.2
    if bus_type is LosesOneVoltageRead:
        assert rows[2].voltage_v is None


def test_scan_lists_a_servo_whose_firmware_reads_were_all_lost(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """The real driver's ping lost every firmware READ: the servo is listed with `?`."""
    u2d2.faults.drop_replies(count=3, servo_id=2, after=2)
    code, out, err = scan(capsys, "--port", u2d2.port_path, "--ids", "1-5", "--json", *LATENCY)
    assert code == ExitCode.OK, err
    rows = {row["id"]: row for row in json.loads(out)}
    assert sorted(rows) == [1, 2, 5] and rows[2]["firmware"] is None and rows[2]["model"] == 12


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--ids", "3-1"], "--ids"),
        (["--ids", "0-254"], "--ids"),
        (["--ids", "one"], "--ids"),
        (["--baud", "12345"], "--baud"),
        (["--latency-ms", "0"], "--latency-ms"),
    ],
)
def test_bad_flags_are_usage_errors_naming_the_flag(
    capsys: pytest.CaptureFixture[str], flags: list[str], named: str
) -> None:
    code, _, err = scan(capsys, "--port", "/dev/null", *flags)
    assert code == ExitCode.USAGE
    assert named in err and "fix:" in err


def test_a_missing_port_is_a_bus_error_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = scan(capsys, "--port", "/dev/ttyUSB-robotctl-absent", "--ids", "1")
    assert code == ExitCode.BUS
    assert "/dev/ttyUSB-robotctl-absent" in err


def test_id_ranges() -> None:
    assert parse_id_ranges("1-3,7, 9-10") == [1, 2, 3, 7, 9, 10]
    assert parse_id_ranges("0-253") == list(range(254))
    assert parse_id_ranges("5,5,4-5") == [4, 5]
    assert parse_id_ranges(" 7, 0-1 ,7") == [0, 1, 7]


@pytest.mark.parametrize(
    ("text", "named"),
    [
        (",", "empty entry"),
        ("1,,2", "empty entry"),
        ("1,2,", "empty entry"),
        ("5-", "'5-' is not an id"),
        ("-5", "'-5' is not an id"),
        ("x", "'x' is not an id"),
        ("9-3", "runs high to low"),
        ("254", "outside 0..253"),
    ],
)
def test_id_ranges_refuse_what_was_probably_a_typo(text: str, named: str) -> None:
    """An empty part or a half range is refused, not skipped: `1,,2` is most often `1,12,2`."""
    with pytest.raises(UsageError, match=named) as caught:
        parse_id_ranges(text, "--ids")
    assert "--ids" in caught.value.message and "1,2,5-9" in caught.value.fix


def test_scan_against_robotctl_sim_bus_as_the_readme_says(
    sim_bus: Callable[..., AbstractContextManager[str]],
) -> None:
    """Two processes, as a user runs them: `robotctl sim bus` and `robotctl scan --json`."""
    robotctl = str(Path(sys.executable).with_name("robotctl"))
    with sim_bus("--ids", "1-3") as port:
        done = subprocess.run(
            [robotctl, "scan", "--port", port, "--ids", "0-4", "--json", *LATENCY],
            capture_output=True,
            text=True,
            timeout=30,
        )
    assert done.returncode == 0, done.stderr
    assert [row["id"] for row in json.loads(done.stdout)] == [1, 2, 3]


def test_scan_at_the_wrong_baud_finds_nothing_and_says_to_try_others(
    sim_bus: Callable[..., AbstractContextManager[str]],
) -> None:
    """Servos at 57600 (`sim bus --baud 57600`): the default 1 Mbps scan hears nobody and says
    so, as on a real bus; `--baud 57600` finds them."""
    robotctl = str(Path(sys.executable).with_name("robotctl"))
    with sim_bus("--ids", "1-2", "--baud", "57600") as port:
        scans = [
            subprocess.run(
                [robotctl, "scan", "--port", port, "--ids", "0-3", "--json", *LATENCY, *flags],
                capture_output=True,
                text=True,
                timeout=30,
            )
            for flags in ([], ["--baud", "57600"])
        ]
    wrong, right = scans
    assert wrong.returncode == ExitCode.BUS, wrong.stderr
    assert "no servo answered" in wrong.stderr and "at 1000000 baud" in wrong.stderr
    assert "--baud" in wrong.stderr
    assert right.returncode == 0, right.stderr
    assert [row["id"] for row in json.loads(right.stdout)] == [1, 2]


def fake_latency_timer(root: Path, port_path: str, ms: int) -> None:
    """A sysfs `latency_timer` of `ms` for the tty of `port_path` under `root`."""
    entry = root / Path(port_path).name
    entry.mkdir(parents=True)
    (entry / "latency_timer").write_text(f"{ms}\n")


def test_an_ftdi_latency_timer_of_16_ms_is_waited_for_not_taken_for_lost_servos(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """At the Linux default of 16 ms the adapter holds each reply up to 16 ms, beyond the 1 ms
    reply deadline: scan said 'no servo answered' or 'Status Return Level 0'. It now waits
    as long as the timer it reads, and says how to lower it."""
    with VirtualU2D2(ids=[1, 2, 3], usb_latency_ms=16) as device:
        fake_latency_timer(tmp_path, device.port_path, 16)
        monkeypatch.setattr(port_discovery, "SYSFS_USB_SERIAL", tmp_path)
        code, out, err = scan(capsys, "--port", device.port_path, "--ids", "1-3", "--json")
    assert code == ExitCode.OK, err
    assert [row["id"] for row in json.loads(out)] == [1, 2, 3]
    assert "latency timer" in err and "16 ms" in err and "sudo tee" in err


def test_run_refuses_an_ftdi_latency_timer_it_cannot_read_back_in_before_any_packet(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    with VirtualU2D2(ids=range(2, 19), usb_latency_ms=16) as device:
        fake_latency_timer(tmp_path, device.port_path, 16)
        monkeypatch.setattr(port_discovery, "SYSFS_USB_SERIAL", tmp_path)
        handled: list[object] = []
        handle = device.server.handle
        monkeypatch.setattr(device.server, "handle", lambda p: handled.append(p) or handle(p))
        for flags in ([], ["--latency-ms", "16"]):
            code = main(
                ["run", "--port", device.port_path, "--gait", "body60", "--no-telemetry", *flags]
            )
            err = capsys.readouterr().err
            assert code == ExitCode.BUS, err
            assert "latency timer" in err and "--latency-ms 16 --hz 50" in err
        assert handled == []  # refused before a single packet: nothing was switched on
        # the fix it names works
        code = main(
            ["run", "--port", device.port_path, "--gait", "body30", "--no-telemetry",
             "--latency-ms", "16", "--hz", "50", "--cycles", "0.25"]
        )  # fmt: skip
    err = capsys.readouterr().err
    assert code == ExitCode.OK, err


def fake_tty_subsystem(root: Path, port_path: str, subsystem: str) -> None:
    """A sysfs tty entry under `root` for the tty of `port_path`, on bus `subsystem`."""
    bus = root / "bus" / subsystem
    bus.mkdir(parents=True)
    device = root / "class" / Path(port_path).name / "device"
    device.mkdir(parents=True)
    (device / "subsystem").symlink_to(bus)


@pytest.mark.parametrize("command", ["scan", "run"])
def test_nothing_answering_on_a_port_that_is_not_usb_says_to_pass_the_u2d2s_port(
    command: str,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    """review29 2: `scan --port /dev/ttyS0` (a built-in serial port) blamed power, baud and
    latency only; sysfs says the port is not a USB adapter, so no U2D2 is behind it."""
    argv = {
        "scan": ["scan", "--ids", "2-3"],
        "run": ["run", "--gait", "body15", "--no-telemetry", "--cycles", "0.25"],
    }[command]
    for subsystem, told in (("pnp", True), ("usb-serial", False)):
        root = tmp_path / subsystem
        with VirtualU2D2(ids=[2, 3], baud=57600) as device:
            fake_tty_subsystem(root, device.port_path, subsystem)
            monkeypatch.setattr(port_discovery, "SYSFS_TTY_CLASS", root / "class", raising=False)
            code = main([*argv, "--port", device.port_path])
        err = capsys.readouterr().err
        assert code == ExitCode.BUS, err
        hint = f"{device.port_path} is not a USB adapter (no U2D2, USB 0403:6014"
        assert (hint in err) == told, err
        if told:
            fix = err.split("fix: ", 1)[1]
            assert "pass the U2D2's port" in fix and "--port auto" in fix, err


def interrupt_at_ping(u2d2: VirtualU2D2, servo_id: int) -> None:
    """Ctrl-C (SIGINT to this process) as the emulator receives the first PING of `servo_id`."""
    handle = u2d2.server.handle

    def hook(packet):  # type: ignore[no-untyped-def]
        if packet.instruction == Instruction.PING and packet.id == servo_id:
            u2d2.server.handle = handle  # type: ignore[method-assign]
            os.kill(os.getpid(), signal.SIGINT)
        return handle(packet)

    u2d2.server.handle = hook  # type: ignore[method-assign]


@pytest.mark.parametrize("json_flag", [["--json"], []])
def test_ctrl_c_part_way_lists_what_was_found_and_the_ids_not_probed(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str], json_flag: list[str]
) -> None:
    """Bus-tools audit 2: Ctrl-C dropped the servos already found ('interrupted before it
    finished', nothing listed); the ids not probed were not named either."""
    interrupt_at_ping(u2d2, 4)
    code, out, err = scan(capsys, "--port", u2d2.port_path, "--ids", "1-8", *json_flag, *LATENCY)
    assert code == ExitCode.INTERRUPTED, err
    if json_flag:
        assert [row["id"] for row in json.loads(out)] == [1, 2]
    else:
        assert [line.split()[0] for line in out.strip().splitlines()[1:]] == ["1", "2"], out
    assert "scan: interrupted (Ctrl-C)" in err and "ids 4-8 were not probed" in err, err
    assert "--ids 4-8" in err, err  # the fix: scan the rest


def test_every_error_bit_the_driver_delivers_comes_out_of_scan_whole(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """Bus-tools audit 4 (not a bug): scan rebuilds the error byte from the alarm names, which loses
    nothing: the checksum bit is a damaged instruction (retried, never an alarm), bit 7 makes
    dynamixel-sdk drop the reply as corrupt, and each of the other six bits has a name."""
    every_alarm_bit = 0x7F & ~0x10
    u2d2.faults.set_error_bits(2, every_alarm_bit)
    code, out, err = scan(capsys, "--port", u2d2.port_path, "--ids", "1-2", "--json", *LATENCY)
    assert code == ExitCode.ALARM, err
    rows = {row["id"]: row for row in json.loads(out)}
    assert len(rows[2]["alarms"]) == 6 and rows[1]["alarms"] == [], rows
    assert f"(error byte 0x{every_alarm_bit:02X})" in err, err
