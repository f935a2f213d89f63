"""
Time ``SumTree.sample(32)`` and ``SumTree.update(32)`` at capacity 32,768 (the paper's buffer size and
minibatch, Table 1) on one thread, median over many repetitions.

For scale it also times a per-sample Python-loop sum tree (the classic OpenAI-baselines style) and the
naive O(n) alternative (``np.cumsum`` + ``np.searchsorted`` over all priorities per sample call).

Run: ``python benchmarks/sum_tree.py [--reps 5000]``
"""

from __future__ import annotations

import argparse
import os
import time

# One thread, set before numpy loads its BLAS (the tree uses none, but keep the figure honest).
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np

from sb3_agdqn.common.sum_tree import SumTree


class LoopSumTree:
    """Reference: the same tree updated and searched one sample at a time in Python."""

    def __init__(self, capacity: int) -> None:
        self.size = 1 << (capacity - 1).bit_length()
        self.tree = np.zeros(2 * self.size)

    def update(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        tree = self.tree
        for i, p in zip(indices.tolist(), priorities.tolist()):
            node = i + self.size
            tree[node] = p
            node //= 2
            while node >= 1:
                tree[node] = tree[2 * node] + tree[2 * node + 1]
                node //= 2

    def sample(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        tree = self.tree
        segment = tree[1] / batch_size
        out = np.empty(batch_size, dtype=np.int64)
        for k, v in enumerate(((np.arange(batch_size) + rng.random(batch_size)) * segment).tolist()):
            node = 1
            while node < self.size:
                left = 2 * node
                if v < tree[left]:
                    node = left
                else:
                    v -= tree[left]
                    node = left + 1
            out[k] = node - self.size
        return out


def naive_sample(priorities: np.ndarray, batch_size: int, rng: np.random.Generator) -> np.ndarray:
    cumsum = np.cumsum(priorities)
    values = (np.arange(batch_size) + rng.random(batch_size)) * (cumsum[-1] / batch_size)
    return np.searchsorted(cumsum, values, side="right")


def median_us(fn, reps: int) -> float:
    for _ in range(min(100, reps)):  # warm-up
        fn()
    times = np.empty(reps)
    for r in range(reps):
        t0 = time.perf_counter()
        fn()
        times[r] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--capacity", type=int, default=32_768)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--reps", type=int, default=5000)
    args = parser.parse_args()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass

    rng = np.random.default_rng(0)
    cap, bs = args.capacity, args.batch_size
    init = rng.random(cap) + 1e-3

    tree = SumTree(cap)
    tree.update(np.arange(cap), init)
    loop = LoopSumTree(cap)
    loop.update(np.arange(cap), init)
    leaves = init.copy()

    batches = [rng.integers(0, cap, bs) for _ in range(64)]
    prios = [rng.random(bs) + 1e-3 for _ in range(64)]
    counter = iter(range(10**12))

    def upd(t) -> None:
        k = next(counter) % 64
        t.update(batches[k], prios[k])

    results = {
        "SumTree.sample": median_us(lambda: tree.sample(bs, rng), args.reps),
        "SumTree.update": median_us(lambda: upd(tree), args.reps),
        "python-loop tree sample": median_us(lambda: loop.sample(bs, rng), args.reps // 5),
        "python-loop tree update": median_us(lambda: upd(loop), args.reps // 5),
        "naive cumsum+searchsorted sample": median_us(lambda: naive_sample(leaves, bs, rng), args.reps // 5),
    }
    print(f"capacity={cap} batch={bs} reps={args.reps} (median, one thread)")
    for name, us in results.items():
        print(f"  {name:34s} {us:9.1f} us")


if __name__ == "__main__":
    main()
