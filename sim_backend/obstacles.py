"""The paper's Lego obstacle board and the bricks' reaction in the quasi-static force balance.

Board (paper, Methods "Lego field built up"): a 150 × 90 cm sheet in 1.5 × 1.5 cm cells, 100 cells
along its length (x) and 60 across (y); a 100 × 60 matrix of uniform random numbers, and a brick
on each of the 120 cells with the highest values. `ObstacleField.generate` does exactly that with a
seeded numpy generator; `save_csv`/`load_csv` keep one brick per line (`row,col,x_m,y_m`, row
along x, cell centres in board coordinates). In the world the board's corner (cell row 0, col 0,
outer corner) sits at `origin` (m) and its rows run along world +x.

Bricks are low: they resist feet that are on the floor, lifted feet pass over them, and the bodies
never touch them. A brick fills its cell (a square of side `cell_m`); a foot tip is a disc of
radius `foot_radius_m`. A stance foot within that radius of a brick is a contact: the brick pushes
it out along the brick's outward normal n with a force of at most F_b = κ N (N the foot's normal
load, κ = `climb_ratio`), never pulls. Pushed harder, the foot rides up the brick's edge: it
moves into the cell against F_b and, once its tip is inside the cell, stands on the brick like on
the floor until it is clear of it or lifts (`FootContacts`). This is the paper's assumption
(Eq. 6) of a constant reaction F from an obstacle. κ: a rounded foot tip of radius R against an
edge of height h, pushed horizontally, climbs it when the push exceeds N tan φ with cos φ =
1 − h/R (frictionless edge); h/R = 0.2, 0.3, 0.5 give κ = 0.75, 1.0, 1.7. The default κ = 1
(DEFAULT_CLIMB_RATIO, two floor frictions at μ = 0.5); a large κ (≳ 10) is a near-rigid wall.
By default only the foot tips meet bricks; `LegProbe` also samples the low outer part of each
leg's shaft (the world's `leg_reach_m`), whose touching samples share the leg's κ N.

How the reaction enters the force balance (`solve_contact_twists`): the quasi-static twist
minimises the dissipation Σ μN_j |v_j| (`robot_ctl.model.friction`); each contact adds the convex
one-sided Coulomb term F_b max(0, −n·v_j) (`BrickTerm`, smoothed with the floor friction's ε),
passed to `solve_twists` as its extra term. At the minimum its force on the foot, between 0 and
F_b along n, is the brick's reaction, and it enters the force and torque balance with the
friction forces: a foot pressed with less than F_b does not move into the brick, one pressed
harder slips into it (climbs) against F_b. Along the brick face and away from it the foot slips
with its ordinary Coulomb friction: the brick face itself is taken as frictionless.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot_ctl.errors import ConfigError
from robot_ctl.model.friction import TwistProblem, solve_twists, speed_scale

PAPER_ROWS = 100
PAPER_COLS = 60
PAPER_CELL_M = 0.015
PAPER_BRICKS = 120
DEFAULT_FOOT_RADIUS_M = 0.005
DEFAULT_CLIMB_RATIO = 1.0
CONTACT_EPS_LEVELS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-7)
CSV_HEADER = ("row", "col", "x_m", "y_m")


@dataclass(frozen=True)
class ObstacleField:
    """Bricks on a rows × cols board of square cells (`cell_m`, m), the board corner at `origin`.

    bricks (K, 2) int: (row, col) of each brick; row i spans x in origin_x + [i, i+1)·cell_m,
    col j spans y in origin_y + [j, j+1)·cell_m. climb_ratio κ: the most a brick pushes back on
    a foot, per newton of the foot's normal load (module docstring).
    """

    bricks: np.ndarray
    rows: int = PAPER_ROWS
    cols: int = PAPER_COLS
    cell_m: float = PAPER_CELL_M
    origin: tuple[float, float] = (0.0, 0.0)
    climb_ratio: float = DEFAULT_CLIMB_RATIO
    occupied: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        bricks = np.asarray(self.bricks, dtype=np.int64).reshape(-1, 2)
        if self.rows < 1 or self.cols < 1 or not (math.isfinite(self.cell_m) and self.cell_m > 0):
            raise ValueError(f"bad board {self.rows} × {self.cols} cells of {self.cell_m} m")
        if not (math.isfinite(self.climb_ratio) and self.climb_ratio > 0):
            raise ValueError(f"brick climb ratio {self.climb_ratio!r} must be a positive number")
        inside = (bricks[:, 0] >= 0) & (bricks[:, 0] < self.rows)
        inside &= (bricks[:, 1] >= 0) & (bricks[:, 1] < self.cols)
        if not inside.all():
            bad = bricks[~inside][0]
            raise ValueError(
                f"brick at row {bad[0]}, col {bad[1]} is off the {self.rows} × {self.cols} board"
            )
        grid = np.zeros((self.rows, self.cols), dtype=bool)
        grid[bricks[:, 0], bricks[:, 1]] = True
        object.__setattr__(self, "bricks", bricks)
        object.__setattr__(self, "occupied", grid)
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    # ------------------------------------------------------------------ making and storing

    @classmethod
    def generate(
        cls,
        seed: int | None = None,
        bricks: int = PAPER_BRICKS,
        rows: int = PAPER_ROWS,
        cols: int = PAPER_COLS,
        cell_m: float = PAPER_CELL_M,
        origin: tuple[float, float] = (0.0, 0.0),
        climb_ratio: float = DEFAULT_CLIMB_RATIO,
    ) -> ObstacleField:
        """The paper's procedure: uniform random rows × cols matrix, bricks on the `bricks`
        highest entries. Same seed, same board (numpy's default generator)."""
        if not 0 <= bricks <= rows * cols:
            raise ValueError(f"{bricks} bricks do not fit {rows} × {cols} cells")
        values = np.random.default_rng(seed).random((rows, cols))
        top = np.argsort(values, axis=None, kind="stable")[::-1][:bricks]
        cells = np.column_stack(np.unravel_index(top, (rows, cols)))
        order = np.lexsort((cells[:, 1], cells[:, 0]))
        return cls(cells[order], rows, cols, cell_m, origin, climb_ratio)

    @property
    def density(self) -> float:
        """Share of the cells that hold a brick (the paper's 120 / 6000 = 0.02)."""
        return self.bricks.shape[0] / (self.rows * self.cols)

    @property
    def size_m(self) -> tuple[float, float]:
        """Board length (x) and width (y) in m."""
        return self.rows * self.cell_m, self.cols * self.cell_m

    def brick_centres(self) -> np.ndarray:
        """(K, 2) brick centres in board coordinates (m, corner at 0)."""
        return (self.bricks + 0.5) * self.cell_m

    def placed(self, origin: tuple[float, float]) -> ObstacleField:
        """The same board with its corner at world `origin` (m)."""
        return ObstacleField(
            self.bricks, self.rows, self.cols, self.cell_m, origin, self.climb_ratio
        )

    def with_climb_ratio(self, climb_ratio: float) -> ObstacleField:
        """The same board with bricks of climb ratio κ = `climb_ratio` (F_b / N)."""
        return ObstacleField(
            self.bricks, self.rows, self.cols, self.cell_m, self.origin, climb_ratio
        )

    def reaction_limit(self, normal_load: np.ndarray) -> np.ndarray:
        """The most a brick pushes back on feet of normal load `normal_load` (N): κ N (N)."""
        return self.climb_ratio * np.asarray(normal_load, dtype=float)

    def save_csv(self, path: str | Path) -> None:
        """One brick per line: row, col and the cell centre (m, board coordinates)."""
        centres = self.brick_centres()
        with open(path, "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(CSV_HEADER)
            for (row, col), (x, y) in zip(self.bricks, centres, strict=True):
                writer.writerow((int(row), int(col), f"{x:.4f}", f"{y:.4f}"))

    @classmethod
    def load_csv(
        cls,
        path: str | Path,
        origin: tuple[float, float] = (0.0, 0.0),
        rows: int = PAPER_ROWS,
        cols: int = PAPER_COLS,
        cell_m: float = PAPER_CELL_M,
        climb_ratio: float = DEFAULT_CLIMB_RATIO,
    ) -> ObstacleField:
        """Read a board written by `save_csv` (or `tools/lego_field.py`); ConfigError naming the
        file, line and fix for anything else."""
        path = Path(path)
        fix = "make one with `python tools/lego_field.py --out DIR` (columns row,col,x_m,y_m)"
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as err:
            raise ConfigError(
                f"obstacle field {path}: cannot read it ({err.strerror})", fix
            ) from None
        lines = list(csv.reader(text.splitlines()))
        if not lines or tuple(c.strip() for c in lines[0]) != CSV_HEADER:
            raise ConfigError(
                f"obstacle field {path}: the first line must be {','.join(CSV_HEADER)}", fix
            )
        cells = []
        for number, line in enumerate(lines[1:], start=2):
            if not line:
                continue
            try:
                row, col = int(line[0]), int(line[1])
                x, y = float(line[2]), float(line[3])
            except (ValueError, IndexError):
                raise ConfigError(
                    f"obstacle field {path}, line {number}: {','.join(line)!r} is not "
                    "row,col,x_m,y_m",
                    fix,
                ) from None
            if abs(x - (row + 0.5) * cell_m) > 1e-3 or abs(y - (col + 0.5) * cell_m) > 1e-3:
                raise ConfigError(
                    f"obstacle field {path}, line {number}: centre ({x}, {y}) m does not match "
                    f"cell ({row}, {col}) of {cell_m * 100:g} cm",
                    "keep x_m, y_m the centre of cell (row, col) as tools/lego_field.py writes",
                )
            cells.append((row, col))
        try:
            cells_arr = np.array(cells, dtype=np.int64).reshape(-1, 2)
            return cls(cells_arr, rows, cols, cell_m, origin, climb_ratio)
        except ValueError as err:
            raise ConfigError(f"obstacle field {path}: {err}", fix) from None

    # ------------------------------------------------------------------ geometry

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (...) from world points (..., 2) to the nearest brick (m; negative
        inside a brick, +inf when none is within one cell) and that brick's outward normal
        (..., 2) at the closest point (zero where there is none)."""
        pts = np.asarray(points, dtype=float)
        lead = pts.shape[:-1]
        flat = pts.reshape(-1, 2)
        local = (flat - np.asarray(self.origin)) / self.cell_m
        base = np.floor(local).astype(np.int64)
        best = np.full(flat.shape[0], np.inf)
        normal = np.zeros_like(flat)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                i = base[:, 0] + di
                j = base[:, 1] + dj
                ok = (i >= 0) & (i < self.rows) & (j >= 0) & (j < self.cols)
                has = np.zeros(flat.shape[0], dtype=bool)
                has[ok] = self.occupied[i[ok], j[ok]]
                if not has.any():
                    continue
                # Offset from the brick's centre in cell units, then the box distance.
                d = local - np.column_stack((i + 0.5, j + 0.5))
                q = np.abs(d) - 0.5
                outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
                inside = np.minimum(q.max(axis=1), 0.0)
                dist = (outside + inside) * self.cell_m
                side = np.where(d >= 0, 1.0, -1.0)
                nrm = np.maximum(q, 0.0) * side
                length = np.linalg.norm(nrm, axis=1)
                # Inside the box: out through the nearest face.
                face = np.argmax(q, axis=1)
                inner = np.zeros_like(d)
                rows = np.arange(d.shape[0])
                inner[rows, face] = side[rows, face]
                safe = np.where(length > 0, length, 1.0)[:, None]
                unit = np.where((length > 0)[:, None], nrm / safe, inner)
                better = has & (dist < best)
                best[better] = dist[better]
                normal[better] = unit[better]
        return best.reshape(lead), normal.reshape(*lead, 2)


@dataclass(frozen=True)
class LegProbe:
    """Where a leg meets bricks: its tip and, with `reach_m` > 0, the low outer part of its shaft.

    The legs run from the hip (retraction axis) to the foot tip. A brick is lower than the
    retraction axis, so only the leg's outer part (within `reach_m` of the tip) can strike one;
    the probe samples it at `fractions` (S,) of the way from hip to tip (1 = the tip), no farther
    apart than the foot radius. A leg's distance to the bricks is that of its nearest sample;
    when it presses on bricks, every sample within the foot radius of one is a contact, and they
    share the leg's bounded reaction. A shaft struck from the side is pushed across itself: a leg
    sweeping fore and aft strikes bricks along its length, one sliding along its own axis only
    with its tip.
    """

    fractions: np.ndarray

    @classmethod
    def along(cls, leg_length_m: float, reach_m: float, spacing_m: float) -> LegProbe:
        """Samples every ≤ `spacing_m` over the outer `reach_m` of legs `leg_length_m` long (m)."""
        if not 0 <= reach_m <= leg_length_m:
            raise ValueError(f"leg reach {reach_m} m must lie within the leg's {leg_length_m} m")
        count = 1 + math.ceil(reach_m / spacing_m - 1e-9) if reach_m > 0 else 1
        return cls(1.0 - np.linspace(0.0, reach_m, count) / leg_length_m)

    def samples(self, hips: np.ndarray, feet: np.ndarray) -> np.ndarray:
        """The sample points (..., F, S, 2) of legs from `hips` to `feet` (..., F, 2), m; given
        the hips' and feet's velocities (m/s) instead, the samples' velocities."""
        return hips[..., None, :] + self.fractions[:, None] * (feet - hips)[..., None, :]

    def distances(
        self, field: ObstacleField, hips: np.ndarray, feet: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (..., F, S) m from each sample of legs from world `hips` to `feet`
        (..., F, 2) to its nearest brick, and that brick's outward normal (..., F, S, 2)."""
        return field.nearest(self.samples(hips, feet))

    @staticmethod
    def contacts(
        dist: np.ndarray, legs: np.ndarray, radius_m: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The samples (..., F, S) of the contact `legs` (..., F) that touch a brick (within
        `radius_m`, from sample distances `dist`), and each one's share of its leg's reaction."""
        touching = legs[..., None] & (dist <= radius_m)
        count = touching.sum(axis=-1, keepdims=True)
        return touching, np.where(touching, 1.0 / np.maximum(count, 1), 0.0)


class FootContacts:
    """Which stance legs press on a brick, step by step (legs F; distances from `LegProbe`).

    A stance leg whose tip (or probed shaft) is inside a brick (signed distance ≤ 0: it touched
    down there, or it was pushed over the brick's edge) stands on it (`on_top`) like on the floor
    until it is clear of every brick by more than its radius or lifts; any other stance leg
    within `radius_m` of a brick is a contact with that brick's outward normal.
    """

    def __init__(self, n_feet: int, radius_m: float = DEFAULT_FOOT_RADIUS_M) -> None:
        self.radius_m = radius_m
        self.on_top = np.zeros(n_feet, dtype=bool)

    def masks(self, dist: np.ndarray, stance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Contacts (K, F) and on-top states (K, F) over K steps with signed distances `dist`
        (K, F) m and `stance` (K, F), from the current state, without changing it."""
        on_top = self.on_top.copy()
        contact = np.zeros(dist.shape, dtype=bool)
        tops = np.zeros(dist.shape, dtype=bool)
        for i in range(dist.shape[0]):
            near = stance[i] & (dist[i] <= self.radius_m)
            on_top = near & (on_top | (dist[i] <= 0.0))
            contact[i] = near & ~on_top
            tops[i] = on_top
        return contact, tops

    def update(self, dist: np.ndarray, stance: np.ndarray) -> np.ndarray:
        """Advance the state to legs at signed distances `dist` (F,) m from their nearest bricks
        with `stance` (F,); returns the contact mask (F,)."""
        contact, tops = self.masks(dist[None], stance[None])
        self.on_top = tops[0]
        return contact[0]


@dataclass(frozen=True)
class ContactSolution:
    """Twists (B, 3) and the bricks' reaction forces on the feet (B, F, 2), in the problem's
    units (N for weights in N)."""

    twist: np.ndarray
    reaction: np.ndarray
    iterations: int


def solve_contact_twists(
    problem: TwistProblem,
    normals: np.ndarray,
    limit: np.ndarray,
    *,
    eps: float | np.ndarray | None = None,
    stiffness: np.ndarray | None = None,
    twist_pred: np.ndarray | None = None,
    start: np.ndarray | None = None,
    points: np.ndarray | None = None,
    shape_vel: np.ndarray | None = None,
) -> ContactSolution:
    """The twist of `robot_ctl.model.friction.solve_twists` with bricks resisting some feet.

    normals (B, F, 2): outward brick normal n_j at each contact foot; limit (B, F): the most the
    brick can push back, F_b (N; 0 where a foot touches no brick). Adds Σ F_b max(0, −n_j·v_j),
    smoothed like the floor friction (`BrickTerm`), to the dissipation; eps, stiffness,
    twist_pred and start as for `solve_twists` (eps None: its continuation from 1e-2 of the speed
    scale, the start being close). points, shape_vel (B, F, 2): where each leg touches its brick
    and that point's velocity in the body frame (m, m/s; default: the foot tips, `LegProbe`).
    Returns the twists and the reactions on the legs.
    """
    term = BrickTerm(problem, normals, limit, points, shape_vel)
    b = problem.points.shape[0]
    solution = solve_twists(
        problem,
        eps=eps,
        stiffness=stiffness,
        twist_pred=twist_pred,
        start=start,
        extra=term,
        eps_levels=CONTACT_EPS_LEVELS,
    )
    if eps is None:
        final_eps = speed_scale(problem) * CONTACT_EPS_LEVELS[-1]
    else:
        final_eps = np.broadcast_to(np.asarray(eps, dtype=float), (b,))
    return ContactSolution(
        solution.twist, term.reaction(solution.twist, final_eps), solution.iterations
    )


class BrickTerm:
    """The bricks' share of the dissipation, Σ_j F_j r(−n_j·v_j), for `solve_twists` (a
    `ConvexTerm`).

    r(x) = ½(x + sqrt(x² + ε²)) is max(0, x) smoothed at the floor friction's ε: a foot slipping
    into its brick (speed x = −n·v > 0) dissipates F_j x, one moving along or away from it nothing.
    Its force on the foot, F_j r'(x) n_j, is the brick's reaction, between 0 and F_j.
    """

    def __init__(
        self,
        problem: TwistProblem,
        normals: np.ndarray,
        limit: np.ndarray,
        points: np.ndarray | None = None,
        shape_vel: np.ndarray | None = None,
    ) -> None:
        n = np.asarray(normals, dtype=float)
        p = problem.points if points is None else points
        v = problem.shape_vel if shape_vel is None else shape_vel
        # a_j = A_jᵀ n_j: how the twist moves contact j along its normal; n·v = g0 + a·t.
        self.a = np.stack(
            (n[..., 0], n[..., 1], p[..., 0] * n[..., 1] - p[..., 1] * n[..., 0]), axis=-1
        )
        self.g0 = np.einsum("bfk,bfk->bf", n, v)
        self.limit = np.asarray(limit, dtype=float)
        self.normals = n

    def evaluate(
        self, rows: np.ndarray, twist: np.ndarray, eps: np.ndarray, need_hessian: bool
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Value (R,), gradient (R, 3) and Hessian (R, 3, 3) for problems `rows` (see
        `robot_ctl.model.friction.ConvexTerm`)."""
        a, limit = self.a[rows], self.limit[rows]
        into = -(self.g0[rows] + np.einsum("bfi,bi->bf", a, twist))
        e2 = (eps * eps)[:, None]
        root = np.sqrt(into * into + e2)
        value = 0.5 * (limit * (into + root)).sum(axis=1)
        if not need_hessian:
            return value, None, None
        slope = limit * 0.5 * (1.0 + into / root)
        grad = -np.einsum("bf,bfi->bi", slope, a)
        curvature = limit * 0.5 * e2 / (root * root * root)
        hess = np.einsum("bf,bfi,bfj->bij", curvature, a, a)
        return value, grad, hess

    def reaction(self, twist: np.ndarray, eps: np.ndarray) -> np.ndarray:
        """The bricks' forces on the feet (B, F, 2) at twists (B, 3), smoothing speeds eps (B,)."""
        into = -(self.g0 + np.einsum("bfi,bi->bf", self.a, twist))
        root = np.sqrt(into * into + (eps * eps)[:, None])
        return (self.limit * 0.5 * (1.0 + into / root))[..., None] * self.normals
