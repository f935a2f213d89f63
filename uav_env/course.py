"""Course geometry, layout generation with repair, the lattice solver and the appearance table.

Nothing here touches pybullet: layouts are generated, checked and flown (``Flight``) with the analytic
swept test of :mod:`uav_env.collision`, so "solvable" means solvable by the environment, which uses the
very same :class:`Flight` dynamics.

Coordinates: x points forward (start line at x = 0, finish line at x = ``length``), y points to the
drone's left, z up. The drone moves on a 1 m lattice: columns are the integer y values it can occupy
without touching a side wall, rows are x = 0, 1, ..., ``length``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from uav_env.collision import sweep_fraction

# Actions (shared with the env): 0 left (+y), 1 right (-y), 2 forward (+x).
LEFT, RIGHT, FORWARD = 0, 1, 2
ACTION_MOVES: tuple[tuple[int, float], ...] = ((1, 1.0), (1, -1.0), (0, 1.0))  # (axis, sign)

# Layout seeds: train layouts use seeds [0, SPLIT_SIZE), eval layouts [SPLIT_SIZE, 2 * SPLIT_SIZE).
SPLIT_SIZE = 2**31
SPLITS = ("train", "eval")

SIZE_QUANTUM = 0.1  # obstacle sizes are multiples of 10 cm, so the renderer can pool one body per size


@dataclass(frozen=True)
class Kind:
    """An obstacle shape.

    :param name: identifier used in layouts.
    :param shape: ``"box"`` or ``"cylinder"``.
    :param z_range: (bottom, top) in metres; ``None`` for top means the ceiling.
    :param panel: thin wall: depth is ``PANEL_DEPTH`` and width is ``PANEL_WIDTH_FACTOR`` x size.
    """

    name: str
    shape: str
    z_range: tuple[float, float | None]
    panel: bool = False


PANEL_DEPTH = 0.08
PANEL_WIDTH_FACTOR = 1.6

KINDS: dict[str, Kind] = {
    k.name: k
    for k in (
        Kind("pillar", "box", (0.0, None)),  # floor to ceiling, square footprint
        Kind("column", "cylinder", (0.0, None)),  # floor to ceiling, round
        Kind("panel", "box", (0.0, 2.2), panel=True),  # thin free-standing partition
        Kind("hanging", "box", (1.1, None)),  # block hanging from the ceiling
        Kind("crate", "box", (0.0, 1.9)),  # stack standing on the floor
    )
}
DEFAULT_KIND_WEIGHTS: dict[str, float] = {
    "pillar": 0.3,
    "column": 0.25,
    "panel": 0.2,
    "hanging": 0.125,
    "crate": 0.125,
}


@dataclass(frozen=True)
class Course:
    """Fixed geometry of the hall and the drone.

    :param length: distance start line -> finish line (m); a whole number of 1 m steps.
    :param width: distance between the side walls (m).
    :param height: floor to ceiling (m).
    :param altitude: flight altitude of the drone (m), held fixed.
    :param drone_radius: horizontal radius of the drone (a vertical cylinder) (m).
    :param drone_half_height: half its height (m); every obstacle kind covers the band
        ``altitude +- drone_half_height``, so the collision test is exactly 2-D.
    :param max_steps: step budget a layout must be solvable in (the registered time limit).
    :param start_columns: lattice columns (y) the drone may start in.
    :param zone: (first, last) x of obstacle centres.
    """

    length: int = 12
    width: float = 8.0
    height: float = 3.0
    altitude: float = 1.5
    drone_radius: float = 0.3
    drone_half_height: float = 0.1
    max_steps: int = 20
    start_columns: tuple[int, ...] = (-1, 0, 1)
    zone: tuple[float, float] = (1.5, 11.0)
    wall_thickness: float = 0.2
    back_gap: float = 1.0  # back wall this far behind the start line
    end_gap: float = 1.0  # end wall this far beyond the finish line
    columns: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        half = math.floor(self.width / 2 - self.drone_radius - 1e-9)
        object.__setattr__(self, "columns", np.arange(-half, half + 1, dtype=np.float64))
        for kind in KINDS.values():
            top = self.height if kind.z_range[1] is None else kind.z_range[1]
            assert kind.z_range[0] <= self.altitude - self.drone_half_height
            assert top >= self.altitude + self.drone_half_height

    @property
    def n_rows(self) -> int:
        """Number of forward steps from the start line to the finish line."""
        return int(self.length)

    @property
    def finish_x(self) -> float:
        """x of the finish line."""
        return float(self.length)

    def wall_boxes(self) -> np.ndarray:
        """Side, back and end walls as rounded boxes ``(4, 5)``."""
        w, t = self.width / 2, self.wall_thickness
        xb, xe = -self.back_gap, self.length + self.end_gap
        return np.array(
            [
                [xb - t, w, xe + t, w + t, 0.0],  # left wall
                [xb - t, -w - t, xe + t, -w, 0.0],  # right wall
                [xb - t, -w, xb, w, 0.0],  # back wall
                [xe, -w, xe + t, w, 0.0],  # end wall
            ]
        )

    def top_of(self, kind: Kind) -> float:
        """Top z of an obstacle kind."""
        return self.height if kind.z_range[1] is None else kind.z_range[1]


@dataclass(eq=False)
class Layout:
    """One course layout: start and obstacles at t = 0.

    :param start: (x, y) of the drone at reset.
    :param kinds: kind name per obstacle.
    :param centers: ``(M, 2)`` obstacle centres (x, y) at t = 0.
    :param sizes: ``(M, 2)`` footprint extents along x and y (diameter for cylinders), multiples of 10 cm.
    :param velocities: ``(M,)`` lateral speed in m/step (0 for static obstacles).
    :param seed: the layout seed it was generated from (``None`` for hand-made layouts).
    :param repaired: whether the generator had to carve a path to make it solvable.
    """

    start: tuple[float, float]
    kinds: tuple[str, ...]
    centers: np.ndarray
    sizes: np.ndarray
    velocities: np.ndarray
    seed: int | None = None
    repaired: bool = False

    def __post_init__(self) -> None:
        self.centers = np.asarray(self.centers, dtype=np.float64).reshape(-1, 2)
        self.sizes = np.asarray(self.sizes, dtype=np.float64).reshape(-1, 2)
        self.velocities = np.asarray(self.velocities, dtype=np.float64).reshape(-1)
        n = len(self.kinds)
        if not (len(self.centers) == len(self.sizes) == len(self.velocities) == n):
            raise ValueError("layout: kinds, centers, sizes and velocities must have the same length")
        unknown = set(self.kinds) - set(KINDS)
        if unknown:
            raise ValueError(f"layout: unknown obstacle kinds {sorted(unknown)}; allowed: {sorted(KINDS)}")
        try:
            start = tuple(float(v) for v in self.start)
        except (TypeError, ValueError):
            raise ValueError(f"layout: start must be an (x, y) pair of numbers, got {self.start!r}") from None
        if len(start) != 2 or not all(math.isfinite(v) for v in start):
            raise ValueError(f"layout: start must be an (x, y) pair of finite numbers, got {self.start!r}")
        for name in ("centers", "sizes", "velocities"):
            if not np.isfinite(getattr(self, name)).all():
                raise ValueError(f"layout: {name} must be finite (no NaN or inf), got {getattr(self, name).tolist()}")
        if (self.sizes <= 0).any():
            raise ValueError(f"layout: sizes must be > 0, got {self.sizes.tolist()}")

    def check(self, course: Course) -> None:
        """Refuse a layout the course cannot fly: start off the start line or off a lattice column,
        obstacles beyond the side walls, a speed above the wall bound (more than one bounce per step),
        or an obstacle overlapping the drone at the start. Raises ``ValueError`` naming the problem."""
        x, y = self.start
        if not math.isclose(x, 0.0, abs_tol=1e-9):
            raise ValueError(f"layout: start must lie on the start line x = 0, got {self.start!r}")
        if not np.isclose(course.columns, y).any():
            raise ValueError(
                f"layout: start y must be a lattice column inside the walls, one of {course.columns.tolist()}, "
                f"got {y!r}"
            )
        bounds = lateral_bounds(course, self.sizes)
        outside = np.abs(self.centers[:, 1]) > bounds + 1e-9
        if outside.any():
            i = int(np.argmax(outside))
            raise ValueError(f"layout: obstacle {i} (centre {self.centers[i].tolist()}, size {self.sizes[i].tolist()}) "
                             f"pokes through a side wall (|y| <= {bounds[i]:.3g})")
        fast = np.abs(self.velocities) > bounds + 1e-9
        if fast.any():
            i = int(np.argmax(fast))
            raise ValueError(f"layout: obstacle {i} moves {self.velocities[i]} m/step, more than its wall bound "
                             f"{bounds[i]:.3g} (at most one bounce per step)")
        frac = sweep_fraction(self.boxes(), course.drone_radius, x, y, 0, 1.0)
        if (frac == 0).any():
            i = int(np.argmax(frac == 0))
            raise ValueError(f"layout: obstacle {i} overlaps the drone at the start {self.start!r}")

    @property
    def n_obstacles(self) -> int:
        """Number of obstacles."""
        return len(self.kinds)

    @property
    def dynamic(self) -> np.ndarray:
        """Boolean mask of moving obstacles."""
        return self.velocities != 0

    def boxes(self, centers: np.ndarray | None = None) -> np.ndarray:
        """Obstacle footprints as rounded boxes ``(M, 5)`` for the given (default: initial) centres."""
        c = self.centers if centers is None else centers
        return footprint_boxes(self.kinds, c, self.sizes)

    def key(self) -> tuple:
        """Hashable summary, used to compare layouts (e.g. train vs eval)."""
        return (
            self.start,
            self.kinds,
            self.centers.round(9).tobytes(),
            self.sizes.round(9).tobytes(),
            self.velocities.round(9).tobytes(),
        )


def footprint_boxes(kinds: tuple[str, ...], centers: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Rounded boxes ``(M, 5)`` of obstacles (cylinders become a point core with ``rho`` = radius)."""
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    half = np.asarray(sizes, dtype=np.float64).reshape(-1, 2) / 2
    round_ = np.array([KINDS[k].shape == "cylinder" for k in kinds], dtype=bool)
    out = np.empty((len(kinds), 5))
    core = np.where(round_[:, None], 0.0, half)
    out[:, 0:2] = c - core
    out[:, 2:4] = c + core
    out[:, 4] = np.where(round_, half[:, 0], 0.0)
    return out


