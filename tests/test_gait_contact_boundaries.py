"""Contact states at ticks that fall exactly on a stance/swing boundary (review24a).

The paper (Methods, Eq. general_hild): c_l(τ_c, 1) = 1 iff mod(τ_c, 2π) < 2πD, c_l(τ_c, i) =
c_l(τ_c − 2πξ(i−1)/n, 1), c_r = c_l(τ_c + π). So a foot whose wrapped contact phase is exactly 0
is in stance and one exactly at 2πD is in swing: the contact changes ON that tick.

`run` commands tick k at τ = 2π·freq·k/hz (README), and with the shipped gaits (ξ = 1, D = 0.5,
lag (ξ/n + ½)π) many ticks land exactly on a boundary (e.g. every half cycle for the tail module
of leg30 on six modules at the paper's lowest 33 Hz, 0.25 Hz). The reference below evaluates the
wrapped phase in exact rational degrees. The float phase rounds to just below 2π or 2πD at
some of them: before the generator took a phase within a rounding of a boundary as on it, that
module's contact (and its lift set point) changed one tick late, every cycle.
"""

from __future__ import annotations

import json
import math
from fractions import Fraction

import pytest

from robot_ctl.cli import main
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.cycle_table import period_ticks
from robot_ctl.gait import GaitGenerator, parse_gait
from robot_ctl.record.reader import open_trial
from sim_backend.virtual_u2d2 import VirtualU2D2

TWO_PI = 2.0 * math.pi


def paper_contacts_exact(
    n: int, tick: int, hz: int, freq: Fraction, module: int
) -> tuple[int, int]:
    """(c_l, c_r) of `module` (1 = head) at tick `tick`, ξ = 1, D = 0.5, default lag, exactly."""
    lag_deg = (Fraction(1, n) + Fraction(1, 2)) * 180
    u = (360 * freq * tick / hz - lag_deg - Fraction(360, n) * (module - 1)) % 360
    return (1 if u < 180 else 0), (1 if (u + 180) % 360 < 180 else 0)


def robot_phase(tick: int, hz: int, freq: Fraction) -> float:
    """τ of the targets of tick `tick` as TrialRunner.gait_tick computes it."""
    period = period_ticks(float(hz), float(freq))
    omega = TWO_PI * float(freq)
    return omega * ((tick % period) if period else tick) / hz


@pytest.mark.parametrize(
    ("gait", "n", "hz", "freq"),
    [
        ("leg30", 6, 33, Fraction(1, 4)),  # the paper's lowest set-point rate
        ("body60", 4, 50, Fraction(1, 4)),
        ("leg30", 4, 200, Fraction(1, 2)),  # README's default rate and frequency
        ("hybrid45_15", 8, 200, Fraction(1, 2)),
        ("hybrid45_15", 6, 200, Fraction(7, 10)),
    ],
)
def test_contact_changes_on_the_tick_its_phase_reaches_the_boundary(gait, n, hz, freq) -> None:
    generator = GaitGenerator(parse_gait(gait), n)
    wrong = []
    for tick in range(int(3 * hz / freq) + 1):  # three cycles, as `--cycles 3`
        targets = generator.at(robot_phase(tick, hz, freq))
        for module in range(1, n + 1):
            want = paper_contacts_exact(n, tick, hz, freq, module)
            got = (int(targets.contact_l[module - 1]), int(targets.contact_r[module - 1]))
            if got != want:
                wrong.append(f"tick {tick} module {module}: robot {got}, paper {want}")
    assert not wrong, f"{len(wrong)} contact states differ from the paper's rule: {wrong[:4]}"


@pytest.mark.slow
def test_trial_file_and_servos_get_the_contact_change_on_time(tmp_path) -> None:
    """End to end at the paper's lowest rate: `robotctl run --hz 33 --freq 0.25` on a virtual
    U2D2. At tick 22 the tail module's (module 6) left contact phase is exactly 0 (τ = π/3,
    τ_c − φ_6 = π/3 − 2π/3 − 5π/3 = −2π): its left foot lands, c_l = 1, and the lift set point
    starts towards +lift_angle (it used to keep c_l = 0 and the lift at −lift_angle a tick more).
    """
    robot = load_robot(default_robot_path(6))
    with VirtualU2D2(ids=robot.all_servo_ids()) as u2d2:
        rc = main(
            [
                "run", "--port", u2d2.port_path, "--latency-ms", "10", "--gait", "leg30",
                "--modules", "6", "--hz", "33", "--freq", "0.25", "--cycles", "0.25",
                "--record", str(tmp_path), "--no-telemetry",
            ]
        )  # fmt: skip
    assert rc == 0
    (trial,) = tmp_path.glob("*.mcap")
    with open_trial(trial) as reader:
        cmds = [json.loads(m.payload) for m in reader.iter_messages(["/cmd"])]
    gait = {c["tick"]: c for c in cmds if c["mode"] == "gait"}
    at22 = gait[22]
    lift6 = robot.modules[5].lift
    assert lift6 is not None
    lift_ticks = at22["goal_ticks"][at22["ids"].index(lift6.servo_id)]
    before = gait[21]["goal_ticks"][gait[21]["ids"].index(lift6.servo_id)]
    assert (at22["contact_l"][5], at22["contact_r"][5]) == (1, 0), (
        f"tick 22: module 6 contacts {at22['contact_l'][5]},{at22['contact_r'][5]}, paper 1,0"
    )
    assert lift_ticks > before, f"module 6 lift held at {lift_ticks} ticks (tick 21: {before})"
