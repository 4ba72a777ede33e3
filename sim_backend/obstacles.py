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
Bricks have no height in the stance contacts; with the world's `swing_stall` a brick of
`DEFAULT_BRICK_HEIGHT_M` also stops a raised foot that grazes it and with it its leg pair's
retraction servo (`SwingStall`).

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
from robot_ctl.input_files import not_utf8_error, read_input_text, unreadable_kind
from robot_ctl.model.friction import TwistProblem, speed_scale
from sim_backend.twist_solver import BrickArrays, solve_twists_fast

PAPER_ROWS = 100
PAPER_COLS = 60
PAPER_CELL_M = 0.015
PAPER_BRICKS = 120
DEFAULT_FOOT_RADIUS_M = 0.005
DEFAULT_CLIMB_RATIO = 1.0
DEFAULT_BRICK_HEIGHT_M = 0.0114
"""A Lego brick's height with its studs (9.6 mm + 1.8 mm); only the swing stall uses it."""
CONTACT_EPS_LEVELS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-7)
CSV_HEADER = ("row", "col", "x_m", "y_m")
_PAD = 3
"""Empty cells around the board in `ObstacleField._padded`: `nearest` clips a point's cell to
two cells off the board and looks one cell further."""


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
    _padded: np.ndarray = field(init=False, repr=False, compare=False)
    _near: np.ndarray = field(init=False, repr=False, compare=False)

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
        padded = np.zeros((self.rows + 2 * _PAD, self.cols + 2 * _PAD), dtype=bool)
        padded[_PAD:-_PAD, _PAD:-_PAD] = grid  # for `nearest`
        near = np.zeros_like(padded)  # cells with a brick in their 3 × 3 neighbourhood
        h, w = padded.shape
        for di, dj in _NEIGHBOURS:
            near[1:-1, 1:-1] |= padded[1 + di : h - 1 + di, 1 + dj : w - 1 + dj]
        object.__setattr__(self, "_padded", padded)
        object.__setattr__(self, "_near", near)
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

    def turned(self, quarter_turns: int) -> ObstacleField:
        """The board turned counter-clockwise by `quarter_turns` × 90° in the plane, as a board
        whose rows run along world +x again (its cells are square: the turn is exact); its
        corner is left for `placed` to set."""
        k = quarter_turns % 4
        if k == 0:
            return self
        row, col = self.bricks[:, 0], self.bricks[:, 1]
        rows, cols = self.rows, self.cols
        if k == 1:  # the board's +x along world +y: column c becomes row cols-1-c
            bricks, shape = np.column_stack((cols - 1 - col, row)), (cols, rows)
        elif k == 2:
            bricks, shape = np.column_stack((rows - 1 - row, cols - 1 - col)), (rows, cols)
        else:
            bricks, shape = np.column_stack((col, rows - 1 - row)), (cols, rows)
        return ObstacleField(bricks, shape[0], shape[1], self.cell_m, self.origin, self.climb_ratio)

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
        """Read a board written by `save_csv` (or `tools/lego_field.py`), its corner at world
        `origin` (m); ConfigError naming the file, line and fix for anything else: a wrong
        header (the line found is shown), a line that is not exactly row,col,x_m,y_m, a centre
        (m) that is not finite or not its cell's, a cell given twice, a cell off the board, and
        a board without bricks (that is the flat floor). A UTF-8 byte-order mark (Excel's "CSV
        UTF-8") and blank lines, also Excel's all-empty ones (",,,"), are accepted."""
        path = Path(path)
        fix = "make one with `python tools/lego_field.py --out DIR` (columns row,col,x_m,y_m)"
        kind = unreadable_kind(path)
        if kind is not None:
            raise ConfigError(f"obstacle field {path} is {kind}, not a CSV file", fix)
        try:
            text = read_input_text(path, encoding="utf-8-sig")
        except FileNotFoundError:
            raise ConfigError(
                f"obstacle field {path}: no such file",
                f"check the path given to --field (or field: csv: in the --world file), or {fix}",
            ) from None
        except OSError as err:
            raise ConfigError(
                f"obstacle field {path}: cannot read it ({err.strerror})", fix
            ) from None
        except UnicodeDecodeError as err:
            if b"\0" in err.object:
                raise ConfigError(f"obstacle field {path}: not a text (CSV) file", fix) from None
            raise not_utf8_error(path, "obstacle field CSV", err) from None
        header = ",".join(CSV_HEADER)
        try:
            lines = list(csv.reader(text.splitlines()))
        except csv.Error as err:
            raise ConfigError(f"obstacle field {path}: not a CSV file ({err})", fix) from None
        if not lines:
            raise ConfigError(
                f"obstacle field {path} is empty: its first line must be {header}", fix
            )
        if tuple(c.strip() for c in lines[0]) != CSV_HEADER:
            raise ConfigError(
                f"obstacle field {path}: the first line must be {header}, found "
                f"{text.splitlines()[0][:80]!r}",
                fix,
            )
        cells: list[tuple[int, int]] = []
        seen: dict[tuple[int, int], int] = {}
        for number, line in enumerate(lines[1:], start=2):
            if not any(c.strip() for c in line):
                continue
            where = f"obstacle field {path}, line {number}"
            if len(line) != len(CSV_HEADER):
                raise ConfigError(
                    f"{where}: {','.join(line)!r} has {len(line)} columns, not the "
                    f"{len(CSV_HEADER)} of {header}",
                    f"give one brick per line as {header}, nothing else (or regenerate: {fix})",
                )
            try:
                row, col = int(line[0]), int(line[1])
                x, y = float(line[2]), float(line[3])
            except ValueError:
                raise ConfigError(f"{where}: {','.join(line)!r} is not {header}", fix) from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ConfigError(
                    f"{where}: centre ({line[2].strip()}, {line[3].strip()}) is not a finite "
                    "number",
                    "give x_m, y_m as the centre of cell (row, col) in m, as "
                    "tools/lego_field.py writes them",
                )
            if not (0 <= row < rows and 0 <= col < cols):
                raise ConfigError(
                    f"{where}: cell ({row}, {col}) is off the {rows} × {cols} board",
                    f"give row 0..{rows - 1} and col 0..{cols - 1} (or regenerate: {fix})",
                )
            if abs(x - (row + 0.5) * cell_m) > 1e-3 or abs(y - (col + 0.5) * cell_m) > 1e-3:
                raise ConfigError(
                    f"{where}: centre ({x}, {y}) m does not match "
                    f"cell ({row}, {col}) of {cell_m * 100:g} cm",
                    "keep x_m, y_m the centre of cell (row, col) as tools/lego_field.py writes",
                )
            if (row, col) in seen:
                raise ConfigError(
                    f"{where}: cell ({row}, {col}) is already a brick on line {seen[row, col]}",
                    "keep one line per brick: delete the repeated line",
                )
            seen[row, col] = number
            cells.append((row, col))
        if not cells:
            raise ConfigError(
                f"obstacle field {path} has no bricks: that is the flat floor",
                "drop --field (or `field:` in the --world file) to walk the flat floor, or make "
                "a board with bricks: `python tools/lego_field.py --out DIR`",
            )
        try:
            cells_arr = np.array(cells, dtype=np.int64).reshape(-1, 2)
            return cls(cells_arr, rows, cols, cell_m, origin, climb_ratio)
        except ValueError as err:
            raise ConfigError(f"obstacle field {path}: {err}", fix) from None

    # ------------------------------------------------------------------ geometry

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (...) from world points (..., 2) to the nearest brick (m; negative
        inside a brick, +inf when none is within one cell) and that brick's outward normal
        (..., 2) at the closest point (zero where there is none).

        Only the bricks in the 3 × 3 cells around a point's cell count; of equally near ones,
        the first in row-major order. A point with no brick there (most of them: 2 % of the
        paper's cells hold one) costs a look-up in `_near`, the others one vectorised box
        distance per neighbouring cell."""
        pts = np.asarray(points, dtype=float)
        lead = pts.shape[:-1]
        flat = pts.reshape(-1, 2)
        local = (flat - np.asarray(self.origin)) / self.cell_m
        best = np.full(flat.shape[0], np.inf)
        normal = np.zeros_like(flat)
        # Cells in the padded grid, clipped: a cell two or more off the board has no brick
        # within one cell, like the empty cells around the board they are clipped to.
        base = np.nan_to_num(np.floor(local), nan=-2.0)
        hi = np.array([self.rows, self.cols]) + 1.0
        cell = (np.clip(base, -2.0, hi) + _PAD).astype(np.int64)
        grid = self._padded
        rows = np.flatnonzero(self._near[cell[:, 0], cell[:, 1]])
        if rows.size == 0:
            return best.reshape(lead), normal.reshape(*lead, 2)
        at, c = local[rows], cell[rows] - _PAD
        offsets = np.array(_NEIGHBOURS)
        i = c[:, None, 0] + offsets[:, 0]  # (P, 9) neighbouring cells
        j = c[:, None, 1] + offsets[:, 1]
        has = grid[i + _PAD, j + _PAD]
        # Offset from each brick's centre in cell units, then the box distance.
        dx, dy = at[:, None, 0] - (i + 0.5), at[:, None, 1] - (j + 0.5)
        qx, qy = np.abs(dx) - 0.5, np.abs(dy) - 0.5
        mx, my = np.maximum(qx, 0.0), np.maximum(qy, 0.0)
        outside = np.sqrt(mx * mx + my * my)
        inside = np.minimum(np.maximum(qx, qy), 0.0)
        dist = np.where(has, (outside + inside) * self.cell_m, np.inf)
        k = np.argmin(dist, axis=1)  # the first of equally near bricks
        pick = np.arange(rows.size), k
        sx = np.where(dx[pick] >= 0, 1.0, -1.0)
        sy = np.where(dy[pick] >= 0, 1.0, -1.0)
        nx, ny = mx[pick] * sx, my[pick] * sy
        length = np.sqrt(nx * nx + ny * ny)
        # Inside the box: out through the nearest face (x on a tie).
        x_face = qx[pick] >= qy[pick]
        inner = np.column_stack((np.where(x_face, sx, 0.0), np.where(x_face, 0.0, sy)))
        safe = np.where(length > 0, length, 1.0)[:, None]
        unit = np.where((length > 0)[:, None], np.column_stack((nx, ny)) / safe, inner)
        best[rows] = dist[pick]
        normal[rows] = unit
        return best.reshape(lead), normal.reshape(*lead, 2)


_NEIGHBOURS = tuple((di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1))
"""The 3 × 3 cells around a point's cell, row-major (`ObstacleField.nearest` keeps the first
of equally near bricks in this order)."""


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
    # `solve_twists(..., extra=term)`, bit for bit, with less overhead (`sim_backend.twist_solver`)
    solution = solve_twists_fast(
        problem,
        eps=eps,
        stiffness=stiffness,
        twist_pred=twist_pred,
        start=start,
        bricks=BrickArrays.compact(term.a, term.g0, term.limit),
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


@dataclass
class StallState:
    """Where the retraction servos are while raised feet graze bricks (`SwingStall`).

    theta (n,): each leg pair's actual retraction angle θ (rad, the left foot's excursion);
    lag (n,): the unobstructed servo's angle minus θ (rad; 0 when the servo is free and caught
    up); blocked (n,): the pair is held by a brick now. spells: stall spells begun so far;
    blocked_s: pair-seconds spent blocked; lag_rad_s: ∫ Σ |lag| dt (rad s).
    """

    theta: np.ndarray
    lag: np.ndarray
    blocked: np.ndarray
    spells: int = 0
    blocked_s: float = 0.0
    lag_rad_s: float = 0.0
    max_lag_rad: float = 0.0

    @classmethod
    def at(cls, theta: np.ndarray) -> StallState:
        """A free state with every pair at `theta` (n,) rad."""
        theta = np.array(theta, dtype=float)
        return cls(theta, np.zeros_like(theta), np.zeros(theta.shape, dtype=bool))

    def copy(self) -> StallState:
        """An independent copy."""
        return StallState(
            self.theta.copy(),
            self.lag.copy(),
            self.blocked.copy(),
            self.spells,
            self.blocked_s,
            self.lag_rad_s,
            self.max_lag_rad,
        )


class SwingStall:
    """A raised (swing) foot that grazes a brick stalls its leg pair's retraction servo.

    One retraction servo turns a rigid leg pair (right foot at −θ); the lift servo tilts the
    pair about the module's long axis, pressing one foot down and raising the other. With the
    module held level by the rest of the body and the stance foot on the floor, a point of the
    raised leg at lateral distance r from the module axis is (r + l|cos θ|) sin|lift| up (the
    tip: 2 l |cos θ| sin|lift|, 4 mm at 1°, a 11.4 mm brick's top at 2.7°); the shaft rises
    from its tip to the brick's top over the probed reach (`LegProbe`; tips only: the tip
    alone). A probe sample of the raised leg below the brick's top and within the foot radius of
    a brick, which the pair's retraction would move further into it (nearer or deeper), blocks
    the pair: θ stops at the blocking angle (bisection; an AX-12A cannot push a glued brick), so
    the stance foot of the same pair loses its stroke too, until the raised foot has risen above
    the brick or the servo's motion turns away from it. Then θ catches up with the unobstructed
    servo's angle at the AX-12A's no-load speed (`max_speed_rad_s`).

    Only the retraction is constrained. A raised foot carries no load, and the brick's push on
    it (and so on the module) is ignored: a raised foot that the body's own motion (body wave,
    module yaw, sliding) carries into a brick is not stopped, but the retraction servo cannot
    then turn it deeper in. The unobstructed angle is the servo model's present position
    (which tracks its goal), so the servo's register does not see the stall.
    """

    def __init__(
        self,
        field: ObstacleField,
        probe: LegProbe,
        *,
        leg_length_m: float,
        reach_m: float,
        foot_radius_m: float,
        brick_height_m: float,
        lift_threshold_rad: float,
        max_speed_rad_s: float,
        bisections: int = 12,
    ) -> None:
        self.field = field
        self.fractions = probe.fractions
        self.leg_length_m = leg_length_m
        self.radius_m = foot_radius_m
        self.brick_height_m = brick_height_m
        self.threshold_rad = lift_threshold_rad
        self.max_speed_rad_s = max_speed_rad_s
        self.bisections = bisections
        # Height of each probe sample above the floor with the pair level (m): the shaft rises
        # from the tip (fraction 1) to the brick's top at the probe's reach.
        from_tip = (1.0 - self.fractions) * leg_length_m
        self.static_m = brick_height_m * from_tip / reach_m if reach_m > 0 else 0.0 * from_tip

    def raised_side(self, lift_rad: np.ndarray) -> np.ndarray:
        """The raised foot (...,) per pair: 1 (right) for lift > threshold, 0 (left) for lift <
        −threshold, −1 with both feet down (`sim_backend.world.stance_from_lift`)."""
        lift = np.asarray(lift_rad, dtype=float)
        return np.where(lift > self.threshold_rad, 1, np.where(lift < -self.threshold_rad, 0, -1))

    def heights(self, theta: np.ndarray, lift_rad: np.ndarray) -> np.ndarray:
        """Height (..., S) m above the floor of the raised leg's probe samples, pairs at
        retraction `theta` and lift `lift_rad` (...,) rad (meaningful where a foot is raised)."""
        lateral = self.leg_length_m * np.abs(np.cos(theta))[..., None]
        tilt = np.sin(np.abs(np.asarray(lift_rad, dtype=float)))[..., None]
        return self.static_m + (1.0 + self.fractions) * lateral * tilt

    def low(self, theta: np.ndarray, lift_rad: np.ndarray) -> np.ndarray:
        """Probe samples (..., S) of raised legs below the bricks' top (False with feet down)."""
        raised = (self.raised_side(lift_rad) >= 0)[..., None]
        return raised & (self.heights(theta, lift_rad) < self.brick_height_m)

    def idle(self, state: StallState, theta: np.ndarray, lift_rad: np.ndarray) -> bool:
        """True when the next samples (K, n) certainly pass unchanged: every pair caught up and
        no raised leg below the bricks' top (whatever the pose)."""
        return not state.lag.any() and not self.low(theta, lift_rad).any()

    def samples(
        self, hips: np.ndarray, headings: np.ndarray, theta: np.ndarray, side: np.ndarray
    ) -> np.ndarray:
        """World probe samples (P, S, 2) of legs on `side` (P,) (0 left, 1 right) of pairs at
        world `hips` (P, 2) and module `headings` (P,), retraction `theta` (P,) rad."""
        sign = np.where(side == 0, 1.0, -1.0)
        local = np.stack((sign * np.sin(theta), sign * np.cos(theta)), axis=-1)
        c, s = np.cos(headings), np.sin(headings)
        world = np.stack((c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]), -1)
        reach = self.leg_length_m * self.fractions
        return hips[:, None, :] + reach[None, :, None] * world[:, None, :]

    def _blocked(
        self,
        hips: np.ndarray,
        headings: np.ndarray,
        side: np.ndarray,
        lift: np.ndarray,
        theta: np.ndarray,
        before: np.ndarray,
    ) -> np.ndarray:
        """Pairs (P,) whose raised leg at `theta` is in (within the radius of) a brick, below
        its top, and nearer or deeper than at signed distances `before` (P, S)."""
        dist, _ = self.field.nearest(self.samples(hips, headings, theta, side))
        low = self.heights(theta, lift) < self.brick_height_m
        return (low & (dist < self.radius_m) & (dist < before - 1e-12)).any(axis=-1)

    def advance(
        self,
        state: StallState,
        dt: np.ndarray,
        theta: np.ndarray,
        lift_rad: np.ndarray,
        hips: np.ndarray,
        headings: np.ndarray,
    ) -> tuple[np.ndarray, StallState]:
        """The actual retraction angles (K, n) rad at K samples, `dt` (K,) s apart (the first
        after the state's), from the unobstructed servo angles `theta` (K, n), lifts `lift_rad`
        (K, n), world hips (K, n, 2) m and module headings (K, n) rad; and the state after them
        (`state` is left unchanged)."""
        st = state.copy()
        out = np.empty_like(np.asarray(theta, dtype=float))
        for k in range(theta.shape[0]):
            want = theta[k]
            lagging = st.lag != 0.0
            dt_k = float(dt[k])
            cap = self.max_speed_rad_s * dt_k
            step = np.where(lagging, np.clip(want - st.theta, -cap, cap), want - st.theta)
            side = self.raised_side(lift_rad[k])
            check = np.flatnonzero((side >= 0) & self.low(st.theta + step, lift_rad[k]).any(-1))
            blocked = np.zeros(st.theta.shape, dtype=bool)
            if check.size:
                h, hd, sd, lf = hips[k, check], headings[k, check], side[check], lift_rad[k, check]
                cur = st.theta[check]
                before, _ = self.field.nearest(self.samples(h, hd, cur, sd))
                hit = self._blocked(h, hd, sd, lf, cur + step[check], before)
                if hit.any():
                    rows = np.flatnonzero(hit)
                    lo, hi = np.zeros(rows.size), np.ones(rows.size)
                    for _ in range(self.bisections):
                        mid = 0.5 * (lo + hi)
                        trial = cur[rows] + mid * step[check][rows]
                        bad = self._blocked(
                            h[rows], hd[rows], sd[rows], lf[rows], trial, before[rows]
                        )
                        hi = np.where(bad, mid, hi)
                        lo = np.where(bad, lo, mid)
                    step[check[rows]] *= lo
                    blocked[check[rows]] = True
            moved = st.theta + step
            caught = np.abs(want - moved) <= 1e-12
            st.theta = np.where(caught, want, moved)
            st.lag = np.where(caught, 0.0, want - st.theta)
            st.spells += int((blocked & ~st.blocked).sum())
            st.blocked = blocked
            st.blocked_s += dt_k * float(blocked.sum())
            st.lag_rad_s += dt_k * float(np.abs(st.lag).sum())
            st.max_lag_rad = max(st.max_lag_rad, float(np.abs(st.lag).max(initial=0.0)))
            out[k] = st.theta
        return out, st
