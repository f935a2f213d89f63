"""Course geometry: actions, layout splits, obstacle kinds, the course and a layout, and the obstacles' footprints.

Coordinates: x points forward (start line at x = 0, finish line at x = ``length``), y points to the
drone's left, z up. The drone moves on a 1 m lattice: columns are the integer y values it can occupy
without touching a side wall, rows are x = 0, 1, ..., ``length``. Nothing here touches pybullet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uav_env.collision import sweep_fraction
from uav_env.defaults import DEFAULTS

# Actions (shared with the env): 0 left (+y), 1 right (-y), 2 forward (+x).
LEFT, RIGHT, FORWARD = 0, 1, 2
ACTION_NAMES = ("left", "right", "forward")  # by action index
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

    length: int = DEFAULTS.course_length
    width: float = DEFAULTS.course_width
    height: float = 3.0
    altitude: float = 1.5
    drone_radius: float = DEFAULTS.drone_radius
    drone_half_height: float = 0.1
    max_steps: int = DEFAULTS.max_steps
    start_columns: tuple[int, ...] = (-1, 0, 1)
    zone: tuple[float, float] = (1.5, DEFAULTS.course_length - 1.0)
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
