"""Tests of the prioritized-replay sum tree."""

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_agdqn.common.sum_tree import SumTree


def brute_force_find(priorities: np.ndarray, values: np.ndarray) -> np.ndarray:
    """First leaf whose cumulative sum exceeds the value; a value at the total maps to the last positive leaf."""
    cumsum = np.cumsum(priorities)
    found = np.searchsorted(cumsum, values, side="right")
    return np.minimum(found, np.flatnonzero(priorities > 0)[-1])


def filled_tree(priorities: np.ndarray) -> SumTree:
    tree = SumTree(len(priorities))
    tree.update(np.arange(len(priorities)), priorities)
    return tree


@pytest.mark.parametrize("capacity", [1, 2, 5, 8, 1000])
def test_total_equals_sum_of_leaves_after_random_updates(capacity: int) -> None:
    rng = np.random.default_rng(capacity)
    tree = SumTree(capacity)
    leaves = np.zeros(capacity)
    for _ in range(50):
        idx = rng.integers(0, capacity, size=rng.integers(1, 40))
        prio = rng.random(idx.size) * rng.choice([1e-3, 1.0, 1e3])
        tree.update(idx, prio)
        for i, p in zip(idx, prio):  # sequential reference: last write wins
            leaves[i] = p
        np.testing.assert_array_equal(tree[np.arange(capacity)], leaves)
        assert tree.total == pytest.approx(leaves.sum(), rel=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    priorities=st.lists(st.integers(0, 1000), min_size=1, max_size=70).filter(lambda p: sum(p) > 0),
    fractions=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20),
    boundaries=st.lists(st.integers(0, 70), max_size=5),
)
def test_find_matches_brute_force(priorities: list[int], fractions: list[float], boundaries: list[int]) -> None:
    # Integer priorities make every partial sum exact in float64, so the tree and the brute force must
    # agree exactly, including values that sit on a boundary between leaves (and zero-priority leaves).
    prio = np.array(priorities, dtype=np.float64)
    tree = filled_tree(prio)
    cumsum = np.cumsum(prio)
    values = np.concatenate(
        [
            np.array(fractions) * tree.total,
            cumsum[np.minimum(np.array(boundaries, dtype=np.int64), len(prio) - 1)],
            [0.0, tree.total],
        ]
    )
    found = tree.find(values)
    np.testing.assert_array_equal(found, brute_force_find(prio, values))
    assert np.all(prio[found] > 0)


@settings(max_examples=100, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    capacity=st.integers(1, 300),
    zero_fraction=st.floats(0.0, 0.9),
)
def test_find_never_returns_empty_leaf_with_float_priorities(seed: int, capacity: int, zero_fraction: float) -> None:
    rng = np.random.default_rng(seed)
    prio = rng.random(capacity) * 10.0 ** rng.uniform(-6, 6, capacity)
    prio[rng.random(capacity) < zero_fraction] = 0.0
    prio[rng.integers(capacity)] = 1.0
    tree = filled_tree(prio)
    total = tree.total
    values = np.concatenate([rng.random(50) * total, [0.0, total, np.nextafter(total, 0.0)]])
    found = tree.find(values)
    assert np.all((found >= 0) & (found < capacity))
    assert np.all(prio[found] > 0)
    # Away from the edges between leaves the answer is the brute-force one.
    cumsum = np.cumsum(prio)
    gap = np.min(np.abs(values[:, None] - cumsum[None, :]), axis=1)
    safe = gap > 1e-9 * total
    np.testing.assert_array_equal(found[safe], brute_force_find(prio, values)[safe])


