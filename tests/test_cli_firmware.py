"""`robotctl firmware ...` end to end on the virtual U2D2 (real driver, pty, emulated servos)."""

from __future__ import annotations

import json
import shlex
from collections import Counter
from collections.abc import Iterator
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


class PacketCounter:
    """Counts the instruction packets the emulated servos receive, by instruction."""

    def __init__(self, u2d2: VirtualU2D2) -> None:
        self.counts: Counter[str] = Counter()
        handle = u2d2.server.handle

        def counting(packet):  # type: ignore[no-untyped-def]
            self.counts[Instruction(packet.instruction).name] += 1
            return handle(packet)

        u2d2.server.handle = counting  # type: ignore[method-assign]


@pytest.fixture
def u2d2() -> Iterator[VirtualU2D2]:
    with VirtualU2D2(ids=[1, *ROBOT.all_servo_ids()]) as device:  # id 1: a spare servo
        yield device


LATENCY = ["--latency-ms", "10"]
"""Reply timeout 22 ms instead of ~4: the emulator is a thread of this process on a loaded
2-core machine and may be descheduled for a few ms (as in test_bus_contract.py)."""


def firmware(action: str, port: str, *extra: str) -> list[str]:
    return ["firmware", action, "--port", port, "--robot", str(ROBOT_FILE), *LATENCY, *extra]


