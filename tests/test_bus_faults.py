"""Faults on the real driver: `DynamixelBus` (dynamixel_sdk) against the virtual U2D2's emulator.

Each injected fault (dropped, corrupted, late reply, error bits, unplugged device) must give its
typed error within a bounded time, never a hang, and the bus must work again afterwards; an
unplugged device gives PortGone, and a fresh virtual U2D2 then works. Also the dynamixel_sdk traps
the driver works around (STYLE.md): the 34 ms missing-reply cost, `is_using` left set by an
exception, the baud rates `setBaudRate` refuses, a receive loop that never ends on a chattering bus.
"""

from __future__ import annotations

import errno
import math
import os
import pty
import signal
import termios
import threading
import time
import tty
from collections.abc import Iterator

import dynamixel_sdk
import pytest
from dynamixel_sdk import robotis_def

from robot_ctl.hal.dynamixel_bus import READ_TIME_FEW_READS, READ_TIME_MEMORY_S, DynamixelBus
from robot_ctl.hal.errors import BusTimeout, CorruptPacket, PortGone, ServoAlarm
from sim_backend.faults import FaultInjector
from sim_backend.protocol1 import build_status
from sim_backend.servo_model import AX12AServo
from sim_backend.virtual_u2d2 import VirtualU2D2

IDS = (1, 2, 3)
TOLERANT_LATENCY_MS = 10.0
"""Reply timeout 22 ms for the tests that check recovery rather than timing: the emulator is a
thread of this process on a shared machine and can be descheduled for a few ms."""
TOLERANT_TIMEOUT_S = (2 * TOLERANT_LATENCY_MS + 2 + 1) / 1000
BOUND_S = 0.25
"""Upper bound for any single call under any fault: the timeout plus generous scheduling slack."""


@pytest.fixture
def u2d2() -> Iterator[VirtualU2D2]:
    """Servos 1..3 with Return Delay Time 0 behind a virtual U2D2, with its own fault injector."""
    servos = {i: AX12AServo(i, return_delay_time=0) for i in IDS}
    with VirtualU2D2(servos=servos, faults=FaultInjector()) as device:
        yield device


@pytest.fixture
def bus(u2d2: VirtualU2D2) -> Iterator[DynamixelBus]:
    """The real driver on the virtual U2D2, with the tolerant reply timeout."""
    with DynamixelBus(u2d2.port_path, latency_timer_ms=TOLERANT_LATENCY_MS) as driver:
        yield driver


def elapsed_raising(error: type[Exception], call: object) -> tuple[float, Exception]:
    """Seconds until `call()` raised `error`, and the error; fails if it does not raise."""
    start = time.monotonic()
    with pytest.raises(error) as caught:
        call()  # type: ignore[operator]
    return time.monotonic() - start, caught.value


def assert_bus_works(bus: DynamixelBus) -> None:
    """Every servo answers ping, read, write and read_states again."""
    for servo_id in IDS:
        assert bus.ping(servo_id).model == 12
        assert bus.read(servo_id, "present_voltage") == 112
        bus.write(servo_id, "led", 1)
    assert sorted(bus.read_states(IDS).states) == list(IDS)


# --------------------------------------------------------------------------- the timeout trap
def test_a_missing_reply_costs_about_4_ms_not_34(u2d2: VirtualU2D2) -> None:
    """Default latency 1 ms: timeout = wire time of request and reply + the longest Return Delay
    Time (0.508 ms) + 2 × 1 + 2 ms (the SDK's 16 ms gives 34 ms)."""
    sdk_latency = dynamixel_sdk.port_handler.LATENCY_TIMER
    with DynamixelBus(u2d2.port_path) as bus:
        assert bus.reply_timeout_s(6) == pytest.approx(0.00014 + 0.000508 + 0.004)
        u2d2.faults.drop_replies(count=1, servo_id=1)
        elapsed, _ = elapsed_raising(BusTimeout, lambda: bus.read(1, "present_position"))
    assert 0.0039 <= elapsed < 0.025  # well under 34 ms even if this process is descheduled
    assert sdk_latency == dynamixel_sdk.port_handler.LATENCY_TIMER  # no process-wide change


