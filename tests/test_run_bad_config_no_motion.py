"""Bad robot configs, gait files and flags reach `robotctl run` against the virtual U2D2
(review24d); each must exit with its documented code and no WRITE / SYNC_WRITE may reach the servos.
A config whose joints are mounted reversed (direction -1) must reach the servos mirrored."""

from __future__ import annotations

import struct
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from robot_ctl.cli import main
from robot_ctl.config import default_robot_path, load_robot
from sim_backend.protocol1 import Instruction
from sim_backend.virtual_u2d2 import VirtualU2D2

BASE = default_robot_path(4).read_text(encoding="utf-8")
IDS = load_robot(default_robot_path(4)).all_servo_ids()
GOAL_POSITION = 30


class Counting:
    """The virtual U2D2 with every instruction it executes logged (the real server runs)."""

    def __init__(self, dev: VirtualU2D2) -> None:
        self.packets: list[tuple[int, int, bytes]] = []
        self.lock = threading.Lock()
        handle = dev.server.handle

        def logged(packet):  # type: ignore[no-untyped-def]
            with self.lock:
                self.packets.append((packet.id, packet.instruction, bytes(packet.params)))
            return handle(packet)

        dev.server.handle = logged  # type: ignore[method-assign]

    def writes(self) -> list[tuple[int, int, bytes]]:
        with self.lock:
            return [
                p
                for p in self.packets
                if p[1] in (Instruction.WRITE, Instruction.REG_WRITE, Instruction.SYNC_WRITE)
            ]


@pytest.fixture
def u2d2() -> Iterator[tuple[VirtualU2D2, Counting]]:
    with VirtualU2D2(ids=IDS) as dev:
        yield dev, Counting(dev)


def _robot(tmp_path: Path, old: str, new: str) -> Path:
    assert old in BASE
    path = tmp_path / "robot.yaml"
    path.write_text(BASE.replace(old, new), encoding="utf-8")
    return path


def _run(port: str, robot: Path, gait: str = "body30", *extra: str) -> int:
    return main(
        [
            "run", "--port", port, "--latency-ms", "10", "--robot", str(robot), "--gait", gait,
            "--hz", "50", "--freq", "0.5", "--cycles", "0.1", "--no-telemetry", *extra,
        ]
    )  # fmt: skip


BODY7 = "servo_id:  7, zero_offset_ticks: 512, direction: 1, min_ticks: 188, max_ticks: 836"


@pytest.mark.parametrize(
    ("old", "new", "gait", "code"),
    [
        # an id used twice: invalid config
        ("servo_id:  8,", "servo_id:  5,", "body30", 3),
        # a servo id the bus does not have (non-consecutive numbering, servo not renumbered)
        ("servo_id: 10,", "servo_id: 40,", "body30", 3),
        # a zero offset near the top of the tick range: the servo (at 512) stands outside it
        (BODY7, BODY7.replace("512", "1000").replace("188", "900").replace("836", "1023"),
         "body5", 3),
        # limits that cut into the gait: unsafe
        (BODY7, BODY7.replace("188", "450"), "body30", 4),
    ],
)  # fmt: skip
def test_bad_robot_writes_nothing(
    tmp_path: Path, u2d2: tuple[VirtualU2D2, Counting], old: str, new: str, gait: str, code: int
) -> None:
    dev, counter = u2d2
    rc = _run(dev.port_path, _robot(tmp_path, old, new), gait)
    assert rc == code
    assert counter.writes() == []


def _goals_of(counter: Counting, servo_id: int) -> list[int]:
    goals = []
    for _, instr, params in counter.writes():
        if instr != Instruction.SYNC_WRITE or params[0] != GOAL_POSITION:
            continue
        length = params[1]
        for k in range(2, len(params), length + 1):
            if params[k] == servo_id:
                goals.append(struct.unpack_from("<H", params, k + 1)[0])
    return goals


@pytest.mark.slow
def test_direction_minus_one_reaches_the_servo_mirrored(tmp_path: Path) -> None:
    """The same gait on a robot whose module 3 body servo is mounted reversed: the goals sent to
    servo 7 are the mirror image about its zero offset (512) of those of the plain robot."""
    runs = []
    for direction in ("1", "-1"):
        with VirtualU2D2(ids=IDS) as dev:
            counter = Counting(dev)
            robot = _robot(
                tmp_path, BODY7, BODY7.replace("direction: 1", f"direction: {direction}")
            )
            assert _run(dev.port_path, robot, "body30") == 0
            runs.append(_goals_of(counter, 7))
    plain, mirrored = runs
    assert plain and mirrored
    assert max(abs(g - 512) for g in plain) > 50  # the gait moved the joint
    peak_plain = max(plain, key=lambda g: abs(g - 512))
    peak_mirrored = max(mirrored, key=lambda g: abs(g - 512))
    assert abs((peak_plain - 512) + (peak_mirrored - 512)) <= 2


def test_a_real_port_run_with_the_template_calibration_is_warned(
    tmp_path: Path, u2d2: tuple[VirtualU2D2, Counting], capsys: pytest.CaptureFixture[str]
) -> None:
    """review29W 2: `run --port` with the shipped robot (or a copy never calibrated) ran
    without a word, though a joint's zero offset and sign decide where the real joint goes."""
    dev, _ = u2d2
    copy = tmp_path / "mine.yaml"
    copy.write_text(BASE, encoding="utf-8")
    assert _run(dev.port_path, copy, "body15") == 0
    err = capsys.readouterr().err
    assert (
        f"warning: robot centipede-n4 ({copy}) has the zero offsets and directions of the " in err
    )
    assert "shipped template robot_n4.yaml" in err and "robotctl scan" in err, err
    calibrated = _robot(
        tmp_path, BODY7, BODY7.replace("zero_offset_ticks: 512", "zero_offset_ticks: 509")
    )
    assert _run(dev.port_path, calibrated, "body15") == 0
    assert "shipped template" not in capsys.readouterr().err
