"""Gait parameters of the paper's extended Hildebrand framework (section "Gait prescription").

A gait is set by the body-wave amplitude Θ_body, the leg-excursion amplitude Θ_leg, the number of
spatial waves ξ (the same on body and legs, as in the paper), the duty factor D, the direction the
waves travel along the body, and the body–leg phase lag (τ_c = τ_b − lag). Angles are radians.

Directions:
- "retrograde" (default): every wave travels head to tail, module i lagging module 1 by
  2πξ(i−1)/n. With the conventions of DESIGN.md this drives the robot head first.
- "direct": every wave (body, contact, leg excursion) travels tail to head: the spatial phase
  offsets are negated, module i leading module 1 by 2πξ(i−1)/n. The default lag is negated too,
  lag = −(ξ/n + 1/2)π. Leg stance still moves each foot anterior to posterior, so a direct gait
  also drives the robot head first. (Checked in a scratch quasi-static Coulomb model, n = 4, 6, 8:
  with the negated lag body and leg waves add up and the lag lies near the speed optimum; keeping
  +(ξ/n + 1/2)π instead, or its ξ → −ξ form (−ξ/n + 1/2)π, makes the body wave push tail first.)

So in both directions lag = s(ξ/n + 1/2)π with s = +1 retrograde, −1 direct (`wave_sign`).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

from robot_ctl.errors import ConfigError

RETROGRADE = "retrograde"
DIRECT = "direct"
DIRECTIONS = (RETROGRADE, DIRECT)


def wrap_phase(angle_rad: float) -> float:
    """A phase (rad) wrapped into [0, 2π); -1e-17 gives 0, not 2π."""
    wrapped = math.fmod(angle_rad, 2.0 * math.pi)
    if wrapped < 0.0:
        wrapped += 2.0 * math.pi
    return 0.0 if wrapped >= 2.0 * math.pi else wrapped


def same_phase(a_rad: float, b_rad: float, tol_rad: float = 1e-9) -> bool:
    """True when two phases (rad) are the same angle: −π/2 and 3π/2 are."""
    return abs(wrap_phase(a_rad - b_rad + math.pi) - math.pi) <= tol_rad


@dataclass(frozen=True)
class GaitSource:
    """The gait file a gait was read from, and the line of each top-level key it sets."""

    path: str
    lines: tuple[tuple[str, int], ...] = ()

    def at(self, key: str) -> str:
        """`FILE:LINE` of `key`, or `FILE` for a key the file leaves at its default."""
        line = dict(self.lines).get(key)
        return f"{self.path}:{line}" if line else self.path


def gait_at(params: GaitParams, key: str) -> str:
    """`FILE:LINE: ` of gait-file key `key` for a message about the value of a gait read from a
    file ("" for a named gait): value errors found later (against the robot) name it too."""
    return "" if params.source is None else f"{params.source.at(key)}: "


@dataclass(frozen=True)
class GaitParams:
    """One gait: amplitudes in rad, ξ waves, duty factor D, wave direction, optional lag in rad.

    `phase_lag` None means the paper's optimal body–leg coordination, which depends on the number of
    modules n: lag = (ξ/n + 1/2)π (retrograde) or −(ξ/n + 1/2)π (direct).
    Raises ValueError for non-finite values, D outside (0, 1), ξ ≤ 0, a negative amplitude or an
    unknown direction.
    """

    name: str
    body_amp: float
    leg_amp: float
    xi: float = 1.0
    duty: float = 0.5
    direction: str = RETROGRADE
    phase_lag: float | None = None
    # The gait file it came from, for messages; not part of the gait (equal gaits compare equal).
    source: GaitSource | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"gait name must be a non-empty string, got {self.name!r}")
        for field_name in ("body_amp", "leg_amp", "xi", "duty"):
            _require_finite(field_name, getattr(self, field_name))
        if self.phase_lag is not None:
            _require_finite("phase_lag", self.phase_lag)
            object.__setattr__(self, "phase_lag", wrap_phase(self.phase_lag))  # 480° is 120°
        if self.body_amp < 0 or self.leg_amp < 0:
            raise ValueError(
                f"gait {self.name!r}: amplitudes must be >= 0 rad, got body_amp={self.body_amp}, "
                f"leg_amp={self.leg_amp}"
            )
        if not self.xi > 0.0:
            raise ValueError(f"gait {self.name!r}: xi (spatial waves) must be > 0, got {self.xi}")
        if not 0.0 < self.duty < 1.0:
            raise ValueError(
                f"gait {self.name!r}: duty factor must be strictly between 0 and 1, got {self.duty}"
            )
        if self.direction not in DIRECTIONS:
            raise ValueError(
                f"gait {self.name!r}: direction must be one of {', '.join(DIRECTIONS)}, "
                f"got {self.direction!r}"
            )

    @property
    def wave_sign(self) -> int:
        """+1 for retrograde (head-to-tail) waves, −1 for direct (tail-to-head) waves."""
        return 1 if self.direction == RETROGRADE else -1

    def contact_lag(self, n_modules: int) -> float:
        """The body–leg lag in rad actually used on `n_modules` modules: τ_c = τ_b − lag.

        The explicit `phase_lag` if set, else s(ξ/n + 1/2)π, s = +1 retrograde, −1 direct.
        """
        if n_modules < 2:
            raise ValueError(f"n_modules must be >= 2, got {n_modules}")
        if self.phase_lag is not None:
            return float(self.phase_lag)
        return self.wave_sign * (self.xi / n_modules + 0.5) * math.pi

    def to_dict(self, n_modules: int | None = None) -> dict[str, object]:
        """Plain-JSON view: rad, plus degrees (9 decimals) to display; with `n_modules`, the lag."""
        out: dict[str, object] = {
            "name": self.name,
            "body_amp": self.body_amp,
            "leg_amp": self.leg_amp,
            "body_deg": round(math.degrees(self.body_amp), 9),
            "leg_deg": round(math.degrees(self.leg_amp), 9),
            "xi": self.xi,
            "duty": self.duty,
            "direction": self.direction,
            "phase_lag": self.phase_lag,
        }
        if n_modules is not None:
            out["contact_lag"] = self.contact_lag(n_modules)
        return out


def _require_finite(field_name: str, value: object) -> None:
    """Raise ValueError unless `value` is a real (non-bool) finite number."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"gait {field_name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"gait {field_name} must be finite, got {value!r}")


def require_resolved_wave(params: GaitParams, n_modules: int) -> None:
    """Refuse a gait whose spatial waves the robot cannot show: n modules sample the wave once
    each, so ξ ≥ n/2 aliases (ξ = n/2 is a standing wave, ξ above it looks like
    ξ − n, a wave running the other way). Raises ConfigError naming ξ, n and the alias."""
    limit = n_modules / 2.0
    if params.xi < limit:
        return
    alias = (params.xi + limit) % n_modules - limit
    seen = "a standing wave" if math.isclose(abs(alias), limit) else f"xi {alias:g}"
    if not math.isclose(abs(alias), limit) and alias < 0:
        seen += ", a wave running the other way"
    raise ConfigError(
        f"{gait_at(params, 'xi')}gait {params.name!r}: xi {params.xi:g} spatial waves on "
        f"{n_modules} modules is at or above n/2 = {limit:g}: {n_modules} modules sample it "
        f"as {seen}",
        f"use xi below {limit:g} for this robot (the paper uses 1 and 1.3)",
    )