def test_the_sdk_alone_waits_2_latency_plus_2_ms_for_a_missing_reply(u2d2: VirtualU2D2) -> None:
    """The trap itself, on dynamixel_sdk used directly as an independent client of the emulator."""
    sdk_wait_s = (2 * dynamixel_sdk.port_handler.LATENCY_TIMER + 2) / 1000  # 34 ms at the default
    port = dynamixel_sdk.PortHandler(u2d2.port_path)
    assert port.openPort()
    try:
        packets = dynamixel_sdk.PacketHandler(1.0)
        model, result, _ = packets.ping(port, 1)
        assert (model, result) == (12, robotis_def.COMM_SUCCESS)
        start = time.monotonic()
        _, result, _ = packets.read2ByteTxRx(port, 9, 36)  # no servo 9
        elapsed = time.monotonic() - start
    finally:
        port.closePort()
    assert result == robotis_def.COMM_RX_TIMEOUT
    assert elapsed >= sdk_wait_s


# --------------------------------------------------------------------------- reply faults
@pytest.mark.parametrize("target", ["ping", "read", "write", "read_states"])
def test_dropped_reply_times_out_then_the_bus_works(
    u2d2: VirtualU2D2, bus: DynamixelBus, target: str
) -> None:
    # A ping survives one lost reply (it asks a bare PING before calling the servo absent): two.
    u2d2.faults.drop_replies(count=2 if target == "ping" else 1, servo_id=2)
    if target == "read_states":
        start = time.monotonic()
        result = bus.read_states(IDS)
        assert time.monotonic() - start < BOUND_S
        assert isinstance(result.failed[2], BusTimeout) and sorted(result.states) == [1, 3]
    else:
        calls = {
            "ping": lambda: bus.ping(2),
            "read": lambda: bus.read(2, "present_position"),
            "write": lambda: bus.write(2, "led", 1),
        }
        elapsed, error = elapsed_raising(BusTimeout, calls[target])
        assert TOLERANT_TIMEOUT_S - 0.002 < elapsed < BOUND_S
        assert error.servo_id == 2  # type: ignore[attr-defined]
    assert_bus_works(bus)


@pytest.mark.parametrize("target", ["ping", "read", "write", "read_states"])
def test_corrupt_reply_is_a_corrupt_packet_then_the_bus_works(
    u2d2: VirtualU2D2, bus: DynamixelBus, target: str
) -> None:
    u2d2.faults.corrupt_replies(count=1, servo_id=3)
    if target == "read_states":
        result = bus.read_states(IDS)
        assert isinstance(result.failed[3], CorruptPacket) and sorted(result.states) == [1, 2]
    else:
        calls = {
            "ping": lambda: bus.ping(3),
            "read": lambda: bus.read(3, "present_position"),
            "write": lambda: bus.write(3, "led", 1),
        }
        elapsed, error = elapsed_raising(CorruptPacket, calls[target])
        assert elapsed < BOUND_S
        assert error.servo_id == 3  # type: ignore[attr-defined]
    assert_bus_works(bus)


