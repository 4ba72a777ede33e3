"""`robotctl firmware` under a careless user and a faulty bus, on the virtual U2D2 (real driver).

Lost replies must neither make a taken id look free nor stop an apply; a servo that vanishes, or
Ctrl-C, mid-apply must be reported (written / not written / how to finish) and the same command
must then finish the job, also across an interrupted baud-rate change; unusable settings and
locked servos are refused before the first write.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from robot_ctl.cli import main
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.errors import ExitCode
from sim_backend.protocol1 import Instruction
from sim_backend.servo_model import AX12AServo
from sim_backend.virtual_u2d2 import VirtualU2D2

ROBOT_FILE = default_robot_path(4)
ROBOT = load_robot(ROBOT_FILE)
LATENCY = ["--latency-ms", "10"]  # see test_cli_firmware.py: the emulator shares this process


def firmware(action: str, port: str, *extra: str) -> list[str]:
    return ["firmware", action, "--port", port, "--robot", str(ROBOT_FILE), *LATENCY, *extra]


def on_write(u2d2: VirtualU2D2, after: int, hook: Callable[[], None]) -> list[int]:
    """Call `hook()` (under the U2D2's lock) when the emulator receives WRITE number `after`,
    before executing it; returns the running WRITE count (one-element list)."""
    handle = u2d2.server.handle
    count = [0]

    def counting(packet):  # type: ignore[no-untyped-def]
        if packet.instruction == Instruction.WRITE:
            count[0] += 1
            if count[0] == after:
                hook()
        return handle(packet)

    u2d2.server.handle = counting  # type: ignore[method-assign]
    return count


@pytest.fixture
def u2d2() -> Iterator[VirtualU2D2]:
    with VirtualU2D2(ids=[1, *ROBOT.all_servo_ids()]) as device:
        yield device


def test_set_id_is_refused_when_the_taken_ids_first_reply_is_lost(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    u2d2.faults.drop_replies(count=1, servo_id=4)  # one lost ping must not make id 4 look free
    base = ["firmware", "set-id", "--port", u2d2.port_path, *LATENCY]
    assert main([*base, "--from", "1", "--to", "4"]) == ExitCode.CONFIG
    assert "id 4 is already taken" in capsys.readouterr().err
    assert sorted(s.servo_id for s in u2d2.servos.values()) == [1, *ROBOT.all_servo_ids()]


@pytest.fixture
def two_new_servos() -> Iterator[VirtualU2D2]:
    """The robot's servos and two factory-default servos at id 1: a second one was plugged
    onto the chain while the first was to be renumbered."""
    servos = {i: AX12AServo(i) for i in [1, *ROBOT.all_servo_ids()]}
    servos[101] = AX12AServo(1)
    with VirtualU2D2(servos=servos) as device:
        yield device


def test_set_id_refuses_an_id_two_servos_answer_at(
    two_new_servos: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """Both new servos answer at once: their replies collide, so every reply is corrupt, and a
    write of the id would renumber both."""
    u2d2 = two_new_servos
    base = ["firmware", "set-id", "--port", u2d2.port_path, *LATENCY]
    assert main([*base, "--from", "1", "--to", "13"]) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "servo id 1 answers only with corrupt replies" in err
    assert "two or more servos probably share it" in err
    assert "connect only the servo to renumber" in err
    assert main([*base, "--from", "12", "--to", "1"]) == ExitCode.CONFIG  # 1 is taken, twice
    assert "something answers at id 1, with corrupt replies" in capsys.readouterr().err
    assert [u2d2.servos[k].servo_id for k in (1, 101, 12)] == [1, 1, 12]  # nothing written


def test_apply_rides_over_lost_and_corrupt_replies(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    u2d2.faults.drop_replies(count=2, servo_id=5)
    u2d2.faults.corrupt_replies(count=2, servo_id=9)
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.OK
    assert "wrote 44 settings" in capsys.readouterr().out
    assert main(firmware("verify", u2d2.port_path)) == ExitCode.OK


def test_servo_vanishing_mid_apply_is_reported_and_the_rerun_finishes(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    gone = u2d2.servos[7]
    # Its cable comes loose at the 21st write, its first (servos 2..6 took 4 settings each).
    on_write(u2d2, 21, lambda: gone.memory.__setitem__(4, 207))  # deaf: hears only 9600 baud
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.BUS
    err = capsys.readouterr().err
    assert "apply stopped after writing 20 of 44 settings" in err
    assert "not written: servo 7: 4, servo 8: 4" in err
    assert "servo 7 (m3.body) cw_angle_limit = 188, which may or may not have taken" in err
    assert "run the same `robotctl firmware apply` again" in err
    with u2d2.lock:
        gone.memory[4] = 1  # plugged back in
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.OK
    assert "wrote 24 settings" in capsys.readouterr().out
    assert main(firmware("verify", u2d2.port_path)) == ExitCode.OK


def test_the_u2d2_unplugged_mid_apply_gets_one_fix_that_a_user_can_follow(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """review24b: the port's own fix ('then reopen the bus', the driver's words) came as a
    second `fix:` line before the apply's."""
    on_write(u2d2, 10, u2d2.faults.unplug)
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.BUS
    err = capsys.readouterr().err
    assert "apply stopped after writing 9 of 44 settings" in err and "vanished" in err
    fixes = [line for line in err.splitlines() if line.lstrip().startswith("fix:")]
    assert fixes == [
        "  fix: check the U2D2's USB cable (plug it back in), then run the same `robotctl "
        "firmware apply` again: it re-reads every servo and writes only what still differs"
    ], err