def test_sampling_frequencies_match_priorities() -> None:
    prio = np.array([1.0, 2.0, 0.0, 4.0, 8.0, 3.0, 0.5, 5.5])
    tree = filled_tree(prio)
    rng = np.random.default_rng(12345)
    n_calls, batch = 6250, 32  # 200,000 samples, drawn as the replay buffer draws them
    counts = np.bincount(np.concatenate([tree.sample(batch, rng) for _ in range(n_calls)]), minlength=8)
    n = n_calls * batch
    expected = prio / prio.sum() * n
    assert counts[2] == 0  # a zero-priority leaf is never drawn
    positive = expected > 0
    chi2 = np.sum((counts[positive] - expected[positive]) ** 2 / expected[positive])
    # 6 degrees of freedom: P(chi2 > 40) < 1e-6 even for multinomial draws (stratified sampling has less
    # variance still). An off-by-one leaf shift or a lost segment gives chi2 in the thousands.
    assert chi2 < 40.0, (chi2, counts, expected)
    np.testing.assert_allclose(counts / n, prio / prio.sum(), atol=0.005)


def test_stratified_sample_covers_segments() -> None:
    tree = filled_tree(np.ones(64))
    rng = np.random.default_rng(0)
    # Uniform priorities and 64 segments: exactly one sample per leaf, in order.
    np.testing.assert_array_equal(tree.sample(64, rng), np.arange(64))
    # Non-power-of-two capacity: padding leaves are never returned.
    tree = filled_tree(np.ones(5))
    assert set(tree.sample(1000, rng).tolist()) == set(range(5))


def test_duplicate_indices_last_write_wins() -> None:
    tree = SumTree(8)
    tree.update(np.array([3, 5, 3, 3]), np.array([1.0, 7.0, 2.0, 4.0]))
    assert tree[3] == 4.0
    assert tree[5] == 7.0
    assert tree.total == 11.0
    tree.update(np.array([5, 5]), np.array([0.0, 0.5]))
    np.testing.assert_array_equal(tree[np.array([3, 5])], [4.0, 0.5])
    assert tree.total == 4.5


def test_max_priority_is_running_maximum() -> None:
    tree = SumTree(4, initial_max_priority=1.0)
    assert tree.max_priority == 1.0
    tree.update(np.array([0, 1]), np.array([0.5, 3.0]))
    assert tree.max_priority == 3.0
    tree.update(np.array([1]), np.array([0.1]))  # lowering a priority does not lower the maximum
    assert tree.max_priority == 3.0


def test_scalar_priority_broadcasts_and_getitem_shapes() -> None:
    tree = SumTree(6)
    tree.update(np.array([0, 2, 4]), 2.0)
    assert tree.total == 6.0
    assert isinstance(tree[2], float)
    assert tree[np.array([[0, 1], [2, 3]])].shape == (2, 2)


def test_pickle_round_trip() -> None:
    rng = np.random.default_rng(1)
    tree = filled_tree(rng.random(100))
    tree.update(np.array([7]), np.array([9.0]))
    clone = pickle.loads(pickle.dumps(tree))
    np.testing.assert_array_equal(clone[np.arange(100)], tree[np.arange(100)])
    assert clone.total == tree.total
    assert clone.max_priority == tree.max_priority == 9.0
    np.testing.assert_array_equal(clone.sample(32, np.random.default_rng(5)), tree.sample(32, np.random.default_rng(5)))
    clone.update(np.array([0]), np.array([100.0]))  # the copy is independent and still works
    assert clone.total == pytest.approx(tree.total - tree[0] + 100.0)


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="capacity"):
        SumTree(0)
    tree = SumTree(4)
    with pytest.raises(ValueError, match="total"):
        tree.sample(2, np.random.default_rng(0))  # all priorities 0
    with pytest.raises(IndexError):
        tree.update(np.array([4]), np.array([1.0]))
    with pytest.raises(IndexError):
        tree.update(np.array([-1]), np.array([1.0]))
    with pytest.raises(TypeError):
        tree.update(np.array([0.5]), np.array([1.0]))
    with pytest.raises(ValueError, match="priorities"):
        tree.update(np.array([0]), np.array([-1.0]))
    with pytest.raises(ValueError, match="priorities"):
        tree.update(np.array([0]), np.array([np.nan]))
    tree.update(np.array([0]), np.array([1.0]))
    with pytest.raises(ValueError, match="values"):
        tree.find(np.array([1.5]))
    with pytest.raises(ValueError, match="batch_size"):
        tree.sample(0, np.random.default_rng(0))
