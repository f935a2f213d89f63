"""Analytic swept collision test, shared by the environment and the layout solver.

The drone flies at a fixed altitude and every obstacle spans that altitude band, so collision is a
2-D problem in the horizontal plane: a disk of radius ``radius`` (the drone) moving along an
axis-aligned segment against *rounded boxes*. A rounded box is the core rectangle
``[x0, x1] x [y0, y1]`` dilated by ``rho``: a plain box has ``rho = 0``, a vertical cylinder of
radius ``R`` centred at ``(cx, cy)`` is the degenerate rectangle ``(cx, cy, cx, cy)`` with ``rho = R``.

Because the moves are axis-aligned, the Minkowski sum of obstacle and drone cuts the line of motion
in one interval, so the first contact is found exactly (no sampling): a thin obstacle can never be
passed through. Touching (distance exactly ``radius``) is not a collision.
"""

from __future__ import annotations

import numpy as np

# Column indices of an obstacle row.
X0, Y0, X1, Y1, RHO = range(5)


def sweep_fraction(
    boxes: np.ndarray,
    radius: float,
    px: np.ndarray | float,
    py: np.ndarray | float,
    axis: np.ndarray | int,
    delta: np.ndarray | float,
) -> np.ndarray:
    """Fraction of an axis-aligned move travelled before the drone first touches each obstacle.

    All arguments broadcast against ``boxes[..., 0]``: pass ``boxes`` of shape ``(M, 5)`` and scalars
    for one move, or ``(1, M, 5)`` boxes and ``(E, 1)`` moves for a batch of moves.

    :param boxes: rounded boxes ``(..., 5)``: ``x0, y0, x1, y1, rho`` (see module docstring).
    :param radius: drone radius (m).
    :param px: start x of the drone centre.
    :param py: start y of the drone centre.
    :param axis: 0 for a move along x, 1 for a move along y.
    :param delta: signed length of the move (non-zero).
    :return: array of the broadcast shape: contact fraction in ``[0, 1]`` (0 if already overlapping),
        ``inf`` where the move is clear of that obstacle.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    x0, y0, x1, y1, rho = (boxes[..., k] for k in range(5))
    if np.ndim(axis) == 0:  # fast path: one axis for the whole batch
        along_x = int(axis) == 0
        a0, a1, p0, p1 = (x0, x1, y0, y1) if along_x else (y0, y1, x0, x1)
        q, s0 = (py, px) if along_x else (px, py)
        return _interval_hit(a0, a1, p0, p1, rho, q, s0, radius, delta)
    along_x = np.asarray(axis) == 0
    # Coordinates along the motion (a) and perpendicular to it (p).
    a0 = np.where(along_x, x0, y0)
    a1 = np.where(along_x, x1, y1)
    p0 = np.where(along_x, y0, x0)
    p1 = np.where(along_x, y1, x1)
    q = np.where(along_x, py, px)
    s0 = np.where(along_x, px, py)
    return _interval_hit(a0, a1, p0, p1, rho, q, s0, radius, delta)


def _interval_hit(
    a0: np.ndarray, a1: np.ndarray, p0: np.ndarray, p1: np.ndarray, rho: np.ndarray,
    q: np.ndarray | float, s0: np.ndarray | float, radius: float, delta: np.ndarray | float,
) -> np.ndarray:
    """Contact fraction of a move along coordinate a, given the obstacle extents along (a) and across (p)."""
    delta = np.asarray(delta, dtype=np.float64)
    reach = rho + radius
    dq = np.maximum(np.maximum(p0 - q, q - p1), 0.0)
    near = dq < reach
    half = np.sqrt(np.maximum(reach * reach - dq * dq, 0.0))
    lo = a0 - half
    hi = a1 + half
    forward = delta > 0
    length = np.abs(delta)
    # Distance to travel before contact (negative when the start already overlaps).
    gap = np.where(forward, lo - s0, s0 - hi)
    not_behind = np.where(forward, hi > s0, lo < s0)
    hit = near & not_behind & (gap < length)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # over: subnormal move lengths
        frac = np.maximum(gap, 0.0) / length
    return np.where(hit, frac, np.inf)


def first_contact(
    boxes: np.ndarray, radius: float, px: float, py: float, axis: int, delta: float
) -> float:
    """Smallest contact fraction of one move over all ``boxes`` (``inf`` when the move is clear).

    :param boxes: rounded boxes ``(M, 5)``.
    :param radius: drone radius (m).
    :param px: start x.
    :param py: start y.
    :param axis: 0 (x) or 1 (y).
    :param delta: signed move length.
    :return: contact fraction in ``[0, 1]`` or ``inf``.
    """
    if len(boxes) == 0:
        return float("inf")
    return float(sweep_fraction(boxes, radius, px, py, axis, delta).min())
