"""The lattice solver: a shortest (hence highest-return) action sequence through a layout, with the env's own
swept collision test, so "solvable" means solvable by the environment."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uav_env.collision import sweep_fraction
from uav_env.defaults import DEFAULTS
from uav_env.geometry import (
    ACTION_MOVES,
    FORWARD,
    LEFT,
    RIGHT,
    Course,
    Layout,
    advance_obstacles,
    lateral_bounds,
    swept_span,
)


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
        self,
        reward_finish: float = DEFAULTS.reward_finish,
        reward_forward: float = DEFAULTS.reward_forward,
        reward_sideways: float = DEFAULTS.reward_sideways,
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
