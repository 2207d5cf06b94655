"""The prioritized replay's sum tree: sums, the descent, stratified and i.i.d. draws, max_recorded, state."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from partaware.agents.rainbow.sum_tree import SumTree


def _random_tree(capacity: int, seed: int) -> tuple[SumTree, np.ndarray]:
    rng = np.random.default_rng(seed)
    tree = SumTree(capacity)
    values = rng.random(capacity) * 10
    values[rng.random(capacity) < 0.2] = 0.0
    tree.set(np.arange(capacity), values)
    return tree, values


@pytest.mark.parametrize("capacity", [1, 2, 7, 64, 1000])
def test_root_and_every_node_are_the_sums_of_their_leaves(capacity):
    tree, values = _random_tree(capacity, seed=capacity)
    rng = np.random.default_rng(1)
    for _ in range(20):  # many partial updates must not drift
        indices = rng.integers(0, capacity, size=5)
        new = rng.random(5) * 3
        tree.set(indices, new)
        for i, v in zip(indices, new):
            values[i] = v
    assert tree.leaves >= capacity and tree.leaves < 2 * capacity + 1
    assert tree.total == pytest.approx(values.sum(), rel=1e-9)
    np.testing.assert_array_equal(tree.get(np.arange(capacity)), values)
    nodes = tree._nodes
    inner = np.arange(1, tree.leaves)
    np.testing.assert_array_equal(nodes[inner], nodes[2 * inner] + nodes[2 * inner + 1])
    assert not nodes[tree.leaves + capacity :].any(), "the leaves past the capacity stay 0"


@pytest.mark.parametrize("filler", [0, 30])  # a few items take the per-item path, a batch the vectorised one
def test_duplicate_indices_in_one_set_the_last_wins(filler):
    tree = SumTree(64)
    others = np.arange(10, 10 + filler)
    tree.set(np.concatenate([[3, 5, 3], others, [3]]), np.concatenate([[2.0, 1.0, 7.0], np.ones(filler), [4.0]]))
    assert tree.get([3, 5]).tolist() == [4.0, 1.0]
    assert tree.total == 5.0 + filler
    assert tree.max_recorded == 7.0, "the overwritten 7 still counts towards the max"


def test_find_matches_a_linear_search_of_the_cumulative_sum():
    rng = np.random.default_rng(3)
    capacity = 300
    # integer priorities: the tree's sums and numpy's cumsum are exact, so boundaries agree bit for bit
    values = rng.integers(0, 5, size=capacity).astype(np.float64)
    tree = SumTree(capacity)
    tree.set(np.arange(capacity), values)
    cumulative = np.cumsum(values)
    queries = np.concatenate([rng.random(2000) * tree.total, np.arange(0, cumulative[-1])])  # boundaries too
    expected = np.searchsorted(cumulative, queries, side="right")
    np.testing.assert_array_equal(tree.find(queries), expected)
    assert (values[tree.find(queries)] > 0).all(), "a zero-priority leaf is never found"


def test_a_query_at_the_total_gives_the_last_positive_leaf_never_an_empty_one():
    tree = SumTree(5)  # 8 leaves: 5..7 lie past the capacity
    tree.set([0, 2, 4], [1.0, 1.0, 0.0])
    assert tree.find([tree.total, tree.total * (1 + 1e-12), 1.0, 0.999]).tolist() == [2, 2, 2, 0]


def test_stratified_sample_draws_one_index_in_each_equal_segment_of_the_mass():
    tree, values = _random_tree(500, seed=4)
    cumulative = np.cumsum(values)
    rng = np.random.default_rng(5)
    batch = 32
    for _ in range(50):
        indices = tree.stratified_sample(batch, rng)
        assert indices.shape == (batch,)
        # draw k's mass interval [cum_before, cum_after) meets segment k of the total
        lo = np.arange(batch) / batch * tree.total
        hi = np.arange(1, batch + 1) / batch * tree.total
        before = cumulative[indices] - values[indices]
        assert (before <= hi + 1e-9).all() and (cumulative[indices] >= lo - 1e-9).all()
        assert (np.diff(indices) >= 0).all(), "segments in order give non-decreasing indices"


def test_equal_priorities_stratified_segments_are_blocks_of_indices():
    tree = SumTree(64)
    tree.set(np.arange(64), np.ones(64))
    indices = tree.stratified_sample(8, np.random.default_rng(0))
    assert (indices // 8).tolist() == list(range(8))


def test_iid_sample_frequencies_follow_the_priorities():
    tree = SumTree(10)
    priorities = np.array([1, 2, 3, 4, 0, 5, 1, 1, 2, 6], dtype=np.float64)
    tree.set(np.arange(10), priorities)
    draws = tree.sample(60_000, np.random.default_rng(7))
    counts = np.bincount(draws, minlength=10)
    assert counts[4] == 0
    positive = priorities > 0
    expected = priorities[positive] / priorities.sum() * draws.size
    assert stats.chisquare(counts[positive], expected).pvalue > 0.001


def test_max_recorded_starts_at_one_and_never_decreases():
    tree = SumTree(4)
    assert tree.max_recorded == 1.0
    tree.set([0], [0.5])
    assert tree.max_recorded == 1.0
    tree.set([1], [3.0])
    tree.set([1], [0.1])
    assert tree.max_recorded == 3.0, "an overwritten value still counts"
    tree.set([2, 3], [0.0, 2.5])
    assert tree.max_recorded == 3.0


def test_state_round_trip_gives_the_same_tree_and_draws():
    tree, _ = _random_tree(100, seed=8)
    tree.set([0], [42.0])
    tree.set([0], [1.0])
    state = tree.state_dict()
    other = SumTree(100)
    other.load_state_dict(state)
    np.testing.assert_array_equal(other._nodes, tree._nodes)
    assert other.max_recorded == 42.0
    a = tree.stratified_sample(32, np.random.default_rng(9))
    b = other.stratified_sample(32, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="capacity"):
        SumTree(99).load_state_dict(state)


def test_bad_input_is_refused():
    tree = SumTree(4)
    with pytest.raises(ValueError, match="at least 0"):
        tree.set([0], [-1.0])
    with pytest.raises(ValueError, match="at least 0"):
        tree.set([0], [np.nan])
    with pytest.raises(IndexError):
        tree.set([4], [1.0])
    with pytest.raises(ValueError, match="all 0"):
        tree.sample(1, np.random.default_rng(0))
    with pytest.raises(ValueError):
        SumTree(0)
