"""
Array-backed binary sum tree for prioritized replay (Schaul et al. 2016), vectorised with numpy.

Layout: ``tree[1]`` is the root, node ``i`` has children ``2i`` and ``2i + 1``, and the leaves are
``tree[size:size + capacity]`` with ``size`` the next power of two >= ``capacity`` (padding leaves stay 0).
Both :meth:`SumTree.update` and :meth:`SumTree.find` walk the ``log2(size)`` levels once for the whole
batch, so their cost is ``O(batch * log n)`` in numpy operations and ``O(log n)`` Python steps.
Internal sums are recomputed from the children on every update (never incremented by deltas), so they
do not drift.

Why not torchrl's ``SumSegmentTreeFp64``: its fast part is a prebuilt C++ extension (there is no Python
fallback). The torchrl 0.14.1 wheel's extension does not load with the project's pinned torch 2.13
(``ImportError: undefined symbol`` from libtorch, an ABI mismatch), so it could not even be timed here, and
it would add torchrl, tensordict, pyvers and hoptorch to the dependencies for one data structure. This
tree is plain numpy, picklable as is, and at capacity 32,768 on one thread of the 2-core development
machine takes a median of about 41 us for ``sample(32)`` and 49 us for ``update(32)``
(``python benchmarks/sum_tree.py``; a per-sample Python-loop tree takes 55 us and 76 us, an O(n)
``cumsum`` + ``searchsorted`` sample 76 us), negligible beside one training step of the recurrent policies.
"""

from __future__ import annotations

import numpy as np


