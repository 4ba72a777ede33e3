"""A mocap gap inside a cycle leaves its step length as the trial's (review25E).

`robot_ctl.analysis.cycles.segment_cycles` projected the cycle's CoG displacement on the circular
mean of the headings of the frames the cycle *has*. The mean module heading of body60 swings
±9° within a cycle (n = 6; ±11° at n = 8), so a cycle whose frames cover only part of it (a gap
under the 50 % coverage limit, e.g. markers lost for 0.9 s) gets a heading biased toward the
covered part, and its step shrinks by 1 − cos(bias), although the CoG at both cycle ends is
known exactly (now: the displacement's length, signed). Synthetic trial whose body follows the
quasi-static model (truth known): body60, cycle 2 with frames missing over 2.05–2.95 s: truth
45.434 cm, analyze was 45.263 cm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_ctl.analysis import analyze_trial
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


def test_gap_inside_a_cycle_does_not_change_its_step_length(tmp_path: Path) -> None:
    path = tmp_path / "gap.mcap"
    truth = write_synthetic_trial(
        path, SyntheticSpec(gait="body60", cycles=3.0, gaps=((2.05, 2.95),))
    )
    a = analyze_trial(path)
    cycles = a.cycles
    assert cycles.valid[1], cycles.reason  # 55 % coverage: a valid cycle, its ends known
    # the CoG ends are exact: the displacement is the true step
    assert float(np.hypot(*cycles.displacement[1])) == pytest.approx(
        float(truth.cycle_steps_m[1]), rel=1e-4
    )
    assert float(cycles.step_length_m[1]) == pytest.approx(float(truth.cycle_steps_m[1]), rel=1e-4)