def lateral_bounds(course: Course, sizes: np.ndarray) -> np.ndarray:
    """Largest |y| of an obstacle centre that keeps the obstacle inside the side walls."""
    return np.maximum(course.width / 2 - np.asarray(sizes)[..., 1] / 2, 0.0)


def advance_obstacles(
    y: np.ndarray, v: np.ndarray, bound: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Move obstacles laterally by one step, bouncing off the side walls.

    :param y: current lateral centres ``(M,)``.
    :param v: lateral velocities (m/step) ``(M,)``; ``|v| <= bound`` so at most one bounce per step.
    :param bound: largest allowed ``|y|`` per obstacle.
    :return: ``(y_new, v_new, sweep_end)``: ``sweep_end`` is the turning point (the wall on a bounce, else
        ``y_new``); the step's path is ``y -> sweep_end -> y_new`` (see :func:`swept_span`).
    """
    y1 = y + v
    over, under = y1 > bound, y1 < -bound
    sweep_end = np.where(over, bound, np.where(under, -bound, y1))
    y_new = np.where(over, 2 * bound - y1, np.where(under, -2 * bound - y1, y1))
    v_new = np.where(over | under, -v, v)
    return y_new, v_new, sweep_end


def swept_span(
    boxes: np.ndarray, y: np.ndarray, y_new: np.ndarray, sweep_end: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One straight lateral sweep covering an obstacle's whole path in a step, there and back.

    The path is ``y -> sweep_end`` then, on a bounce, ``sweep_end -> y_new`` (back from the wall). Both legs
    share the wall end, so their union is the single sweep from whichever of ``y`` and ``y_new`` lies
    farther from the wall, to the wall; without a bounce (``y_new == sweep_end``) it is ``y -> y_new``.

    :param boxes: obstacle boxes at ``y`` ``(..., M, 5)``.
    :param y: lateral centres before the step ``(..., M)``.
    :param y_new: lateral centres after the step ``(..., M)``.
    :param sweep_end: turning point of the step ``(..., M)`` (from :func:`advance_obstacles`).
    :return: ``(start_boxes, d)``: the boxes at the start of the sweep and its signed length.
    """
    far = np.where(np.abs(sweep_end - y_new) > np.abs(sweep_end - y), y_new, y)
    start = np.array(boxes, dtype=np.float64, copy=True)
    start[..., 1] += far - y
    start[..., 3] += far - y
    return start, sweep_end - far


def obstacle_hits_drone(
    boxes: np.ndarray, moving: np.ndarray, y: np.ndarray, sweep_end: np.ndarray, radius: float,
    px: np.ndarray | float, py: np.ndarray | float, y_new: np.ndarray | None = None,
) -> np.ndarray:
    """Whether obstacles moving laterally from ``y`` via ``sweep_end`` to ``y_new`` touch a drone at (px, py).

    Relative motion: the obstacle sweeping by ``d`` is the drone sweeping by ``-d`` past the obstacle at
    its start position, so the same swept test applies.

    :param boxes: obstacle boxes at the start of the motion ``(M, 5)``.
    :param moving: mask of obstacles that move this step ``(M,)``.
    :param y: lateral centres before the move ``(M,)``.
    :param sweep_end: turning point of the motion ``(M,)`` (the wall on a bounce).
    :param radius: drone radius.
    :param px: drone x, scalar or ``(N, 1)`` for a batch of drone positions.
    :param py: drone y, like ``px``.
    :param y_new: lateral centres after the move ``(M,)``; ``None``: no bounce (``sweep_end``).
    :return: bool array, ``()`` for a scalar position or ``(N,)`` for a batch: hit by any moving obstacle.
    """
    boxes, d = swept_span(boxes, y, sweep_end if y_new is None else y_new, sweep_end)
    m = moving & (d != 0)
    if not m.any():
        return np.zeros(np.shape(px)[:-1], dtype=bool)
    frac = sweep_fraction(boxes[m], radius, px, py, 1, -d[m])
    return np.isfinite(frac).any(axis=-1)


# --------------------------------------------------------------------------------------------------
# Flight: the environment's dynamics, render-free
# --------------------------------------------------------------------------------------------------


@dataclass
class StepResult:
    """Outcome of one :meth:`Flight.step`."""

    hit: str | None  # what the drone hit: "obstacle" or "wall"; None without a collision
    finished: bool
    moved: float  # metres actually flown this step

    @property
    def collision(self) -> bool:
        return self.hit is not None


class Flight:
    """State of one episode on a layout: drone position, moving obstacles, time, distance flown.

    The environment delegates its dynamics to this class and the solver reproduces the same rules:
    the drone moves (swept against obstacles at their current positions and the walls); if it neither
    collided nor crossed the finish line, the moving obstacles then advance one step (swept against the
    drone's new position).

    :param course: hall geometry.
    :param layout: the layout to fly.
    """

    def __init__(self, course: Course, layout: Layout) -> None:
        self.course = course
        self.layout = layout
        self.position = np.array([*layout.start, course.altitude], dtype=np.float64)
        self.centers = layout.centers.copy()
        self.velocities = layout.velocities.copy()
        self.bounds = lateral_bounds(course, layout.sizes)
        self.walls = course.wall_boxes()
        self._static_boxes = np.concatenate([layout.boxes(), self.walls])
        self.t = 0
        self.flight_distance = 0.0
        self.trajectory: list[tuple[float, float]] = [cast(tuple[float, float], tuple(layout.start))]
        self.finished = False
        self.hit: str | None = None  # what the episode ended on: "obstacle", "wall" or None

    def all_boxes(self) -> np.ndarray:
        """Obstacles at their current positions plus the walls ``(M + 4, 5)``."""
        if not self.layout.dynamic.any():
            return self._static_boxes
        return np.concatenate([self.layout.boxes(self.centers), self.walls])

    def step(self, action: int) -> StepResult:
        """Apply one action (0 left, 1 right, 2 forward).

        :param action: the action.
        :return: what happened.
        """
        axis, sign = ACTION_MOVES[action]
        x, y = self.position[0], self.position[1]
        boxes = self.all_boxes()
        fractions = sweep_fraction(boxes, self.course.drone_radius, x, y, axis, sign)
        first = int(fractions.argmin())
        frac = float(fractions[first])
        # Boxes are the obstacles first, then the walls (all_boxes).
        hit = None if frac > 1.0 else "obstacle" if first < self.layout.n_obstacles else "wall"
        moved = 1.0 if hit is None else frac
        self.position[axis] += sign * moved
        self.flight_distance += moved
        self.t += 1
        finished = hit is None and self.position[0] >= self.course.finish_x - 1e-9
        if hit is None and not finished and self.layout.dynamic.any():
            moving = self.layout.dynamic
            obs_boxes = boxes[: self.layout.n_obstacles]
            y_new, v_new, end = advance_obstacles(self.centers[:, 1], self.velocities, self.bounds)
            hit_by_obstacle = bool(
                obstacle_hits_drone(
                    obs_boxes, moving, self.centers[:, 1], end, self.course.drone_radius,
                    self.position[0], self.position[1], y_new=y_new,
                )
            )
            # On a hit the obstacle is still placed at its end position; only the final frame shows it.
            self.centers[:, 1] = np.where(moving, y_new, self.centers[:, 1])
            self.velocities = v_new
            hit = "obstacle" if hit_by_obstacle else None
        self.trajectory.append((float(self.position[0]), float(self.position[1])))
        self.finished, self.hit = finished, hit
        return StepResult(hit=hit, finished=finished, moved=moved)

    @property
    def collided(self) -> bool:
        """The episode ended on a collision."""
        return self.hit is not None

    @property
    def distance_to_finish(self) -> float:
        """Metres left to the finish line along x."""
        return max(self.course.finish_x - float(self.position[0]), 0.0)


# --------------------------------------------------------------------------------------------------
# Lattice solver
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Solution:
    """A shortest (hence highest-return) action sequence from start to finish."""

    actions: tuple[int, ...]

    @property
    def steps(self) -> int:
        """Number of steps to the finish."""
        return len(self.actions)

    @property
    def sideways(self) -> int:
        """Number of left/right steps."""
        return sum(a != FORWARD for a in self.actions)

    def episode_return(
        self, reward_finish: float = 10.0, reward_forward: float = 2.0, reward_sideways: float = -1.0
    ) -> float:
        """Undiscounted return of flying this sequence (the last step earns ``reward_finish`` only)."""
        forward = self.steps - self.sideways
        return (forward - 1) * reward_forward + reward_finish + self.sideways * reward_sideways


def _move_tables(course: Course, layout: Layout, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Clear-move tables ``ok[t, action, row, col]`` and safe-node tables ``safe[t, row, col]``.

    ``safe[t]`` says the drone resting on a node is not hit by obstacles moving from step t to t+1.
    Static layouts are computed once (``t`` dimension of size 1).
    """
    rows = np.arange(course.n_rows + 1, dtype=np.float64)
    cols = course.columns
    shape = (len(rows), len(cols))
    gx, gy = np.meshgrid(rows, cols, indexing="ij")
    px, py = gx.reshape(-1, 1), gy.reshape(-1, 1)
    walls = course.wall_boxes()
    dynamic = layout.dynamic.any()
    steps = horizon if dynamic else 1
    # Obstacle states for every step, with exactly the update rule of Flight.
    ys, ends, news = [], [], []
    y, v = layout.centers[:, 1].copy(), layout.velocities.copy()
    bounds = lateral_bounds(course, layout.sizes)
    for _ in range(steps):
        y_new, v, end = advance_obstacles(y, v, bounds)
        ys.append(y)
        ends.append(end)
        news.append(y_new)
        y = np.where(layout.dynamic, y_new, y)
    centers = np.repeat(layout.centers[None], steps, axis=0)
    centers[:, :, 1] = np.array(ys)
    obs = np.stack([layout.boxes(c) for c in centers])  # (T, M, 5)
    boxes = np.concatenate([obs, np.broadcast_to(walls, (steps, *walls.shape))], axis=1)[:, None]
    ok = np.empty((steps, 3, *shape), dtype=bool)
    for a, (axis, sign) in enumerate(ACTION_MOVES):
        frac = sweep_fraction(boxes, course.drone_radius, px, py, axis, sign)  # (T, N, M + 4)
        ok[:, a] = ~np.isfinite(frac).any(axis=-1).reshape(steps, *shape)
    safe = np.ones((steps, *shape), dtype=bool)
    if dynamic:
        m = layout.dynamic
        # The whole path of each mover, there and back on a bounce, exactly as in Flight.
        start, d_all = swept_span(obs, np.array(ys), np.array(news), np.array(ends))
        d = d_all[:, m]  # (T, Md) lateral sweep of each mover
        frac = sweep_fraction(start[:, None, m], course.drone_radius, px, py, 1, -d[:, None, :])
        # Zero-length sweeps (d == 0) divide by zero inside sweep_fraction and come out as no hit
        # unless already overlapping, which a resting drone never is.
        hit = np.isfinite(frac) & (d[:, None, :] != 0)
        safe = ~hit.any(axis=-1).reshape(steps, *shape)
    return ok, safe


def solve(course: Course, layout: Layout, max_steps: int | None = None) -> Solution | None:
    """Shortest action sequence that reaches the finish line, by breadth-first search over (time, node).

    Moving obstacles make the graph time-dependent, so the search is layered by time step; it applies
    exactly the rules of :class:`Flight`. Fewest steps is also highest return, because each step earns a
    fixed reward for its action and the number of forward steps to the finish is fixed.

    :param course: hall geometry.
    :param layout: layout to solve.
    :param max_steps: step budget (default ``course.max_steps``).
    :return: a :class:`Solution` (forward preferred on ties), or ``None`` if no path fits the budget.
    """
    horizon = course.max_steps if max_steps is None else max_steps
    n_rows, cols = course.n_rows, course.columns
    ok, safe = _move_tables(course, layout, horizon)
    j0 = int(np.flatnonzero(np.isclose(cols, layout.start[1]))[0])
    if not math.isclose(layout.start[0], 0.0):
        raise ValueError("layout.start must lie on the start line x = 0")
    if len(ok) == 1:
        return _solve_static(ok[0], n_rows, j0, horizon)
    reach = np.zeros((n_rows + 1, len(cols)), dtype=bool)
    reach[0, j0] = True
    layers = [reach]
    for t in range(horizon):
        left, right, fwd = ok[t, LEFT], ok[t, RIGHT], ok[t, FORWARD]
        finish = reach[n_rows - 1] & fwd[n_rows - 1]
        if finish.any():
            return Solution((*_backtrack(layers, ok, n_rows - 1, int(np.argmax(finish))), FORWARD))
        nxt = np.zeros_like(reach)
        nxt[1:] |= (reach & fwd)[:-1]
        nxt[:, 1:] |= (reach & left)[:, :-1]  # left: +y, next column
        nxt[:, :-1] |= (reach & right)[:, 1:]
        nxt &= safe[t]
        nxt[n_rows] = False  # the finish row ends the episode; never a resting node
        if not nxt.any():
            return None
        reach = nxt
        layers.append(reach)
    return None


def _solve_static(ok: np.ndarray, n_rows: int, j0: int, horizon: int) -> Solution | None:
    """Plain breadth-first search when nothing moves (each node is visited once)."""
    fwd, left, right = ok[FORWARD].tolist(), ok[LEFT].tolist(), ok[RIGHT].tolist()
    n_cols = len(fwd[0])
    parent: dict[tuple[int, int], tuple[tuple[int, int], int] | None] = {(0, j0): None}
    frontier = [(0, j0)]
    for _ in range(horizon):
        nxt = []
        for i, j in frontier:
            if fwd[i][j] and i + 1 == n_rows:  # crossing the finish line
                actions = [FORWARD]
                link = parent[(i, j)]
                while link is not None:
                    node, a = link
                    actions.append(a)
                    link = parent[node]
                return Solution(tuple(actions[::-1]))
            for a, (ii, jj), allowed in (
                (FORWARD, (i + 1, j), fwd[i][j]),
                (LEFT, (i, j + 1), j + 1 < n_cols and left[i][j]),
                (RIGHT, (i, j - 1), j > 0 and right[i][j]),
            ):
                if allowed and (ii, jj) not in parent:
                    parent[(ii, jj)] = ((i, j), a)
                    nxt.append((ii, jj))
        if not nxt:
            return None
        frontier = nxt
    return None


def _backtrack(layers: list[np.ndarray], ok: np.ndarray, i: int, j: int) -> list[int]:
    actions: list[int] = []
    for s in range(len(layers) - 1, 0, -1):
        prev = layers[s - 1]
        tt = s - 1
        if i > 0 and prev[i - 1, j] and ok[tt, FORWARD, i - 1, j]:
            actions.append(FORWARD)
            i -= 1
        elif j > 0 and prev[i, j - 1] and ok[tt, LEFT, i, j - 1]:
            actions.append(LEFT)
            j -= 1
        elif j + 1 < prev.shape[1] and prev[i, j + 1] and ok[tt, RIGHT, i, j + 1]:
            actions.append(RIGHT)
            j += 1
        else:  # pragma: no cover - layers are built from these very tables
            raise RuntimeError("solver backtrack failed")
    return actions[::-1]


# --------------------------------------------------------------------------------------------------
# Layout generation
# --------------------------------------------------------------------------------------------------


def layout_seed(split: str, index: int) -> int:
    """Seed of layout number ``index`` of a split: train ``[0, 2**31)``, eval ``[2**31, 2**32)``.

    :param split: ``"train"`` or ``"eval"``.
    :param index: layout number, ``0 <= index < 2**31``.
    :return: the seed for :func:`generate_layout`.
    """
    if split not in SPLITS:
        raise ValueError(f"layout_split must be one of {SPLITS}, got {split!r}")
    if not 0 <= int(index) < SPLIT_SIZE:
        raise ValueError(f"layout index must be in [0, {SPLIT_SIZE}), got {index}")
    return int(index) + (SPLIT_SIZE if split == "eval" else 0)


@dataclass(frozen=True)
class Difficulty:
    """Parameters of the layout generator.

    :param n_obstacles: obstacles per layout.
    :param obstacle_size: (min, max) obstacle size in metres (side or diameter; panels are
        ``PANEL_WIDTH_FACTOR`` times wider and ``PANEL_DEPTH`` deep).
    :param dynamic_obstacles: how many of them move laterally.
    :param dynamic_speed: (min, max) lateral speed of moving obstacles (m/step).
    :param kind_weights: relative frequency of each obstacle kind.
    """

    n_obstacles: int = 14
    obstacle_size: tuple[float, float] = (0.3, 1.0)
    dynamic_obstacles: int = 0
    dynamic_speed: tuple[float, float] = (0.3, 0.7)
    kind_weights: tuple[tuple[str, float], ...] = tuple(DEFAULT_KIND_WEIGHTS.items())


def _quantize(v: float) -> float:
    return max(round(v / SIZE_QUANTUM), 1) * SIZE_QUANTUM


def _size_of(kind: Kind, s: float) -> tuple[float, float]:
    """Footprint (along x, along y) of a kind for a drawn size ``s``."""
    s = _quantize(s)
    if kind.panel:
        return PANEL_DEPTH, _quantize(PANEL_WIDTH_FACTOR * s)
    return s, s


def _overlaps(box: tuple[float, float, float, float], others: list, margin: float = 0.1) -> bool:
    """Whether an axis-aligned box comes within ``margin`` of any of ``others``."""
    x0, y0, x1, y1 = box
    for a0, b0, a1, b1 in others:
        if x0 < a1 + margin and a0 < x1 + margin and y0 < b1 + margin and b0 < y1 + margin:
            return True
    return False


def _random_path(course: Course, rng: np.random.Generator, start_col: float) -> list[tuple[float, float, int]]:
    """A random monotone lattice path start -> finish within the step budget: list of (x, y, action)."""
    budget = course.max_steps - course.n_rows
    lo, hi = course.columns[0], course.columns[-1]
    y, moves = start_col, []
    for x in range(course.n_rows):
        if budget > 0 and rng.random() < 0.35:
            target = float(np.clip(y + rng.integers(-2, 3), lo, hi))
            shift = int(min(abs(target - y), budget))
            step = 1.0 if target > y else -1.0
            for _ in range(shift):
                moves.append((float(x), y, LEFT if step > 0 else RIGHT))
                y += step
            budget -= shift
        moves.append((float(x), y, FORWARD))
    return moves


def _path_blockers(course: Course, kinds: list[str], centers: np.ndarray, sizes: np.ndarray,
                   path: list[tuple[float, float, int]]) -> np.ndarray:
    boxes = footprint_boxes(tuple(kinds), centers, sizes)[None]
    px = np.array([p[0] for p in path])[:, None]
    py = np.array([p[1] for p in path])[:, None]
    axis = np.array([ACTION_MOVES[p[2]][0] for p in path])[:, None]
    sign = np.array([ACTION_MOVES[p[2]][1] for p in path])[:, None]
    frac = sweep_fraction(boxes, course.drone_radius, px, py, axis, sign)
    return np.isfinite(frac).any(axis=0)


def generate_layout(course: Course, difficulty: Difficulty, seed: int, max_tries: int = 50) -> Layout:
    """Draw a layout and make sure it is solvable within ``course.max_steps``.

    Obstacles are drawn one by one (kind by weight, size uniform in the range and rounded to 10 cm,
    centre uniform in the obstacle zone) and redrawn up to ``max_tries`` times while they overlap an
    earlier one. If the solver finds no path, the layout is *repaired*: a random lattice path within the
    step budget is carved and every obstacle blocking it is moved elsewhere (or, very rarely, dropped).
    Moving obstacles are then chosen; if their motion makes the layout unsolvable their speeds are
    redrawn, and as a last resort they are stopped one by one (a static solvable layout remains).

    :param course: hall geometry.
    :param difficulty: generator parameters.
    :param seed: layout seed (see :func:`layout_seed`).
    :param max_tries: placement attempts per obstacle.
    :return: a solvable :class:`Layout`.
    """
    rng = np.random.default_rng(seed)
    start = (0.0, float(course.start_columns[int(rng.integers(len(course.start_columns)))]))
    names = [k for k, _ in difficulty.kind_weights]
    weights = np.array([w for _, w in difficulty.kind_weights], dtype=np.float64)
    n = difficulty.n_obstacles
    kind_ids = rng.choice(len(names), size=n, p=weights / weights.sum()).tolist()
    raw = rng.uniform(*difficulty.obstacle_size, size=n).tolist()
    (x_lo, x_hi), half_w = course.zone, course.width / 2
    kinds: list[str] = []
    centers: list[tuple[float, float]] = []
    sizes: list[tuple[float, float]] = []
    placed: list[tuple[float, float, float, float]] = []
    for kind_id, s in zip(kind_ids, raw):
        kind = KINDS[names[kind_id]]
        sx, sy = _size_of(kind, s)
        bound = max(half_w - sy / 2, 0.0)
        u = rng.random((max_tries, 2)).tolist()
        for ux, uy in u:
            cx, cy = x_lo + (x_hi - x_lo) * ux, -bound + 2 * bound * uy
            box = (cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2)
            if not _overlaps(box, placed):
                kinds.append(kind.name)
                centers.append((cx, cy))
                sizes.append((sx, sy))
                placed.append(box)
                break
    c_arr = np.array(centers).reshape(-1, 2)
    s_arr = np.array(sizes).reshape(-1, 2)
    zeros = np.zeros(len(kinds))
    layout = Layout(start, tuple(kinds), c_arr, s_arr, zeros, seed=seed)
    if solve(course, layout) is None:
        layout = _repair(course, rng, layout, max_tries)
    if difficulty.dynamic_obstacles > 0 and layout.n_obstacles > 0:
        layout = _add_motion(course, rng, layout, difficulty)
    return layout


def _repair(course: Course, rng: np.random.Generator, layout: Layout, max_tries: int) -> Layout:
    path = _random_path(course, rng, layout.start[1])
    kinds, centers, sizes = list(layout.kinds), layout.centers.copy(), layout.sizes.copy()
    blockers = _path_blockers(course, kinds, centers, sizes, path)
    keep = np.ones(len(kinds), dtype=bool)
    (x_lo, x_hi), half_w = course.zone, course.width / 2

    def aabb(c: np.ndarray, sz: np.ndarray) -> tuple[float, float, float, float]:
        return (c[0] - sz[0] / 2, c[1] - sz[1] / 2, c[0] + sz[0] / 2, c[1] + sz[1] / 2)

    for i in np.flatnonzero(blockers):
        others = [aabb(centers[k], sizes[k]) for k in range(len(kinds)) if k != i and keep[k]]
        bound = max(half_w - sizes[i, 1] / 2, 0.0)
        for ux, uy in rng.random((max_tries, 2)).tolist():
            c = np.array([x_lo + (x_hi - x_lo) * ux, -bound + 2 * bound * uy])
            if _overlaps(aabb(c, sizes[i]), others):
                continue
            if not _path_blockers(course, [kinds[i]], c[None], sizes[i][None], path)[0]:
                centers[i] = c
                break
        else:
            keep[i] = False
    kinds = [k for k, m in zip(kinds, keep) if m]
    repaired = Layout(layout.start, tuple(kinds), centers[keep], sizes[keep], np.zeros(len(kinds)),
                      seed=layout.seed, repaired=True)
    assert solve(course, repaired) is not None, "carved path must be clear"
    return repaired


def _add_motion(course: Course, rng: np.random.Generator, layout: Layout, difficulty: Difficulty) -> Layout:
    n = min(difficulty.dynamic_obstacles, layout.n_obstacles)
    movers = rng.permutation(layout.n_obstacles)[:n]
    bounds = lateral_bounds(course, layout.sizes)
    for _ in range(5):
        v = np.zeros(layout.n_obstacles)
        speed = rng.uniform(*difficulty.dynamic_speed, size=n) * rng.choice([-1.0, 1.0], size=n)
        v[movers] = np.clip(speed, -bounds[movers], bounds[movers])
        moving = Layout(layout.start, layout.kinds, layout.centers, layout.sizes, v,
                        seed=layout.seed, repaired=layout.repaired)
        if solve(course, moving) is not None:
            return moving
    for i in movers:  # last resort: stop movers one by one until solvable
        v[i] = 0.0
        moving = Layout(layout.start, layout.kinds, layout.centers, layout.sizes, v.copy(),
                        seed=layout.seed, repaired=True)
        if solve(course, moving) is not None:
            return moving
    return layout  # all stopped: the static layout is solvable


# --------------------------------------------------------------------------------------------------
# Appearance randomisation table
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Param:
    """One randomised appearance parameter: used value is ``default`` or uniform in [low, high]."""

    default: float
    low: float
    high: float
    doc: str


APPEARANCE_TABLE: dict[str, Param] = {
    "light_azimuth_deg": Param(45.0, 0.0, 360.0, "direction of the light around the vertical axis"),
    "light_elevation_deg": Param(60.0, 20.0, 85.0, "elevation of the light above the floor plane"),
    "light_r": Param(1.0, 0.75, 1.0, "light colour, red"),
    "light_g": Param(1.0, 0.75, 1.0, "light colour, green"),
    "light_b": Param(1.0, 0.75, 1.0, "light colour, blue"),
    "ambient": Param(0.6, 0.35, 0.8, "ambient coefficient"),
    "diffuse": Param(0.35, 0.15, 0.6, "diffuse coefficient"),
    "specular": Param(0.05, 0.0, 0.3, "specular coefficient"),
    "obstacle_hue": Param(-1.0, 0.0, 1.0, "hue of each obstacle (default -1: fixed colour per kind)"),
    "obstacle_saturation": Param(0.7, 0.3, 0.9, "saturation of each obstacle"),
    "obstacle_value": Param(0.8, 0.35, 0.95, "brightness of each obstacle"),
    "wall_gray": Param(0.8, 0.55, 0.95, "grey level of the walls"),
    "wall_tint": Param(0.0, -0.08, 0.08, "warm/cold tint of the walls (red minus blue)"),
    "floor_gray": Param(0.55, 0.3, 0.8, "grey level multiplying the floor texture"),
    "ceiling_gray": Param(0.9, 0.6, 1.0, "grey level of the ceiling"),
    "floor_texture": Param(0.0, 0.0, 2.0, "floor texture index (integer; 0 grid, 1 checker, 2 plain)"),
    "wall_texture": Param(2.0, 0.0, 2.0, "wall texture index (integer; 0 grid, 1 checker, 2 plain)"),
}
INTEGER_PARAMS = ("floor_texture", "wall_texture")
PER_OBSTACLE = ("obstacle_hue", "obstacle_saturation", "obstacle_value")

# Fixed hues per kind when randomisation is off.
KIND_HUES: dict[str, float] = {"pillar": 0.0, "column": 0.6, "panel": 0.14, "hanging": 0.08, "crate": 0.78}


def sample_appearance(rng: np.random.Generator, n_obstacles: int, randomize: bool) -> dict[str, np.ndarray | float]:
    """Draw one episode's appearance from :data:`APPEARANCE_TABLE`.

    :param rng: the env's ``np_random``.
    :param n_obstacles: how many per-obstacle values to draw.
    :param randomize: ``False`` returns all defaults (no random numbers are consumed).
    :return: parameter name -> float (or ``(n_obstacles,)`` array for per-obstacle parameters).
    """
    out: dict[str, np.ndarray | float] = {}
    for name, p in APPEARANCE_TABLE.items():
        n = n_obstacles if name in PER_OBSTACLE else None
        if not randomize:
            out[name] = np.full(n, p.default) if n is not None else p.default
        elif name in INTEGER_PARAMS:
            out[name] = float(rng.integers(int(p.low), int(p.high) + 1))
        else:
            v = rng.uniform(p.low, p.high, size=n)
            out[name] = v if n is not None else float(v)
    return out