def test_reply_later_than_the_timeout_times_out_without_waiting_for_it(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    u2d2.faults.delay_replies(0.2, count=1, servo_id=1)
    elapsed, _ = elapsed_raising(BusTimeout, lambda: bus.read(1, "present_position"))
    assert elapsed < 0.1  # the timeout, not the 200 ms delay
    time.sleep(0.25)  # the late reply arrives meanwhile and is flushed before the next request
    assert_bus_works(bus)


def test_a_late_reply_is_never_taken_for_the_answer_to_a_later_request(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    """The late 2-byte position reply arrives while 1-byte voltage reads are in flight."""
    u2d2.faults.delay_replies(0.03, count=1, servo_id=1)
    with pytest.raises(BusTimeout):
        bus.read(1, "present_position")
    outcomes = []
    deadline = time.monotonic() + 0.2
    while time.monotonic() < deadline:
        try:
            outcomes.append(bus.read(1, "present_voltage"))
        except (BusTimeout, CorruptPacket) as err:
            outcomes.append(type(err).__name__)
    assert outcomes.count(112) >= 1
    assert set(outcomes) <= {112, "BusTimeout", "CorruptPacket"}  # 512's low byte would be 0


def test_reply_delayed_within_the_timeout_is_received(u2d2: VirtualU2D2, bus: DynamixelBus) -> None:
    u2d2.faults.delay_replies(0.005, count=1, servo_id=2)
    start = time.monotonic()
    assert bus.read(2, "present_position") == 512
    assert time.monotonic() - start >= 0.005


def test_error_bits_raise_servo_alarm_with_all_bits_and_clear(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    u2d2.faults.set_error_bits(1, 0x6F)  # all but checksum (a damaged instruction, not an alarm)
    elapsed, alarm = elapsed_raising(ServoAlarm, lambda: bus.read(1, "present_voltage"))
    assert elapsed < BOUND_S
    assert isinstance(alarm, ServoAlarm)
    assert alarm.error_byte == 0x6F and len(alarm.bits) == 6 and alarm.value == 112
    assert bus.ping(1).model == 12  # a servo in alarm is still present
    assert bus.read_states([1]).states[1].error_byte == 0x6F
    u2d2.faults.clear()
    assert_bus_works(bus)


# --------------------------------------------------------------------------- unplug
def test_unplug_gives_port_gone_quickly_and_keeps_giving_it(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    assert bus.ping(1).id == 1
    u2d2.faults.unplug()
    elapsed, error = elapsed_raising(PortGone, lambda: bus.read(1, "present_position"))
    assert elapsed < BOUND_S
    assert "vanished" in str(error) and "USB" in error.fix  # type: ignore[attr-defined]
    assert not bus.is_open
    for call in (
        lambda: bus.ping(1),
        lambda: bus.write(1, "led", 1),
        lambda: bus.write_goals([1], [500]),
        lambda: bus.read_states(IDS),  # PortGone is raised, not collected per servo
        lambda: bus.set_torque(IDS, False),
    ):
        elapsed, _ = elapsed_raising(PortGone, call)
        assert elapsed < 0.02  # no I/O: a reply timeout here is 22 ms
    bus.close()
    bus.close()  # closing a vanished bus twice is fine


def test_unplug_in_the_middle_of_an_exchange_gives_port_gone(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    """The driver is waiting for a reply when the device disappears."""
    u2d2.faults.delay_replies(0.015, count=1, servo_id=2)
    threading.Timer(0.005, u2d2.faults.unplug).start()
    elapsed, _ = elapsed_raising(PortGone, lambda: bus.read_states(IDS))
    assert elapsed < BOUND_S


def test_after_unplug_reopening_fails_and_a_fresh_virtual_u2d2_works(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    u2d2.faults.unplug()
    with pytest.raises(PortGone):
        bus.ping(1)
    with pytest.raises(PortGone, match="cannot open"):
        bus.open()  # the device node is gone
    with (
        VirtualU2D2(ids=IDS) as fresh,
        DynamixelBus(fresh.port_path, latency_timer_ms=TOLERANT_LATENCY_MS) as new_bus,
    ):
        assert [info.id for info in new_bus.scan(IDS)] == list(IDS)


def test_opening_a_missing_device_names_it_and_the_fix() -> None:
    bus = DynamixelBus("/dev/ttyUSB-robotctl-absent")
    with pytest.raises(PortGone) as caught:
        bus.open()
    assert "/dev/ttyUSB-robotctl-absent" in str(caught.value)
    assert "--port auto" in caught.value.fix
    with pytest.raises(PortGone, match="not open"):
        bus.ping(1)


# --------------------------------------------------------------------------- other SDK traps
class _Interrupted(Exception):
    pass


def test_an_exception_mid_exchange_does_not_leave_the_port_busy(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    """Ctrl-C while waiting for a reply must not make every later call fail with PORT_BUSY:
    the safe stop (ramp, torque off) needs the bus right after."""

    def interrupt(signum: int, frame: object) -> None:
        raise _Interrupted

    previous = signal.signal(signal.SIGUSR1, interrupt)
    try:
        u2d2.faults.delay_replies(0.015, count=1, servo_id=1)
        threading.Timer(0.005, os.kill, (os.getpid(), signal.SIGUSR1)).start()
        with pytest.raises(_Interrupted):
            bus.read(1, "present_position")
    finally:
        signal.signal(signal.SIGUSR1, previous)
    time.sleep(0.02)  # let the late reply land; the next request flushes it
    bus.set_torque(IDS, False)
    assert_bus_works(bus)


def test_a_signal_during_the_goal_write_drain_is_not_a_vanished_port(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    """tcdrain after a goal SYNC_WRITE cut short by a signal (EINTR: Ctrl-C or SIGTERM whose
    handler asked for the safe stop) is waited out again; taken for a vanished port, the trial
    would skip the ramp and torque off. A pty's tcdrain returns at once, so the interrupted
    drain of a real adapter is stood in for by a flush that is interrupted once."""
    ser = bus._port.ser
    real_flush = ser.flush
    calls = []

    def interrupted_once() -> None:
        calls.append(1)
        if len(calls) == 1:
            raise termios.error(errno.EINTR, "Interrupted system call")
        real_flush()

    ser.flush = interrupted_once
    bus.write_goals(list(IDS), [600, 610, 620])
    assert len(calls) == 2
    assert [bus.read(i, "goal_position") for i in IDS] == [600, 610, 620]
    bus.set_torque(IDS, False)
    assert_bus_works(bus)


@pytest.mark.parametrize("baud", [200_000, 250_000, 400_000])
def test_baud_rates_the_sdk_refuses_still_open(baud: int) -> None:
    assert not dynamixel_sdk.PortHandler("/dev/null").setBaudRate(baud)  # the SDK's refusal
    with (
        VirtualU2D2(ids=[1], baud=baud) as device,
        DynamixelBus(device.port_path, baud=baud, latency_timer_ms=TOLERANT_LATENCY_MS) as b,
    ):
        assert b.ping(1).model == 12
        assert b.read(1, "baud_rate") == round(2_000_000 / baud - 1)


def test_unsupported_baud_and_latency_are_refused() -> None:
    with pytest.raises(ValueError, match="1000000"):
        DynamixelBus("/dev/null", baud=123_456)
    with pytest.raises(ValueError, match="latency"):
        DynamixelBus("/dev/null", latency_timer_ms=0)


def test_a_chattering_bus_cannot_keep_a_read_waiting() -> None:
    """Another device streams valid status packets of id 7 without pause; a read of servo 1
    must still end right after its deadline (BusTimeout, or CorruptPacket when the deadline cuts
    a packet in half), not loop in the SDK forever."""
    master, slave = pty.openpty()
    tty.setraw(slave)
    stop = threading.Event()
    chatter = build_status(7, 0, b"\x00\x02") * 8

    def chattering() -> None:
        os.set_blocking(master, False)
        while not stop.is_set():
            try:
                os.write(master, chatter)
            except BlockingIOError:
                time.sleep(0.0002)
            except OSError:
                return

    thread = threading.Thread(target=chattering, daemon=True)
    thread.start()
    try:
        with DynamixelBus(os.ttyname(slave)) as bus:
            start = time.monotonic()
            with pytest.raises((BusTimeout, CorruptPacket)):
                bus.read(1, "present_position")
            assert time.monotonic() - start < 0.05
    finally:
        stop.set()
        thread.join(timeout=1)
        os.close(master)
        os.close(slave)


# --------------------------------------------------------------------------- late replies
def test_a_late_reply_is_never_taken_for_the_next_reads(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    """Protocol 1.0 status packets name the servo, not the address: a reply that misses its
    deadline and comes during the next READ of the same servo and length would be taken for
    that READ's (a stall once made `firmware verify` read servo 6's compliance slope as 1, its
    margin). The next exchange with that servo waits the late reply out first."""
    assert bus.read(2, "cw_compliance_margin") == 1
    assert bus.read(2, "cw_compliance_slope") == 32
    late_s = bus.reply_timeout_s(7) * 1.3  # past the deadline, within one more
    u2d2.faults.delay_replies(late_s, count=1, servo_id=2)
    with pytest.raises(BusTimeout):
        bus.read(2, "cw_compliance_margin")
    assert bus.read(2, "cw_compliance_slope") == 32, "the margin's late reply was taken"
    assert bus.read(2, "cw_compliance_margin") == 1


def test_a_late_reply_costs_no_wait_before_other_servos(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    """Another servo's reply names another id, which the SDK never takes for its own: a scan
    over ids that do not answer waits for none of them twice."""
    u2d2.faults.delay_replies(bus.reply_timeout_s(7) * 1.3, count=1, servo_id=2)
    with pytest.raises(BusTimeout):
        bus.read(2, "cw_compliance_margin")
    start = time.monotonic()
    assert bus.read(3, "cw_compliance_slope") == 32
    assert time.monotonic() - start < bus.reply_timeout_s(7), "waited for servo 2's late reply"


# --------------------------------------------------------------------------- the read budget
def test_a_lost_reply_never_keeps_read_states_past_its_budget(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    """The control loop reads back within what is left of a tick: with a 22 ms reply timeout, a
    lost reply must cost the rest of a 5 ms budget, not the whole timeout (an overrun)."""
    budget_s = 0.005
    took: list[float] = []
    for _ in range(12):  # the best of those that reach servo 2: a host stall can hit any one
        assert sorted(bus.read_states(IDS).states) == list(IDS)  # learn how long a read takes
        u2d2.faults.drop_replies(count=1, servo_id=2)
        start = time.monotonic()
        result = bus.read_states(IDS, budget_s=budget_s)
        elapsed = time.monotonic() - start
        u2d2.faults.clear()  # a drop left pending when a stalled read made servo 2 skipped
        if 2 not in result.failed:
            # A stalled read inflates the read-time estimate for READ_TIME_MEMORY_S (1 s), and
            # while it stands servo 2 does not fit the budget: let it age before the next try.
            time.sleep(0.3)
            continue
        took.append(elapsed)
        assert isinstance(result.failed[2], BusTimeout) and 1 in result.states
        assert 3 in result.skipped, "no time was left for servo 3 after the lost reply"
        if len(took) == 3:
            break
    assert took, "no read of servo 2 started in twelve tries"
    # Scheduling slack on a loaded machine, still far below the 22 ms the timeout would cost.
    assert min(took) < budget_s + 0.008, f"read_states took {[round(t * 1e3, 1) for t in took]} ms"
    assert_bus_works(bus)


def test_read_states_starts_no_read_that_cannot_finish_in_the_budget(bus: DynamixelBus) -> None:
    assert sorted(bus.read_states(IDS).states) == list(IDS)
    result = bus.read_states(IDS, budget_s=1e-6)
    assert result.skipped == list(IDS) and not result.failed


def test_one_slow_reply_does_not_stop_readback_for_good(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    """A reply delayed 8 ms (a stall; twice the budget) makes reads look longer than a 200 Hz
    tick's 4 ms budget;
    while that estimate stands no read starts, so it must be forgotten (READ_TIME_MEMORY_S) or
    readback, and with it the detection of a silent servo, would stop for the rest of the run."""
    assert sorted(bus.read_states(IDS).states) == list(IDS)
    # A loaded CI host once took over 4 ms per read, so no read fitted the tick's budget and
    # the gate never opened (session 16): budget and stall scale with this host's read time.
    took = []
    for _ in range(10):
        t0 = time.monotonic()
        bus.read_states(IDS[:1])
        took.append(time.monotonic() - t0)
    budget_s = max(0.004, 3 * sorted(took)[len(took) // 2])
    time.sleep(READ_TIME_MEMORY_S)  # forgotten: with few reads known, the slowest one gates
    u2d2.faults.delay_replies(2 * budget_s, count=1, servo_id=1)
    assert sorted(bus.read_states(IDS, budget_s=0.2).states) == list(IDS)  # the slow one
    assert bus.read_states(IDS, budget_s=budget_s).skipped == list(IDS)  # gated, as it should be
    deadline = time.monotonic() + READ_TIME_MEMORY_S + 3.0
    read: set[int] = set()
    turn = 0
    while time.monotonic() < deadline and read != set(IDS):
        # Round robin, as the control loop asks: on a slow host one read fills the budget.
        ids = IDS[turn % len(IDS) :] + IDS[: turn % len(IDS)]
        read |= set(bus.read_states(ids, budget_s=budget_s).states)
        turn += 1
        time.sleep(0.005)  # one call per 200 Hz tick
    assert read == set(IDS), f"readback never resumed: only {sorted(read)} read"


def test_one_slow_read_among_many_does_not_gate_the_next_readbacks(
    u2d2: VirtualU2D2, bus: DynamixelBus
) -> None:
    """review25C: the gate took the longest read of the last second, so one read slowed 4x by
    a host stall stopped nearly every budgeted readback of the next second (at 200 Hz on the
    virtual U2D2: read back on 204 of 2900 gait ticks, and the summary blamed --hz). With
    enough reads known it takes their 90th percentile. The budget is set from this host's own
    reads (1.5 x their 90th percentile, at least 3 ms: a readback's own start takes time on a
    loaded host), so a loaded host changes nothing but the scale."""
    took = []
    for _ in range(3 * READ_TIME_FEW_READS):
        t0 = time.monotonic()
        assert bus.read_states(IDS[:1]).states
        took.append(time.monotonic() - t0)
    budget_s = max(0.003, 1.5 * sorted(took)[math.ceil(0.9 * len(took)) - 1])
    u2d2.faults.delay_replies(2 * budget_s, count=1, servo_id=2)
    assert bus.read_states(IDS[1:2]).states  # the slow one, without a budget
    started = []
    for _ in range(20):
        result = bus.read_states(IDS[:1], budget_s=budget_s)
        started.append(bool(result.states or result.failed))  # a read began (it may run late)
    assert started[0] and sum(started) >= 10, f"{sum(started)} of 20 readbacks after one slow read"


# --------------------------------------------------------------------------- one owner per port
def test_a_second_driver_on_the_same_port_is_refused(u2d2: VirtualU2D2, bus: DynamixelBus) -> None:
    second = DynamixelBus(u2d2.port_path, latency_timer_ms=TOLERANT_LATENCY_MS)
    with pytest.raises(PortGone) as caught:
        second.open()
    assert "in use by another process" in caught.value.message
    assert "stop the other robotctl" in caught.value.fix
    assert_bus_works(bus)  # the first owner is undisturbed
    bus.close()
    with second:  # free again once the first has closed it
        assert second.ping(1).model == 12


def test_a_path_that_is_not_a_serial_device_says_so(tmp_path) -> None:
    plain = tmp_path / "not_a_port"
    plain.write_bytes(b"")
    with pytest.raises(PortGone) as caught:
        DynamixelBus(str(plain)).open()
    assert "not a serial device" in caught.value.fix


def test_a_read_right_after_a_sync_write_waits_for_it_to_leave_the_wire() -> None:
    """At 57600 baud a SYNC_WRITE to 18 servos is 62 bytes, 11 ms on the wire; the OS takes
    them at once, so the next READ goes out behind them and its reply comes that much later.
    The deadline once counted only the READ's own bytes: every readback after a write timed
    out and `run --baud 57600` stopped on a healthy bus. The emulator is a thread of this
    process and the latency allowance 1 ms (a larger one would hide the 11 ms): the best of
    up to five rounds, since a host stall can cost any one read (before the fix: 10 of 15
    failed; on a loaded CI host 1, 1 and 2 of 15 once failed in three rounds)."""
    ids = list(range(1, 19))
    rounds = []
    with (
        VirtualU2D2(ids=ids, baud=57_600, wire_timing=True) as u2d2,
        DynamixelBus(u2d2.port_path, baud=57_600, latency_timer_ms=1.0) as bus,
    ):
        for _ in range(5):
            failures = 0
            for _ in range(5):
                bus.write_goals(ids, [512] * len(ids))
                failures += len(bus.read_states([1, 2, 3]).failed)
            rounds.append(failures)
            if failures == 0:
                break
    assert min(rounds) == 0, f"reads after a sync write that failed, of 15 per round: {rounds}"