def test_ctrl_c_mid_apply_says_what_was_written(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    on_write(u2d2, 10, lambda: os.kill(os.getpid(), signal.SIGINT))
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.INTERRUPTED
    err = capsys.readouterr().err
    assert "apply stopped after writing" in err and "interrupted (Ctrl-C)" in err
    assert "not written:" in err
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.OK
    assert main(firmware("verify", u2d2.port_path)) == ExitCode.OK


def baud_firmware(tmp_path: Path, register: int) -> Path:
    path = tmp_path / "fw.yaml"
    path.write_text(f"settings:\n  return_delay_time: 0\n  baud_rate: {register}\n")
    return path


def test_baud_change_is_confirmed_at_the_new_rate(
    u2d2: VirtualU2D2, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fw = ["--firmware", str(baud_firmware(tmp_path, 34))]
    assert main(firmware("apply", u2d2.port_path, *fw)) == ExitCode.OK
    out = capsys.readouterr().out
    assert "all 11 servos answer at 57600 bit/s and match" in out
    assert all(u2d2.servos[i].memory[4] == 34 for i in ROBOT.all_servo_ids())
    assert all(u2d2.servos[i].memory[5] == 0 for i in ROBOT.all_servo_ids())
    assert main(firmware("verify", u2d2.port_path, *fw, "--baud", "57600")) == ExitCode.OK


def test_ctrl_c_in_the_baud_phase_is_finished_by_the_same_command(
    u2d2: VirtualU2D2, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fw = ["--firmware", str(baud_firmware(tmp_path, 34))]
    n = len(ROBOT.all_servo_ids())
    # 3 settings a servo (angle limits, return delay) first, then the baud phase: Ctrl-C comes
    # with the 4th baud write (servo 5's).
    on_write(u2d2, 3 * n + 4, lambda: os.kill(os.getpid(), signal.SIGINT))
    assert main(firmware("apply", u2d2.port_path, *fw)) == ExitCode.INTERRUPTED
    err = capsys.readouterr().err
    assert f"apply stopped after writing {3 * n + 3} of {4 * n} settings" in err
    assert "servos 2, 3, 4 now answer only at 57600 bit/s" in err
    assert "servo 5 (m2.lift) baud_rate = 34, which may or may not have taken" in err
    # The write in progress took (review24b): servo 5 is not said to be at the old rate.
    later = ", ".join(str(i) for i in ROBOT.all_servo_ids() if i > 5)
    assert f"servo 5 at one of the two rates, servos {later} still at the old rate" in err
    assert "it finds servos at either rate" in err
    assert [u2d2.servos[i].memory[4] for i in (2, 3, 4, 6)] == [34, 34, 34, 1]
    # A plain diff at 1 Mbps finds the moved servos at 57600 and lists what is left.
    assert main(firmware("diff", u2d2.port_path, *fw)) == ExitCode.OK
    captured = capsys.readouterr()
    assert "servos 2, 3, 4" in captured.err and "answer at 57600 bit/s" in captured.err
    assert "baud_rate" in captured.out
    assert main(firmware("apply", u2d2.port_path, *fw)) == ExitCode.OK
    assert f"all {n} servos answer at 57600 bit/s and match" in capsys.readouterr().out
    assert all(u2d2.servos[i].memory[4] == 34 for i in ROBOT.all_servo_ids())
    assert main(firmware("verify", u2d2.port_path, *fw, "--baud", "57600")) == ExitCode.OK


def test_servo_lost_in_the_baud_phase_is_caught_at_the_new_rate(
    u2d2: VirtualU2D2, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fw = ["--firmware", str(baud_firmware(tmp_path, 34))]
    n = len(ROBOT.all_servo_ids())
    vanished = u2d2.servos[5]  # its cable comes loose just as its baud rate is written
    on_write(u2d2, 3 * n + 4, lambda: vanished.memory.__setitem__(4, 207))
    # A servo that went silent looks like one that took the new rate, until it is looked for
    # there: the check at 57600 finds it missing.
    # Exit 5 as for any apply that stops (was 3), with what was written told first (was none).
    assert main(firmware("apply", u2d2.port_path, *fw)) == ExitCode.BUS
    out, err = capsys.readouterr()
    assert "do not all answer at 57600 bit/s" in err and "5 (m2.lift)" in err
    assert "run the same `robotctl firmware apply` again" in err
    assert "wrote " in out and "baud_rate" in out, out
    with u2d2.lock:
        vanished.memory[4] = 1  # back, still at 1 Mbps
    assert main(firmware("apply", u2d2.port_path, *fw)) == ExitCode.OK
    assert f"all {n} servos answer at 57600 bit/s and match" in capsys.readouterr().out
    assert main(firmware("verify", u2d2.port_path, *fw, "--baud", "57600")) == ExitCode.OK


def test_ctrl_c_while_checking_the_new_baud_rate_says_where_the_servos_are(
    u2d2: VirtualU2D2, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    """Every Ctrl-C of the audit's baud phase landed in the check at the new rate, which said
    only 'interrupted before it finished': not that every servo now runs at 57600."""
    from robot_ctl import provisioning

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt  # the user's Ctrl-C, as the check at the new rate begins

    fw = ["--firmware", str(baud_firmware(tmp_path, 34))]
    monkeypatch.setattr(provisioning, "verify", interrupted)
    assert main(firmware("apply", u2d2.port_path, *fw)) == ExitCode.INTERRUPTED
    out, err = capsys.readouterr()
    assert "while checking the servos at the new baud rate 57600 bit/s" in err, err
    assert "run the same `robotctl firmware apply` again" in err and "baud_rate" in out
    assert all(u2d2.servos[i].memory[4] == 34 for i in ROBOT.all_servo_ids())


def test_apply_over_two_baud_rates_writes_the_servos_at_the_final_rate_first_and_counts_all(
    u2d2: VirtualU2D2, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """One servo at 57600, the rest at 1 Mbps, the firmware's rate: once the 57600 group went
    first (its baud change before any other servo's settings), and a stop in the other group
    left its writes out of the account ("25 of 40" where 30 of 45 were)."""
    fw = tmp_path / "fw.yaml"
    fw.write_text("settings:\n  return_delay_time: 0\n  baud_rate: 1\n")
    odd = u2d2.servos[6]
    with u2d2.lock:
        odd.memory[4] = 34  # servo 6 at 57600
    n = len(ROBOT.all_servo_ids())
    first_group = 3 * (n - 1)  # angle limits and return delay of the servos at 1 Mbps
    on_write(u2d2, first_group + 2, lambda: odd.memory.__setitem__(4, 207))  # 6 goes silent
    argv = firmware("apply", u2d2.port_path, "--firmware", str(fw), "--baud", "57600")
    assert main(argv) == ExitCode.BUS
    err = capsys.readouterr().err
    total = 3 * n + 1  # and servo 6's baud change
    assert f"apply stopped after writing {first_group + 1} of {total} settings" in err, err
    assert "servo 6: 1" in err and "servo 2: 3" in err
    assert all(u2d2.servos[i].memory[5] == 0 for i in ROBOT.all_servo_ids() if i != 6)


def test_locked_servo_is_refused_before_any_write(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    count = on_write(u2d2, 10**9, lambda: None)
    with u2d2.lock:
        u2d2.servos[10].memory[47] = 1  # Lock: the last servo in write order
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "10 (m4.body) have their EEPROM locked" in err and "nothing was written" in err
    assert count[0] == 0


def test_a_locked_servo_at_another_baud_rate_is_refused_before_any_write(
    u2d2: VirtualU2D2, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The servos at the firmware's rate are written first; a Lock found only when the servo
    at the other rate was reached came after ten servos' EEPROM writes, and the refusal said
    'nothing was written'. Every group is checked before the first write."""
    fw = tmp_path / "fw.yaml"
    fw.write_text("settings:\n  return_delay_time: 0\n  baud_rate: 1\n")
    count = on_write(u2d2, 10**9, lambda: None)
    odd = u2d2.servos[6]
    with u2d2.lock:
        odd.memory[4] = 34  # servo 6 at 57600
        odd.memory[47] = 1  # and its EEPROM locked
    argv = firmware("apply", u2d2.port_path, "--firmware", str(fw), "--baud", "57600")
    assert main(argv) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "6 (m2.retract) have their EEPROM locked" in err and "nothing was written" in err
    assert count[0] == 0
    assert all(u2d2.servos[i].memory[5] != 0 for i in ROBOT.all_servo_ids())


def test_a_lock_found_at_the_second_rate_names_the_status_replies_restored_at_the_first(
    u2d2: VirtualU2D2, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Planning the first rate's servos writes Status Return Level 2 to one that answered PING
    only; a Lock found at the second rate then said 'nothing was written'."""
    fw = tmp_path / "fw.yaml"
    fw.write_text("settings:\n  return_delay_time: 0\n  baud_rate: 16\n")
    count = on_write(u2d2, 10**9, lambda: None)
    with u2d2.lock:
        for i in ROBOT.all_servo_ids():
            u2d2.servos[i].memory[4] = 34  # all at 57600 ...
        u2d2.servos[3].memory[16] = 0  # servo 3 answers PING only
        u2d2.servos[6].memory[4] = 1  # ... but servo 6 at 1 Mbps
        u2d2.servos[6].memory[47] = 1  # with its EEPROM locked
    argv = firmware("apply", u2d2.port_path, "--firmware", str(fw), "--baud", "57600")
    assert main(argv) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "6 (m2.retract) have their EEPROM locked" in err, err
    assert "nothing was written but Status Return Level 2 to servo(s) 3" in err, err
    assert count[0] == 1 and u2d2.servos[3].memory[16] == 2


def test_a_sigterm_mid_apply_is_named_in_its_account(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """SIGTERM acts as Ctrl-C in every command; the account of a stopped apply said
    'interrupted (Ctrl-C)' all the same."""
    on_write(u2d2, 3, lambda: os.kill(os.getpid(), signal.SIGTERM))
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.INTERRUPTED
    err = capsys.readouterr().err
    assert "Cause: interrupted (SIGTERM)" in err, err
    assert main(firmware("diff", u2d2.port_path, "--json")) == ExitCode.OK  # a later command
    capsys.readouterr()
    on_write(u2d2, 1, lambda: os.kill(os.getpid(), signal.SIGINT))
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.INTERRUPTED
    assert "Cause: interrupted (Ctrl-C)" in capsys.readouterr().err


def test_dry_run_lists_the_plan_and_writes_nothing(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    count = on_write(u2d2, 10**9, lambda: None)
    assert main(firmware("apply", u2d2.port_path, "--dry-run")) == ExitCode.OK
    out = capsys.readouterr().out
    assert "dry run: 44 settings differ on 11 of 11 servos" in out and "nothing was written" in out
    assert "nothing was written" in out
    assert count[0] == 0


@pytest.mark.parametrize(
    ("settings", "named"),
    [
        ("max_torque: 0", "too weak to move a joint"),
        ("temperature_limit: 90", "let a servo overheat"),  # register range 0..100
        ("min_voltage_limit: 150\n  max_voltage_limit: 160", "input-voltage alarm"),
        ("cw_compliance_margin: 200", "dead band of 200 ticks"),
        ("shutdown: 0", "overheating bit (4)"),
        ("baud_rate: 2", "not a baud-rate register value"),
    ],
)
def test_unusable_settings_are_refused_before_the_port_is_touched(
    u2d2: VirtualU2D2,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    settings: str,
    named: str,
) -> None:
    count = on_write(u2d2, 10**9, lambda: None)
    path = tmp_path / "bad.yaml"
    path.write_text(f"settings:\n  {settings}\n")
    assert main(firmware("apply", u2d2.port_path, "--firmware", str(path))) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert named in err and "bad.yaml:2" in err and "fix:" in err
    assert count[0] == 0


def test_a_servo_at_status_return_level_0_is_named_by_diff_and_restored_by_apply(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """Level 0 (PING only): nothing robotctl writes can be confirmed. `diff` names the servo
    and the fix; `apply` writes level 2 blind first, then the rest, and `verify` passes."""
    victim = ROBOT.all_servo_ids()[3]
    u2d2.servos[victim].memory[16] = 0
    assert main(firmware("diff", u2d2.port_path)) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert f"servo(s) {victim} " in err and "answer PING but not READ" in err, err
    assert "firmware apply" in err
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.OK
    out = capsys.readouterr().out
    assert "status_return_level" in out
    assert u2d2.servos[victim].memory[16] == 2
    assert main(firmware("verify", u2d2.port_path)) == ExitCode.OK


def test_run_and_scan_name_a_servo_that_answers_pings_only(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    victim = ROBOT.all_servo_ids()[3]
    u2d2.servos[victim].memory[16] = 0
    ids = ",".join(str(i) for i in ROBOT.all_servo_ids())
    assert main(["scan", "--port", u2d2.port_path, "--ids", ids, *LATENCY]) == ExitCode.BUS
    err = capsys.readouterr().err
    assert f"id {victim}: servo {victim} answers PING but not READ" in err, err
    code = main(
        ["run", "--port", u2d2.port_path, "--robot", str(ROBOT_FILE), "--gait", "body30",
         "--cycles", "1", "--no-telemetry", *LATENCY]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == ExitCode.CONFIG, err
    assert f"servo {victim} " in err and "answers PING but not READ (Status Return Level 0)" in err
    assert not any(u2d2.servos[i].memory[24] for i in ROBOT.all_servo_ids())  # torque stays off


def on_setting_read(u2d2: VirtualU2D2, servo_id: int, hook: Callable[[], None]) -> None:
    """Call `hook()` once, before the emulator executes the first READ of `servo_id`'s CW Angle
    Limit (address 6): the first setting an apply's planning reads, after its pings."""
    handle = u2d2.server.handle

    def watching(packet):  # type: ignore[no-untyped-def]
        if (
            packet.instruction == Instruction.READ
            and packet.id == servo_id
            and (packet.params[:1] == bytes([6]))
        ):
            u2d2.server.handle = handle  # type: ignore[method-assign]
            hook()
        return handle(packet)

    u2d2.server.handle = watching  # type: ignore[method-assign]


@pytest.mark.parametrize("dry_run", [[], ["--dry-run"]])
def test_a_locked_servo_and_one_holding_torque_are_refused_in_one_message(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str], dry_run: list[str]
) -> None:
    """Bus-tools audit 1: only the Lock was told; the user power-cycled for it, reran, and
    met the torque refusal (and --dry-run said the same)."""
    count = on_write(u2d2, 10**9, lambda: None)
    with u2d2.lock:
        u2d2.servos[10].memory[47] = 1  # Lock
        u2d2.servos[7].memory[24] = 1  # Torque Enable
    assert main(firmware("apply", u2d2.port_path, *dry_run)) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "2 problems; nothing was written:" in err, err
    assert "10 (m4.body) have their EEPROM locked" in err, err
    assert "7 (m3.body) have torque on" in err, err
    assert "fix: power-cycle the robot (Lock clears only at power-off)" in err, err
    assert "fix: power-cycle the robot (torque is off at power-on" in err, err
    assert err.count("nothing was written") == 1, err
    assert count[0] == 0


@pytest.mark.parametrize("dry_run", [[], ["--dry-run"]])
def test_problems_at_two_baud_rates_are_refused_in_one_message(
    u2d2: VirtualU2D2, tmp_path: Path, capsys: pytest.CaptureFixture[str], dry_run: list[str]
) -> None:
    """Servo 6 left at 57600 with its EEPROM locked, servo 7 at 1 Mbps holding torque: apply
    told only the first rate's torque (--dry-run told both); after the power cycle the rerun
    met the Lock."""
    fw = tmp_path / "fw.yaml"
    fw.write_text("settings:\n  return_delay_time: 0\n  baud_rate: 1\n")
    count = on_write(u2d2, 10**9, lambda: None)
    with u2d2.lock:
        u2d2.servos[6].memory[4] = 34  # servo 6 at 57600
        u2d2.servos[6].memory[47] = 1  # and its EEPROM locked
        u2d2.servos[7].memory[24] = 1  # servo 7 (1 Mbps) holds torque
    argv = firmware("apply", u2d2.port_path, "--firmware", str(fw), "--baud", "57600", *dry_run)
    assert main(argv) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "2 problems; nothing was written:" in err, err
    assert "6 (m2.retract) have their EEPROM locked" in err, err
    assert "7 (m3.body) have torque on" in err, err
    assert count[0] == 0


def test_apply_names_missing_and_foreign_servos_with_a_lock_in_one_message(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A servo missing, one of another model and one locked: three runs to find them out."""
    servos = {i: AX12AServo(i) for i in ROBOT.all_servo_ids() if i != 12}
    servos[4] = AX12AServo(4, model_number=29)
    servos[10].memory[47] = 1
    with VirtualU2D2(servos=servos) as device:
        count = on_write(device, 10**9, lambda: None)
        assert main(firmware("apply", device.port_path)) == ExitCode.CONFIG
        err = capsys.readouterr().err
        assert count[0] == 0
    assert "3 problems; nothing was written:" in err, err
    assert "do not answer: 12 (m4.retract)" in err and "firmware set-id" in err, err
    assert "4 is model 29" in err and "fit AX-12A servos" in err, err
    assert "10 (m4.body) have their EEPROM locked" in err, err


def test_diff_names_every_presence_problem_at_once(capsys: pytest.CaptureFixture[str]) -> None:
    servos = {i: AX12AServo(i) for i in ROBOT.all_servo_ids() if i != 12}
    servos[4] = AX12AServo(4, model_number=29)
    servos[9] = AX12AServo(9, status_return_level=0)
    with VirtualU2D2(servos=servos) as device:
        assert main(firmware("diff", device.port_path)) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "3 problems:" in err, err
    assert "servo(s) 9 (m3.retract) answer PING but not READ" in err, err
    assert "do not answer: 12 (m4.retract)" in err and "4 is model 29" in err, err
    assert "nothing was written" not in err, err  # diff writes nothing anyway


def lose_servo_5_replies(device: VirtualU2D2) -> None:
    on_setting_read(device, 5, lambda: device.faults.drop_replies(count=1000, servo_id=5))


def ctrl_c_at_servo_5(device: VirtualU2D2) -> None:
    on_setting_read(device, 5, lambda: os.kill(os.getpid(), signal.SIGINT))


def broken_firmware_file(device: VirtualU2D2, tmp_path: Path) -> list[str]:
    path = tmp_path / "bad.yaml"
    path.write_text("settings:\n  max_torque: 0\n")
    return ["--firmware", str(path)]


@pytest.mark.parametrize(
    ("ids", "setup", "code", "said"),
    [
        ([2, 3, 4, 5, 6, 7, 8, 9, 10, 11], None, ExitCode.CONFIG, "do not answer: 12"),
        (ROBOT.all_servo_ids(), lose_servo_5_replies, ExitCode.BUS, "servo 5"),
        (ROBOT.all_servo_ids(), ctrl_c_at_servo_5, ExitCode.INTERRUPTED, "interrupted (Ctrl-C)"),
        (ROBOT.all_servo_ids(), broken_firmware_file, ExitCode.CONFIG, "too weak"),
    ],
    ids=["missing-servo", "reads-lost", "ctrl-c", "bad-firmware-file"],
)
def test_every_apply_stop_before_the_first_write_says_nothing_was_written(
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    ids: list[int],
    setup: Callable[..., object] | None,
    code: ExitCode,
    said: str,
) -> None:
    """Bus-tools audit 3: these stops said what went wrong but not that no servo had been
    written, so a user could not tell whether the robot was half-configured."""
    with VirtualU2D2(ids=ids) as device:
        count = on_write(device, 10**9, lambda: None)
        extra: list[str] = []
        if setup is broken_firmware_file:
            extra = broken_firmware_file(device, tmp_path)
        elif setup is not None:
            setup(device)
        assert main(firmware("apply", device.port_path, *extra)) == code
        err = capsys.readouterr().err
        assert count[0] == 0
    assert said in err and "nothing was written" in err, err


def test_a_stop_before_the_first_setting_names_the_status_replies_restored(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A servo at Status Return Level 0 gets level 2 while the apply is planned; a missing
    servo then stopped it with 'apply stopped after writing 1 of 1 settings ...; not written: .'
    (a half sentence) instead of what the refusals say."""
    servos = {i: AX12AServo(i) for i in ROBOT.all_servo_ids() if i != 12}
    servos[3].memory[16] = 0
    with VirtualU2D2(servos=servos) as device:
        assert main(firmware("apply", device.port_path)) == ExitCode.CONFIG
        assert device.servos[3].memory[16] == 2
    err = capsys.readouterr().err
    assert "do not answer: 12 (m4.retract)" in err, err
    assert "nothing was written but Status Return Level 2 to servo(s) 3" in err, err


def test_the_account_of_a_stopped_apply_counts_the_status_replies_restored(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """Servo 3's level-2 restore is written while planning; the stop at the first setting then
    said 'after writing 0 of 44 settings (none)'."""
    with u2d2.lock:
        u2d2.servos[3].memory[16] = 0
    first = u2d2.servos[2]
    on_write(u2d2, 2, lambda: first.memory.__setitem__(4, 207))  # deaf at the first setting
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.BUS
    err = capsys.readouterr().err
    assert "apply stopped after writing 1 of 45 settings (servo 3: 1)" in err, err


def test_the_account_of_a_stop_at_the_first_rate_lists_the_other_rates_settings_unwritten(
    u2d2: VirtualU2D2, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Servo 6 at 57600, the rest at the firmware's 1 Mbps (written first): a stop there left
    servo 6's baud change out of 'not written'."""
    fw = tmp_path / "fw.yaml"
    fw.write_text("settings:\n  return_delay_time: 0\n  baud_rate: 1\n")
    with u2d2.lock:
        u2d2.servos[6].memory[4] = 34
    first = u2d2.servos[2]
    on_write(u2d2, 2, lambda: first.memory.__setitem__(4, 207))
    argv = firmware("apply", u2d2.port_path, "--firmware", str(fw), "--baud", "57600")
    assert main(argv) == ExitCode.BUS
    err = capsys.readouterr().err
    n = len(ROBOT.all_servo_ids())
    assert f"apply stopped after writing 1 of {3 * n + 1} settings" in err, err
    assert "servo 6: 4" in err.split("not written:")[1], err  # all its settings