class SumTree:
    """
    Sum tree over ``capacity`` non-negative leaf priorities (float64).

    :param capacity: number of leaves (replay slots)
    :param initial_max_priority: starting value of :attr:`max_priority`, the priority that the replay
        buffer gives new data before any priority was written
    """

    def __init__(self, capacity: int, initial_max_priority: float = 1.0) -> None:
        if int(capacity) != capacity or capacity < 1:
            raise ValueError(f"capacity must be an integer >= 1, got {capacity}")
        if not (np.isfinite(initial_max_priority) and initial_max_priority > 0):
            raise ValueError(f"initial_max_priority must be finite and > 0, got {initial_max_priority}")
        self.capacity = int(capacity)
        self._size = 1 << max(0, (self.capacity - 1).bit_length())  # leaves of the full tree
        self._depth = self._size.bit_length() - 1  # levels below the root
        self._tree = np.zeros(2 * self._size, dtype=np.float64)
        self._max_priority = float(initial_max_priority)

    def __len__(self) -> int:
        return self.capacity

    @property
    def total(self) -> float:
        """Sum of all leaf priorities."""
        return float(self._tree[1])

    @property
    def max_priority(self) -> float:
        """
        Largest priority ever written (or ``initial_max_priority``). It never decreases, so new data keeps
        a high priority after the priorities of old data were lowered (as Dopamine's
        ``max_recorded_priority``).
        """
        return self._max_priority

    def _check_indices(self, indices: np.ndarray | int) -> np.ndarray:
        indices = np.asarray(indices)
        if indices.size and not np.issubdtype(indices.dtype, np.integer):
            raise TypeError(f"indices must be integers, got dtype {indices.dtype}")
        indices = indices.astype(np.int64, copy=False)
        if indices.size and (indices.min() < 0 or indices.max() >= self.capacity):
            raise IndexError(f"indices must be in [0, {self.capacity}), got range [{indices.min()}, {indices.max()}]")
        return indices

    def __getitem__(self, indices: np.ndarray | int) -> np.ndarray | float:
        """
        :param indices: a leaf index or an array of them (no negative indices)
        :return: the leaf priorities, with the shape of ``indices``
        """
        idx = self._check_indices(indices)
        out = self._tree[self._size + idx]
        return float(out) if out.ndim == 0 else out

    def update(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """
        Set leaf priorities and refresh the sums on their paths to the root.

        :param indices: ``(k,)`` leaf indices; when an index repeats, the last of its priorities is kept
        :param priorities: ``(k,)`` finite, non-negative priorities (a scalar is broadcast)
        """
        idx = self._check_indices(indices).reshape(-1)
        prio = np.broadcast_to(np.asarray(priorities, dtype=np.float64), np.asarray(indices).shape).reshape(-1)
        if idx.size == 0:
            return
        if not np.all(np.isfinite(prio)) or prio.min() < 0:
            raise ValueError("priorities must be finite and >= 0")
        # Last write wins: numpy does not specify which value a repeated fancy-index assignment keeps,
        # so keep the last occurrence of each index explicitly.
        rev_unique, rev_first = np.unique(idx[::-1], return_index=True)
        prio = prio[::-1][rev_first]
        nodes = rev_unique + self._size
        self._tree[nodes] = prio
        self._max_priority = max(self._max_priority, float(prio.max()))
        # Repeated parents get the same value written twice, which is harmless, so no unique per level.
        tree, children = self._tree, self._tree.reshape(-1, 2)  # row i of `children` = nodes 2i, 2i + 1
        for _ in range(self._depth):
            nodes >>= 1
            pair = children[nodes]
            tree[nodes] = pair[:, 0] + pair[:, 1]

    def find(self, values: np.ndarray) -> np.ndarray:
        """
        Prefix-sum search: for each value ``v`` the leaf ``i`` with ``cumsum[i - 1] <= v < cumsum[i]``.

        Never returns a zero-priority leaf: a value at or (by rounding) past the end of the total maps to
        the last leaf with a positive priority. ``O(log n)`` per value; the rare values that rounding sends
        into an empty leaf are redone with an ``O(n)`` search.

        :param values: ``(k,)`` values in ``[0, total]``
        :return: ``(k,)`` int64 leaf indices
        """
        original = np.asarray(values, dtype=np.float64).reshape(-1)
        values = original.copy()  # reduced in place on the way down
        if self.total <= 0:
            raise ValueError("cannot search a sum tree whose total priority is 0")
        if values.size and (not np.all(np.isfinite(values)) or values.min() < 0 or values.max() > self.total):
            raise ValueError(f"values must be in [0, total={self.total}]")
        tree = self._tree
        nodes = np.ones(values.shape, dtype=np.int64)
        for _ in range(self._depth):
            nodes <<= 1  # left child
            left_sum = tree[nodes]
            go_right = values >= left_sum
            values -= left_sum * go_right
            nodes += go_right
        leaves = nodes - self._size
        # Rounding in the subtractions can carry a value past the mass of a subtree (always for a value of
        # exactly `total`), which ends on its last leaf; if that one has no priority, redo those few values
        # with an exact O(n) prefix-sum search, clipped to the last positive leaf.
        empty = tree[nodes] <= 0
        if empty.any():
            priorities = tree[self._size : self._size + self.capacity]
            cumsum = np.cumsum(priorities)
            last_positive = int(np.flatnonzero(priorities > 0)[-1])
            redo = np.searchsorted(cumsum, original[empty], side="right")
            leaves[empty] = np.minimum(redo, last_positive)
        return leaves

    def sample(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """
        Stratified sampling: one uniform value in each of ``batch_size`` equal segments of ``[0, total)``.
        The expected count of leaf ``i`` in a batch is ``batch_size * priority_i / total`` (as for
        independent draws), with less variance, and a batch spreads over the priority mass.

        :param batch_size: number of indices
        :param rng: the random generator (e.g. ``np.random.default_rng(seed)``)
        :return: ``(batch_size,)`` int64 leaf indices, ordered by segment
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        total = self.total
        segment = total / batch_size
        values = (np.arange(batch_size) + rng.random(batch_size)) * segment
        return self.find(np.minimum(values, total))
