"""The virtual U2D2 on a real pty, driven by independent clients: the official dynamixel_sdk
(PortHandler + PacketHandler(1.0), used directly), raw pyserial, and `robotctl sim bus` in a
subprocess. Covers wire timing, fault injection and unplugging."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import termios
import time
from collections.abc import Iterator
from pathlib import Path

import dynamixel_sdk as sdk
import pytest
import serial
from dynamixel_sdk import port_handler as sdk_port_handler

from robot_ctl.cli import sim as sim_cli
from robot_ctl.errors import UsageError
from sim_backend.faults import FaultInjector
from sim_backend.protocol1 import Instruction, build_instruction, build_status, build_sync_write
from sim_backend.servo_model import AX12AServo
from sim_backend.virtual_u2d2 import VirtualU2D2, baud_register_for

ROOT = Path(__file__).resolve().parents[1]
MAIN = "import sys; from robot_ctl.cli import main; sys.exit(main())"


@pytest.fixture(autouse=True)
def patient_sdk_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    """The SDK waits 2 × LATENCY_TIMER + 2 ms for a reply: make it 102 ms, not the 34 ms of a
    real U2D2. These tests check bytes, not timing, and the emulator thread, scheduled late on a
    loaded 2-CPU machine, missed 6 ms and once 18 ms (a write's reply, in a fresh-clone CI)."""
    monkeypatch.setattr(sdk_port_handler, "LATENCY_TIMER", 50)


@pytest.fixture
def u2d2() -> Iterator[VirtualU2D2]:
    with VirtualU2D2(ids=range(1, 7)) as device:
        yield device


@pytest.fixture
def sdk_port(u2d2: VirtualU2D2) -> Iterator[sdk.PortHandler]:
    port = sdk.PortHandler(u2d2.port_path)
    assert port.openPort()
    yield port
    if port.ser is not None and port.ser.is_open:
        port.closePort()


def exchange(ser: serial.Serial, packet: bytes, expect: int, timeout: float = 0.5) -> bytes:
    """Write `packet`, read until `expect` bytes arrived or `timeout` passed."""
    ser.reset_input_buffer()
    ser.write(packet)
    deadline = time.monotonic() + timeout
    data = b""
    while len(data) < expect and time.monotonic() < deadline:
        data += ser.read(expect - len(data))
    return data


def timed_reply(ser: serial.Serial, packet: bytes, expect: int) -> float:
    """Seconds from writing `packet` until `expect` reply bytes have all arrived."""
    ser.reset_input_buffer()
    started = time.perf_counter()
    ser.write(packet)
    got = b""
    while len(got) < expect:
        got += ser.read(expect - len(got))
        assert time.perf_counter() - started < 1.0, "no reply"
    return time.perf_counter() - started


# ---------------------------------------------------------------- the official SDK as client


def test_dynamixel_sdk_ping_read_write_and_sync_write(
    u2d2: VirtualU2D2, sdk_port: sdk.PortHandler
) -> None:
    packets = sdk.PacketHandler(1.0)
    assert packets.ping(sdk_port, 1) == (12, sdk.COMM_SUCCESS, 0)
    assert packets.ping(sdk_port, 42)[1] == sdk.COMM_RX_TIMEOUT
    assert packets.read1ByteTxRx(sdk_port, 3, 43) == (32, sdk.COMM_SUCCESS, 0)
    assert packets.write2ByteTxRx(sdk_port, 3, 32, 300) == (sdk.COMM_SUCCESS, 0)
    assert u2d2.servos[3].memory[32:34] == bytes((300 & 0xFF, 300 >> 8))
    group = sdk.GroupSyncWrite(sdk_port, packets, 30, 2)
    for servo_id in (1, 2, 3):
        assert group.addParam(servo_id, [0x00, servo_id])
    assert group.txPacket() == sdk.COMM_SUCCESS
    assert packets.read2ByteTxRx(sdk_port, 3, 30) == (0x300, sdk.COMM_SUCCESS, 0)
    assert [u2d2.servos[i].goal_position for i in (1, 2, 3)] == [0x100, 0x200, 0x300]


def test_sdk_sees_injected_faults_and_recovers(
    u2d2: VirtualU2D2, sdk_port: sdk.PortHandler
) -> None:
    packets = sdk.PacketHandler(1.0)
    u2d2.faults.drop_replies(1, servo_id=2)
    assert packets.read1ByteTxRx(sdk_port, 2, 3)[1] == sdk.COMM_RX_TIMEOUT
    u2d2.faults.corrupt_replies(1)
    assert packets.read1ByteTxRx(sdk_port, 2, 3)[1] == sdk.COMM_RX_CORRUPT
    u2d2.faults.set_error_bits(2, 0x24)
    assert packets.read1ByteTxRx(sdk_port, 2, 3) == (2, sdk.COMM_SUCCESS, 0x24)
    u2d2.faults.delay_replies(0.3)  # beyond the SDK's 102 ms timeout
    assert packets.read1ByteTxRx(sdk_port, 2, 3)[1] == sdk.COMM_RX_TIMEOUT
    time.sleep(0.3)  # the late reply arrives; the SDK flushes it before the next packet
    u2d2.faults.clear()
    assert packets.read1ByteTxRx(sdk_port, 2, 3) == (2, sdk.COMM_SUCCESS, 0)


def test_delayed_reply_arrives_no_sooner_than_the_delay(u2d2: VirtualU2D2) -> None:
    with serial.Serial(u2d2.port_path, 1_000_000, timeout=0) as ser:
        u2d2.faults.delay_replies(0.02, servo_id=1)
        assert timed_reply(ser, build_instruction(1, Instruction.PING), 6) >= 0.02


# ---------------------------------------------------------------- raw bytes over the pty


def test_golden_bytes_over_the_pty_and_resync_on_garbage(u2d2: VirtualU2D2) -> None:
    with serial.Serial(u2d2.port_path, 1_000_000, timeout=0) as ser:
        ping = bytes.fromhex("ff ff 01 02 01 fb")
        assert exchange(ser, ping, 6) == bytes.fromhex("ff ff 01 02 00 fc")
        read = bytes.fromhex("ff ff 01 04 02 2b 01 cc")
        assert exchange(ser, b"\x13\x37\xff" + read, 7) == bytes.fromhex("ff ff 01 03 00 20 db")
        assert exchange(ser, build_instruction(9, Instruction.PING), 6, timeout=0.05) == b""


def test_port_survives_clients_closing_and_reopening(u2d2: VirtualU2D2) -> None:
    for _ in range(3):
        with serial.Serial(u2d2.port_path, 1_000_000, timeout=0) as ser:
            assert exchange(ser, build_instruction(4, Instruction.PING), 6) == build_status(4, 0)


def test_wire_timing_reply_takes_wire_time_plus_return_delay() -> None:
    baud = 57_600  # slow enough that milliseconds separate the cases
    with (
        VirtualU2D2(ids=range(1, 19), baud=baud, wire_timing=True) as u2d2,
        serial.Serial(u2d2.port_path, baud, timeout=0) as ser,
    ):
        ping = build_instruction(1, Instruction.PING)
        expected = (6 + 6) * 10 / baud + 250 * 2e-6  # both packets + default return delay 500 µs
        elapsed = timed_reply(ser, ping, 6)
        assert expected <= elapsed < expected + 0.05
        goals = build_sync_write(30, 4, [(i, bytes((0, 2, 0, 1))) for i in range(1, 19)])
        elapsed = timed_reply(ser, goals + ping, 6)  # the sync write occupies the line first
        assert elapsed >= expected + len(goals) * 10 / baud
        assert u2d2.servos[18].goal_position == 512


def test_wire_timing_at_1_mbps_with_zero_return_delay() -> None:
    servos = {i: AX12AServo(i, return_delay_time=0) for i in range(1, 4)}
    with (
        VirtualU2D2(servos=servos, wire_timing=True) as u2d2,
        serial.Serial(u2d2.port_path, 1_000_000, timeout=0) as ser,
    ):
        read_state = build_instruction(2, Instruction.READ, bytes((36, 11)))
        elapsed = min(timed_reply(ser, read_state, 17) for _ in range(5))
        assert elapsed >= (8 + 17) * 10 / 1_000_000  # 250 µs


def test_wire_timing_of_servos_sharing_an_id_keeps_their_return_delays() -> None:
    """Two servos at id 1 (return delays 0.5 ms and 0.2 ms) overlap: the client gets their
    collision, no sooner than the instruction, the earliest return delay and the line busy
    until the later reply's last stop bit."""
    baud = 57_600
    register = baud_register_for(baud)
    servos = {
        1: AX12AServo(1, baud_rate=register),
        101: AX12AServo(1, baud_rate=register, return_delay_time=100),  # a second one at id 1
    }
    with (
        VirtualU2D2(servos=servos, baud=baud, wire_timing=True) as u2d2,
        serial.Serial(u2d2.port_path, baud, timeout=0) as ser,
    ):
        ping = build_instruction(1, Instruction.PING)
        reply = exchange(ser, ping, 7)
        assert len(reply) == 7 and reply[:2] != b"\xff\xff"  # no clean status packet
        # the 0.2 ms servo starts first (1 bit late: it is second on the bus), the other 300 µs
        # after it, less that bit
        skew_s = 0.3e-3 - 1 / baud
        span_s = round(skew_s * baud) / baud + 6 * 10 / baud
        elapsed = timed_reply(ser, ping, 7)
        assert elapsed >= 6 * 10 / baud + 100 * 2e-6 + span_s


# ---------------------------------------------------------------- unplug and lifecycle


def test_unplug_how_a_pyserial_client_sees_it(u2d2: VirtualU2D2) -> None:
    path = u2d2.port_path
    ser = serial.Serial(path, 1_000_000, timeout=0)
    assert exchange(ser, build_instruction(1, Instruction.PING), 6) == build_status(1, 0)
    u2d2.faults.unplug()
    assert not u2d2.running
    with pytest.raises(serial.SerialException):
        ser.read(6)
    with pytest.raises(serial.SerialException):
        ser.write(build_instruction(1, Instruction.PING))
    with pytest.raises(termios.error):
        ser.reset_input_buffer()
    with pytest.raises(OSError):
        _ = ser.in_waiting
    ser.close()
    assert not os.path.exists(path)
    with pytest.raises(serial.SerialException):
        serial.Serial(path, 1_000_000, timeout=0)
    u2d2.faults.clear()
    u2d2.start()  # plugged back in: a fresh pty
    with serial.Serial(u2d2.port_path, 1_000_000, timeout=0) as ser2:
        assert exchange(ser2, build_instruction(1, Instruction.PING), 6) == build_status(1, 0)


def test_unplug_how_dynamixel_sdk_sees_it(u2d2: VirtualU2D2, sdk_port: sdk.PortHandler) -> None:
    packets = sdk.PacketHandler(1.0)
    assert packets.ping(sdk_port, 1)[1] == sdk.COMM_SUCCESS
    u2d2.faults.unplug()
    with pytest.raises(termios.error):  # txPacket's clearPort() comes first
        packets.ping(sdk_port, 1)
    assert sdk_port.is_using  # the SDK trap: left set after the exception
    sdk_port.is_using = False
    with pytest.raises(serial.SerialException):
        sdk_port.readPort(6)


def test_shared_fault_injector_and_stop_is_idempotent() -> None:
    faults = FaultInjector()
    device = VirtualU2D2(ids=[1], faults=faults)
    device.start()
    path = device.port_path
    assert device.running and os.path.exists(path)
    device.stop()
    device.stop()
    assert not device.running and not os.path.exists(path)
    faults.unplug()  # a stopped device no longer listens: nothing happens


def test_interpreter_exits_without_stop() -> None:
    code = (
        "from sim_backend.virtual_u2d2 import VirtualU2D2\n"
        "u = VirtualU2D2(); u.start(); print(u.port_path, flush=True)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=20
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("/dev/")


# ---------------------------------------------------------------- robotctl sim bus


def start_cli(*flags: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", MAIN, "sim", "bus", *flags],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM])
def test_cli_prints_the_pty_first_serves_and_exits_0(stop_signal: signal.Signals) -> None:
    proc = start_cli("--ids", "1,2,5-7")
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), proc.stderr.read() if proc.stderr else ""
        with serial.Serial(path, 1_000_000, timeout=0) as ser:
            assert exchange(ser, build_instruction(6, Instruction.PING), 6) == build_status(6, 0)
            assert exchange(ser, build_instruction(3, Instruction.PING), 6, timeout=0.05) == b""
        proc.send_signal(stop_signal)
        assert proc.wait(timeout=10) == 0
    finally:
        proc.kill()
        proc.wait()


def test_cli_fault_flags_and_robot_file() -> None:
    proc = start_cli("--robot", str(ROOT / "firmware_config" / "robot_n4.yaml"), "--drop-rate", "1")
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), proc.stderr.read() if proc.stderr else ""
        with serial.Serial(path, 1_000_000, timeout=0) as ser:  # every reply dropped
            assert exchange(ser, build_instruction(2, Instruction.PING), 6, timeout=0.05) == b""
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        proc.kill()
        proc.wait()


def test_cli_bad_flag_exits_2_naming_the_flag() -> None:
    done = subprocess.run(
        [sys.executable, "-c", MAIN, "sim", "bus", "--ids", "1-300"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert done.returncode == 2
    assert "--ids" in done.stderr
    assert done.stdout == ""


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--ids", "3-1"], "--ids"),
        (["--ids", "a"], "--ids"),
        (["--ids", ""], "--ids"),
        (["--drop-rate", "2"], "--drop-rate"),
        (["--corrupt-rate", "x"], "--corrupt-rate"),
        (["--baud", "12"], "--baud"),
        (["--seed", "1.5"], "--seed"),
    ],
)
def test_cli_bad_values_are_usage_errors(flags: list[str], named: str) -> None:
    parser = argparse.ArgumentParser(prog="robotctl")
    sim_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["sim", "bus", *flags])
    with pytest.raises(UsageError, match=named):
        args.func(args)


