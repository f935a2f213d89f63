"""Layout generation with repair: every generated layout is solvable within the step budget."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_env.collision import sweep_fraction
from uav_env.defaults import DEFAULTS
from uav_env.geometry import (
    ACTION_MOVES,
    DEFAULT_KIND_WEIGHTS,
    FORWARD,
    KINDS,
    LEFT,
    PANEL_DEPTH,
    PANEL_WIDTH_FACTOR,
    RIGHT,
    SIZE_QUANTUM,
    SPLIT_SIZE,
    SPLITS,
    Course,
    Kind,
    Layout,
    footprint_boxes,
    lateral_bounds,
)
from uav_env.solver import solve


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

    n_obstacles: int = DEFAULTS.n_obstacles
    obstacle_size: tuple[float, float] = DEFAULTS.obstacle_size
    dynamic_obstacles: int = DEFAULTS.dynamic_obstacles
    dynamic_speed: tuple[float, float] = DEFAULTS.dynamic_speed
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
