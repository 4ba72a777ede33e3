"""The paper's Lego obstacle board and blocked feet in the quasi-static force balance.

Board (paper, Methods "Lego field built up"): a 150 × 90 cm sheet in 1.5 × 1.5 cm cells, 100 cells
along its length (x) and 60 across (y); a 100 × 60 matrix of uniform random numbers, and a brick
on each of the 120 cells with the highest values. `ObstacleField.generate` does exactly that with a
seeded numpy generator; `save_csv`/`load_csv` keep one brick per line (`row,col,x_m,y_m`, row
along x, cell centres in board coordinates). In the world the board's corner (cell row 0, col 0,
outer corner) sits at `origin` (m) and its rows run along world +x.

Bricks are low: they stop feet that are on the floor, lifted feet pass over them, and the bodies
never touch them. A brick fills its cell (a square of side `cell_m`); a foot tip is a disc of
radius `foot_radius_m`. A stance foot within that radius of a brick is a contact: the brick may
push it out along the brick's outward normal n, with any force λ ≥ 0, and never pull.

How the reaction enters the force balance (`solve_contact_twists`): the quasi-static twist
minimises the dissipation Σ μN_j |v_j| (`robot_ctl.model.friction`); for each contact we add the
one-sided penalty ½ K min(0, n·v_j)², i.e. a stiff viscous wall acting only on slip *into* the
brick. At the minimum the wall force K max(0, −n·v_j) n is the brick's reaction λ n, and it enters
the force and torque balance with the friction forces. K = Σ μN / (1e-4 × speed scale), so a
blocked foot still moves into its brick at under 1e-4 of the problem's slip speed (over a 0.5 s
stance at 0.2 m/s that is 10 µm). Along the brick face and away from it the foot slips with its
ordinary Coulomb friction: the brick face itself is taken as frictionless. A foot that touches down
*on* a brick (its tip inside the cell) stands on it like on the floor until it leaves the brick or
lifts (`FootContacts`).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot_ctl.errors import ConfigError
from robot_ctl.model.friction import (
    TwistProblem,
    least_squares_twist,
    slip_velocities,
    speed_scale,
)

PAPER_ROWS = 100
PAPER_COLS = 60
PAPER_CELL_M = 0.015
PAPER_BRICKS = 120
DEFAULT_FOOT_RADIUS_M = 0.005
PENALTY_REL = 1e-4
CONTACT_EPS_LEVELS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-7)
CSV_HEADER = ("row", "col", "x_m", "y_m")
_ARMIJO = 1e-4
_MAX_HALVINGS = 40
_RIDGE = 1e-12


@dataclass(frozen=True)
class ObstacleField:
    """Bricks on a rows × cols board of square cells (`cell_m`, m), the board corner at `origin`.

    bricks (K, 2) int: (row, col) of each brick; row i spans x in origin_x + [i, i+1)·cell_m,
    col j spans y in origin_y + [j, j+1)·cell_m.
    """

    bricks: np.ndarray
    rows: int = PAPER_ROWS
    cols: int = PAPER_COLS
    cell_m: float = PAPER_CELL_M
    origin: tuple[float, float] = (0.0, 0.0)
    occupied: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        bricks = np.asarray(self.bricks, dtype=np.int64).reshape(-1, 2)
        if self.rows < 1 or self.cols < 1 or not (math.isfinite(self.cell_m) and self.cell_m > 0):
            raise ValueError(f"bad board {self.rows} × {self.cols} cells of {self.cell_m} m")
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
    ) -> ObstacleField:
        """The paper's procedure: uniform random rows × cols matrix, bricks on the `bricks`
        highest entries. Same seed, same board (numpy's default generator)."""
        if not 0 <= bricks <= rows * cols:
            raise ValueError(f"{bricks} bricks do not fit {rows} × {cols} cells")
        values = np.random.default_rng(seed).random((rows, cols))
        top = np.argsort(values, axis=None, kind="stable")[::-1][:bricks]
        cells = np.column_stack(np.unravel_index(top, (rows, cols)))
        order = np.lexsort((cells[:, 1], cells[:, 0]))
        return cls(cells[order], rows, cols, cell_m, origin)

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
        return ObstacleField(self.bricks, self.rows, self.cols, self.cell_m, origin)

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
            return cls(np.array(cells, dtype=np.int64).reshape(-1, 2), rows, cols, cell_m, origin)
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


class FootContacts:
    """Which stance feet are held by a brick, step by step (feet F, world positions in m).

    A foot that touches down with its tip inside a brick stands on it (`on_top`) until it is clear
    of every brick by more than its radius or lifts; any other stance foot within `radius_m` of a
    brick is a contact with that brick's outward normal.
    """

    def __init__(self, n_feet: int, radius_m: float = DEFAULT_FOOT_RADIUS_M) -> None:
        self.radius_m = radius_m
        self.on_top = np.zeros(n_feet, dtype=bool)
        self.stance = np.zeros(n_feet, dtype=bool)

    def update(
        self, field: ObstacleField, feet_world: np.ndarray, stance: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance the state to feet at `feet_world` (F, 2) with `stance` (F,); returns the
        contact mask (F,) and normals (F, 2)."""
        dist, normal = field.nearest(feet_world)
        touchdown = stance & ~self.stance
        on_top = stance & (self.on_top | (touchdown & (dist <= 0.0))) & (dist <= self.radius_m)
        self.on_top = on_top
        self.stance = stance.copy()
        contact = stance & ~on_top & (dist <= self.radius_m)
        return contact, np.where(contact[:, None], normal, 0.0)

    def peek(
        self, field: ObstacleField, feet_world: np.ndarray, stance: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Like `update` but without keeping the new state: (contact, normals, on_top)."""
        saved = self.on_top.copy(), self.stance.copy()
        contact, normal = self.update(field, feet_world, stance)
        on_top = self.on_top.copy()
        self.on_top, self.stance = saved
        return contact, normal, on_top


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
    contact: np.ndarray,
    *,
    eps: float | np.ndarray | None = None,
    stiffness: np.ndarray | None = None,
    twist_pred: np.ndarray | None = None,
    start: np.ndarray | None = None,
    penalty_rel: float = PENALTY_REL,
    max_iter_per_level: int = 40,
    rel_tol: float = 1e-13,
) -> ContactSolution:
    """The twist of `robot_ctl.model.friction.solve_twists` with bricks holding some feet.

    normals (B, F, 2): outward brick normal at each contact foot; contact (B, F) bool. Minimises
    Σ w_j sqrt(|v_j|² + ε²) + ½ (t − t_p)ᵀ diag(k) (t − t_p) + ½ K Σ_contacts min(0, n_j·v_j)²
    by safeguarded Newton steps on every problem at once; eps None runs the quasi-static ε
    continuation of the model (relative to its speed scale). Returns the twists and the reactions
    K max(0, −n·v) n on each foot (module docstring).
    """
    b = problem.points.shape[0]
    scale = speed_scale(problem)
    if eps is None:
        levels = [scale * lvl for lvl in CONTACT_EPS_LEVELS]
    else:
        levels = [np.broadcast_to(np.asarray(eps, dtype=float), (b,)).copy()]
    k = np.zeros((b, 3)) if stiffness is None else np.asarray(stiffness, dtype=float)
    tp = np.zeros((b, 3)) if twist_pred is None else np.asarray(twist_pred, dtype=float)
    if start is not None:
        t = np.array(start, dtype=float)
    elif twist_pred is not None:
        t = tp.copy()
    else:
        t = least_squares_twist(problem)
    w_total = problem.weights.sum(axis=1) + k[:, :2].sum(axis=1) * scale
    penalty = np.where(contact, (w_total / (penalty_rel * scale))[:, None], 0.0)
    n = np.asarray(normals, dtype=float)
    p = problem.points
    # a_j = A_jᵀ n_j: how the twist moves foot j along its normal.
    a = np.stack((n[..., 0], n[..., 1], p[..., 0] * n[..., 1] - p[..., 1] * n[..., 0]), axis=-1)
    g0 = np.einsum("bfk,bfk->bf", n, problem.shape_vel)
    tol = rel_tol * np.maximum(w_total, 1e-300) * scale
    iterations = 0
    for eps_level in levels:
        active = np.arange(b)
        for _ in range(max_iter_per_level):
            if active.size == 0:
                break
            iterations += 1
            parts = _Parts(problem, active, a, g0, penalty, k, tp, eps_level)
            value, grad, hess = parts.evaluate(t[active], need_hessian=True)
            trace = np.trace(hess, axis1=1, axis2=2)
            ridge = _RIDGE * np.where(trace > 0, trace, 1.0) + 1e-300
            step = -np.linalg.solve(hess + ridge[:, None, None] * np.eye(3), grad[..., None])[
                ..., 0
            ]
            slope = np.einsum("bi,bi->b", grad, step)
            done = -slope <= tol[active]
            alpha = np.ones(active.size)
            pending = ~done
            t_a = t[active]
            for _ in range(_MAX_HALVINGS):
                if not pending.any():
                    break
                idx = np.flatnonzero(pending)
                trial = t_a[idx] + alpha[idx, None] * step[idx]
                new_value = parts.subset(idx).evaluate(trial, need_hessian=False)[0]
                ok = new_value <= value[idx] + _ARMIJO * alpha[idx] * slope[idx]
                t_a[idx[ok]] = trial[ok]
                pending[idx[ok]] = False
                alpha[idx[~ok]] *= 0.5
            done |= pending
            t[active] = t_a
            active = active[~done]
    g = g0 + np.einsum("bfi,bi->bf", a, t)
    reaction = (penalty * np.maximum(-g, 0.0))[..., None] * n
    return ContactSolution(t, reaction, iterations)


class _Parts:
    """The objective of `solve_contact_twists` restricted to the problems `rows`."""

    def __init__(
        self,
        problem: TwistProblem,
        rows: np.ndarray,
        a: np.ndarray,
        g0: np.ndarray,
        penalty: np.ndarray,
        stiffness: np.ndarray,
        twist_pred: np.ndarray,
        eps: np.ndarray,
    ) -> None:
        self.problem = TwistProblem(
            problem.points[rows], problem.shape_vel[rows], problem.weights[rows]
        )
        self.a, self.g0, self.penalty = a[rows], g0[rows], penalty[rows]
        self.k, self.tp, self.eps = stiffness[rows], twist_pred[rows], eps[rows]

    def subset(self, idx: np.ndarray) -> _Parts:
        """The same objective for a subset of its problems."""
        out = object.__new__(_Parts)
        out.problem = TwistProblem(
            self.problem.points[idx], self.problem.shape_vel[idx], self.problem.weights[idx]
        )
        out.a, out.g0, out.penalty = self.a[idx], self.g0[idx], self.penalty[idx]
        out.k, out.tp, out.eps = self.k[idx], self.tp[idx], self.eps[idx]
        return out

    def evaluate(
        self, twist: np.ndarray, need_hessian: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value (B,), gradient (B, 3) and Hessian (B, 3, 3) (the last two only when asked)."""
        problem = self.problem
        v = slip_velocities(problem, twist)
        s = np.sqrt(np.einsum("bfk,bfk->bf", v, v) + (self.eps * self.eps)[:, None])
        w = problem.weights
        dt = twist - self.tp
        g = self.g0 + np.einsum("bfi,bi->bf", self.a, twist)
        into = np.minimum(g, 0.0)
        value = (w * s).sum(axis=1) + 0.5 * np.einsum("bi,bi,bi->b", self.k, dt, dt)
        value += 0.5 * (self.penalty * into * into).sum(axis=1)
        if not need_hessian:
            return value, np.empty(0), np.empty(0)
        p = problem.points
        px, py = p[..., 0], p[..., 1]
        ws = w / s
        gx, gy = ws * v[..., 0], ws * v[..., 1]
        grad = np.stack((gx.sum(1), gy.sum(1), (px * gy - py * gx).sum(1)), axis=1)
        grad += self.k * dt + np.einsum("bf,bfi->bi", self.penalty * into, self.a)
        ws3 = ws / (s * s)
        mxx = ws - ws3 * v[..., 0] ** 2
        myy = ws - ws3 * v[..., 1] ** 2
        mxy = -ws3 * v[..., 0] * v[..., 1]
        hess = np.empty((twist.shape[0], 3, 3))
        hess[:, 0, 0] = mxx.sum(1)
        hess[:, 1, 1] = myy.sum(1)
        hess[:, 0, 1] = hess[:, 1, 0] = mxy.sum(1)
        hess[:, 0, 2] = hess[:, 2, 0] = (px * mxy - py * mxx).sum(1)
        hess[:, 1, 2] = hess[:, 2, 1] = (px * myy - py * mxy).sum(1)
        hess[:, 2, 2] = (py * py * mxx - 2.0 * px * py * mxy + px * px * myy).sum(1)
        hess += self.k[:, :, None] * np.eye(3)
        pressed = self.penalty * (g < 0)
        hess += np.einsum("bf,bfi,bfj->bij", pressed, self.a, self.a)
        return value, grad, hess
