"""Slip-angle statistics: what the circular mean of Ψ is worth is in its resultant length."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_ctl.model.slip import angle_statistics


def test_a_foot_slipping_medially_and_laterally_has_no_mean_direction() -> None:
    """Half the slip at Ψ = 0 (medial), half at π (lateral): sideways slip, fore–aft index 0.
    Its circular mean (±π/2) reads "fore–aft"; R = 0 says that mean is no direction."""
    psi = np.array([0.0, 0.0, math.pi, math.pi])
    mean, fore_aft, lateral, r = angle_statistics(psi, np.ones(4))
    assert fore_aft == pytest.approx(0.0, abs=1e-12) and lateral == 1.0
    assert r == pytest.approx(0.0, abs=1e-12)
    mean, fore_aft, lateral, r = angle_statistics(np.array([0.1, -0.1, 0.0]), np.ones(3))
    assert mean == pytest.approx(0.0, abs=1e-12) and r == pytest.approx((1 + 2 * math.cos(0.1)) / 3)


def test_weights_and_missing_angles() -> None:
    psi = np.array([math.pi / 2, 0.0, np.nan])
    _, fore_aft, lateral, r = angle_statistics(psi, np.array([3.0, 1.0, 5.0]))
    assert fore_aft == pytest.approx(0.75) and lateral == pytest.approx(0.25)
    assert r == pytest.approx(math.hypot(3, 1) / 4)
    assert all(math.isnan(x) for x in angle_statistics(psi, np.zeros(3)))