def test_servos_answer_only_a_client_at_their_baud_rate() -> None:
    """The line runs at the baud the client opened the pty at, as a U2D2 does: servos set to
    57600 are silent to a client at 1 Mbps and answer one at 57600; a servo moved to another
    rate (its Baud Rate register written) is heard only at that rate from then on."""
    with VirtualU2D2(ids=[1, 2], baud=57600) as device:
        with serial.Serial(device.port_path, 1_000_000, timeout=0) as ser:
            assert exchange(ser, build_instruction(1, Instruction.PING), 6, timeout=0.05) == b""
        with serial.Serial(device.port_path, 57600, timeout=0) as ser:
            assert exchange(ser, build_instruction(1, Instruction.PING), 6) == build_status(1, 0)
            # Baud Rate register (address 4) := 1 → 2 Mbps / 2 = 1 Mbps; the reply still goes
            # out at the old rate, then servo 1 is at 1 Mbps.
            write = build_instruction(1, Instruction.WRITE, bytes([4, 1]))
            assert exchange(ser, write, 6) == build_status(1, 0)
            assert exchange(ser, build_instruction(1, Instruction.PING), 6, timeout=0.05) == b""
            ser.baudrate = 1_000_000
            assert exchange(ser, build_instruction(1, Instruction.PING), 6) == build_status(1, 0)
            assert exchange(ser, build_instruction(2, Instruction.PING), 6, timeout=0.05) == b""
