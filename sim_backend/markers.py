"""Simulated mocap markers: one per module (as on the robot), optional foot markers, noise, gaps.

Marker order: module 1..n (the head first) at the module centres, `height_m` above the floor;
then, with `foot_markers`, the feet of module 1 (left, right), module 2, ... at `foot_height_m`.
The simulated NatNet server turns marker k into rigid body k + 1 ("module_<k+1>"), so foot markers
appear there as bodies n + 1 .. 3n.

Noise: independent Gaussian per coordinate, σ = `noise_m`. Occlusions: each marker is a two-state
Markov chain advanced once per frame: a visible marker drops out with probability
`dropout_rate`, an occluded one comes back with probability 1 / `dropout_frames` (the mean gap
length in frames), so the long-run occluded share is r·L / (1 + r·L). An occluded marker is a row
of NaN (the server leaves it out and reports its rigid body untracked). Everything random comes
from one numpy generator seeded with `seed`: the same seed and the same frame times give the same
markers.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

BodiesAt = Callable[[float], "tuple[np.ndarray, np.ndarray, np.ndarray] | None"]
"""bodies_at(t) -> (module centres (n, 2) m, headings (n,) rad, feet (n, 2, 2) m) or None."""


@dataclass(frozen=True)
class MarkerConfig:
    """Which markers, where, and how imperfect (m, probabilities per frame, frames)."""

    height_m: float = 0.05
    foot_markers: bool = False
    foot_height_m: float = 0.005
    noise_m: float = 0.0
    dropout_rate: float = 0.0
    dropout_frames: float = 10.0
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("height_m", "foot_height_m", "noise_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= 1.0):
                raise ValueError(f"marker {name} = {value!r} must be within 0..1 m")
        if not 0.0 <= self.dropout_rate < 1.0:
            raise ValueError(f"marker dropout_rate {self.dropout_rate!r} must be within [0, 1)")
        if not (math.isfinite(self.dropout_frames) and self.dropout_frames >= 1.0):
            raise ValueError(f"marker dropout_frames {self.dropout_frames!r} must be >= 1")

    def count(self, n_modules: int) -> int:
        """Number of markers for `n_modules` modules."""
        return n_modules * (3 if self.foot_markers else 1)


class MarkerSynth:
    """Marker positions (M, 3) in m and orientations (M, 4) of the world's robot at a time t.

    `bodies_at(t)` gives the world's state (e.g. `SimWorld.bodies_at`); before it has one,
    every marker is unseen (NaN rows, as `unseen`): there is no pose to show, and a made-up one
    would be measured as motion. Randomness advances only when t moves forward, so asking twice
    for the same frame gives the same markers.
    """

    def __init__(self, bodies_at: BodiesAt, n_modules: int, config: MarkerConfig) -> None:
        self.bodies_at = bodies_at
        self.n = n_modules
        self.config = config
        self.count = config.count(n_modules)
        self._rng = np.random.default_rng(config.seed)
        self._occluded = np.zeros(self.count, dtype=bool)
        self._last_t: float | None = None
        self._last_positions = self.unseen()  # until the world has a state
        self._last_quats = np.tile((0.0, 0.0, 0.0, 1.0), (self.count, 1))
        self._lock = threading.Lock()
        self.frames = 0
        self.occluded_frames = 0

    def true_positions(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Noise-free marker positions (M, 3) and headings (M,) at t, or None before any state."""
        state = self.bodies_at(t)
        if state is None:
            return None
        centres, headings, feet = state
        cfg = self.config
        pos = np.column_stack((centres, np.full(self.n, cfg.height_m)))
        heading = np.asarray(headings, dtype=float)
        if cfg.foot_markers:
            flat = np.asarray(feet, dtype=float).reshape(-1, 2)
            pos = np.vstack(
                (pos, np.column_stack((flat, np.full(flat.shape[0], cfg.foot_height_m))))
            )
            heading = np.concatenate((heading, np.repeat(heading, 2)))
        return pos, heading

    def unseen(self) -> np.ndarray:
        """A frame of markers none of which was seen (M, 3): every row NaN."""
        return np.full((self.count, 3), np.nan)

    def positions(self, t: float) -> np.ndarray:
        """Measured markers (M, 3) in m at t (s): true positions plus noise, NaN rows for
        occluded ones (all of them before the world has a state)."""
        with self._lock:
            if self._last_t is not None and t <= self._last_t:
                return self._last_positions.copy()
            truth = self.true_positions(t)
            if truth is None:
                return self._last_positions.copy()
            pos, heading = truth
            cfg = self.config
            if cfg.dropout_rate > 0:
                u = self._rng.random(self.count)
                recover = u < 1.0 / cfg.dropout_frames
                drop = u < cfg.dropout_rate
                self._occluded = np.where(self._occluded, ~recover, drop)
            if cfg.noise_m > 0:
                pos = pos + self._rng.normal(0.0, cfg.noise_m, pos.shape)
            out = pos.copy()
            out[self._occluded] = np.nan
            self._last_t = t
            self._last_positions = out
            half = 0.5 * heading
            self._last_quats = np.column_stack(
                (np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half))
            )
            self.frames += 1
            self.occluded_frames += int(self._occluded.sum())
            return out.copy()

    def orientations(self, t: float) -> np.ndarray:
        """Quaternions (qx, qy, qz, qw) (M, 4) of the module headings at the last `positions`
        call (a rotation about +z; foot markers take their module's)."""
        with self._lock:
            return self._last_quats.copy()