def test_apply_then_verify_is_clean_and_second_apply_sends_no_write(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    packets = PacketCounter(u2d2)
    assert main(firmware("diff", u2d2.port_path)) == ExitCode.OK
    out = capsys.readouterr().out
    assert "44 settings differ on 11 of 11 servos (EEPROM 44, RAM 0)" in out
    assert packets.counts["WRITE"] == 0

    assert main(firmware("apply", u2d2.port_path)) == ExitCode.OK
    out = capsys.readouterr().out
    assert "wrote 44 settings (EEPROM 44, RAM 0) on 11 of 11 servos" in out
    assert f"already matched (robot {ROBOT.source})" in out  # which file's limits (review29W 9)
    assert packets.counts["WRITE"] == 44

    assert main(firmware("verify", u2d2.port_path)) == ExitCode.OK
    assert "verified: all 11 servos of centipede-n4 match" in capsys.readouterr().out

    assert main(firmware("apply", u2d2.port_path)) == ExitCode.OK
    assert "nothing to write" in capsys.readouterr().out
    assert packets.counts["WRITE"] == 44  # not one more
    for servo_id in ROBOT.all_servo_ids():
        _, kind, joint = ROBOT.joint_by_id(servo_id)
        memory = u2d2.servos[servo_id].memory
        assert int.from_bytes(memory[6:8], "little") == joint.min_ticks, kind
        assert int.from_bytes(memory[8:10], "little") == joint.max_ticks, kind
        assert memory[5] == 0  # return delay time
    assert u2d2.servos[1].memory[5] == 250  # the spare is not part of the robot: untouched


def test_verify_fails_with_config_exit_code_and_json_lists_the_difference(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(firmware("apply", u2d2.port_path, "--json")) == ExitCode.OK
    assert len(json.loads(capsys.readouterr().out)) == 44
    with u2d2.lock:
        u2d2.servos[7].memory[48] = 90  # punch (RAM) drifted, e.g. after a power cycle
    assert main(firmware("verify", u2d2.port_path, "--json")) == ExitCode.CONFIG
    captured = capsys.readouterr()
    assert json.loads(captured.out) == [
        {"servo_id": 7, "joint": "m3.body", "item": "punch", "area": "RAM", "current": 90,
         "wanted": 32}
    ]  # fmt: skip
    assert "verify failed: 1 settings differ on 1 of 11 servos (EEPROM 0, RAM 1)" in captured.err
    assert main(firmware("apply", u2d2.port_path, "--area", "ram")) == ExitCode.OK
    assert main(firmware("verify", u2d2.port_path)) == ExitCode.OK


def test_missing_servo_exits_with_config_code(capsys: pytest.CaptureFixture[str]) -> None:
    ids = [i for i in ROBOT.all_servo_ids() if i != 12]
    with VirtualU2D2(ids=ids) as device:
        assert main(firmware("diff", device.port_path)) == ExitCode.CONFIG
    assert "do not answer: 12 (m4.retract)" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["diff", "verify", "apply"])
def test_no_servo_answering_is_a_bus_fault_naming_the_baud(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """audit18_servos 4: every servo at 57600 baud gave exit 3 (a config error); `run` and
    `scan` say 5 (the README's table: none answering is a bus fault) and point at --baud."""
    with VirtualU2D2(ids=ROBOT.all_servo_ids(), baud=57600) as device:
        assert main(firmware(command, device.port_path)) == ExitCode.BUS
    err = capsys.readouterr().err
    assert "no servo of robot" in err and "at 1000000 baud" in err and "--baud" in err, err


def test_set_id(u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["firmware", "set-id", "--port", u2d2.port_path, *LATENCY]
    assert main([*base, "--from", "1", "--to", "4"]) == ExitCode.CONFIG
    assert "id 4 is already taken" in capsys.readouterr().err
    assert main([*base, "--from", "77", "--to", "78"]) == ExitCode.CONFIG
    assert "no servo answers at id 77" in capsys.readouterr().err
    assert main([*base, "--from", "1", "--to", "13"]) == ExitCode.OK
    out, err = capsys.readouterr()
    assert "servo 1 is now id 13 (AX-12A" in out and "its servo_id in the robot YAML" in out
    assert "warning" not in err
    assert u2d2.servos[1].servo_id == 13
    assert main([*base, "--from", "1", "--to", "300"]) == ExitCode.USAGE
    capsys.readouterr()
    # Back to the factory id, as for a spare: told what that means (review29W 6).
    assert main([*base, "--from", "13", "--to", "1"]) == ExitCode.OK
    err = capsys.readouterr().err
    assert "warning: id 1 is the id every new AX-12A ships with" in err, err


def test_set_id_with_no_servo_answering_at_all_is_a_bus_fault_naming_port_and_baud(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """review29 1: every servo at 57600 baud gave exit 3 "no servo answers at id 1", where
    diff, apply, verify, scan and run give 5 and point at --baud."""
    with VirtualU2D2(ids=[2, 3, 4], baud=57600) as device:
        argv = ["firmware", "set-id", "--port", device.port_path, "--from", "1", "--to", "19"]
        assert main(argv) == ExitCode.BUS
        assert all(servo.servo_id != 19 for servo in device.servos.values())
    err = capsys.readouterr().err
    assert f"no servo answers on {device.port_path} at 1000000 baud" in err, err
    assert "nothing was changed" in err and "--baud" in err and "fix:" in err, err
    assert "Traceback" not in err


def test_set_id_checks_its_ids_before_the_port_and_says_what_else_it_wrote(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """audit20_bus 6 and 5: bad ids on a missing port were "cannot open serial port" (exit 5);
    a servo given Status Return Level 2 on the way was not told of."""
    for ids in (["--from", "300", "--to", "2"], ["--from", "3", "--to", "3"]):
        argv = ["firmware", "set-id", "--port", "/dev/no-such-u2d2", *ids]
        assert main(argv) == ExitCode.USAGE
        assert "no-such-u2d2" not in capsys.readouterr().err
    servos = {1: AX12AServo(1, status_return_level=0)}
    with VirtualU2D2(servos=servos) as device:
        argv = ["firmware", "set-id", "--port", device.port_path, *LATENCY]
        assert main([*argv, "--from", "1", "--to", "19"]) == ExitCode.OK
    out = capsys.readouterr().out
    assert "servo 1 was at Status Return Level 0" in out and "wrote level 2" in out, out
    assert "servo 1 is now id 19" in out


def test_bad_port_and_baud(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(firmware("diff", "/dev/does-not-exist")) == ExitCode.BUS
    assert "/dev/does-not-exist" in capsys.readouterr().err
    assert main(firmware("diff", "/dev/null", "--baud", "123")) == ExitCode.USAGE
    assert main(firmware("diff", "/dev/null", "--latency-ms", "0")) == ExitCode.USAGE


def test_verify_fix_repeats_the_settings_file_and_bus_flags_it_was_given(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str], tmp_path
) -> None:
    """Followed literally, the fix once dropped --firmware (and --baud): `apply` then used the
    shipped settings, and after a baud change found no servo at all."""
    from robot_ctl.config.firmware import default_firmware_path

    settings = tmp_path / "mine.yaml"
    settings.write_text(default_firmware_path().read_text())
    argv = firmware("verify", u2d2.port_path, "--firmware", str(settings), "--latency-ms", "10")
    assert main(argv) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert f"--firmware {settings}" in err and "--latency-ms 10" in err, err
    assert "EEPROM settings differ" in err and "RAM settings reset" not in err, err


def test_dry_run_says_the_apply_would_be_refused_for_torque_and_ram_only_applies(
    u2d2: VirtualU2D2, capsys: pytest.CaptureFixture[str]
) -> None:
    """After `run --keep-torque` a dry run listed the EEPROM writes and exited 0, and the real
    apply then failed; `--area ram` said every servo matched when only EEPROM did not."""
    with u2d2.lock:
        u2d2.servos[7].memory[24] = 1  # Torque Enable: the joint holds
    assert main(firmware("apply", u2d2.port_path, "--dry-run")) == ExitCode.CONFIG
    out, err = capsys.readouterr()
    assert "dry run: 44 settings differ" in out and "nothing was written" in out, out
    assert "servo(s) 7 (m3.body) have torque on" in err, err
    assert main(firmware("apply", u2d2.port_path, "--area", "ram")) == ExitCode.OK
    out = capsys.readouterr().out
    assert "nothing to write: the RAM settings of all 11 servos of centipede-n4 match" in out
    assert main(firmware("apply", u2d2.port_path)) == ExitCode.CONFIG
    assert "have torque on" in capsys.readouterr().err
    assert u2d2.servos[7].memory[5] == 250  # nothing written: the factory return delay


def test_a_servo_alarmed_by_its_own_voltage_limit_can_be_repaired(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """audit18_servos 3: a servo whose min_voltage_limit (13 V) lies above the supply raised
    the input-voltage alarm on every reply, so diff, apply and --dry-run all stopped with exit 6
    and no command could write the limit that clears it. audit20_bus 1: the shipped firmware
    file held no voltage or temperature limit, so `run`'s fix (`firmware apply`) wrote none."""
    from robot_ctl.hal.control_table import CONTROL_TABLE

    victim = ROBOT.all_servo_ids()[3]
    volts, heat = CONTROL_TABLE["min_voltage_limit"], CONTROL_TABLE["temperature_limit"]
    with VirtualU2D2(ids=ROBOT.all_servo_ids()) as device:
        device.servos[victim].write_memory(volts.address, bytes([130]))  # 13.0 V
        device.servos[victim + 1].write_memory(heat.address, bytes([30]))  # 30 °C
        assert main(firmware("diff", device.port_path)) == ExitCode.OK
        out = capsys.readouterr().out
        assert "min_voltage_limit" in out and "temperature_limit" in out, out
        assert main(firmware("apply", device.port_path)) == ExitCode.OK
        capsys.readouterr()
        assert device.servos[victim].memory[volts.address] == 60
        assert device.servos[victim + 1].memory[heat.address] == 70
        assert main(firmware("verify", device.port_path)) == ExitCode.OK


def test_the_printed_apply_command_quotes_paths_with_spaces(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """review28S 11: `verify` told to run `robotctl firmware apply --port /…/my port --robot
    /…/my robot.yaml`, which pasted into a shell gives other words."""
    robot = tmp_path / "my robot.yaml"
    robot.write_text(ROBOT_FILE.read_text())
    port_link = tmp_path / "my port"
    with VirtualU2D2(ids=ROBOT.all_servo_ids()) as device:
        port_link.symlink_to(device.port_path)
        code = main(["firmware", "verify", "--port", str(port_link), "--robot", str(robot)])
    err = capsys.readouterr().err
    assert code == ExitCode.CONFIG, err  # fresh servos differ from the firmware config
    words = shlex.split(err.split("`")[1])
    assert words[:3] == ["robotctl", "firmware", "apply"], words
    assert words[words.index("--port") + 1] == str(port_link), words
    assert words[words.index("--robot") + 1] == str(robot), words
