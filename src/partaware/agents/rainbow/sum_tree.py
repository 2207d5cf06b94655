"""The sum tree behind prioritized replay: leaf i holds item i's priority, every inner node the sum of its two
children, so drawing an item with probability proportional to its priority is one descent from the root.

It follows Dopamine's tree (``dopamine/tf/replay_memory/sum_tree.py``) in what it computes:

- float64 nodes over 2**ceil(log2 capacity) leaves, the leaves past the capacity held at 0 (``:82-88``);
- a query scaled by the root total walks left while it is below the left child's sum, else right with the
  left sum taken off (``:117-142``);
- ``stratified_sample(B)`` cuts [0, 1] into B equal segments and draws one uniform in each (``:164-168``);
- ``max_recorded`` starts at 1.0 (``:90``) and is the max over every value ever set, overwritten ones included
  (``:198``); Dopamine gives new replay items this priority.

Where ours differs, and why:

- ``set`` takes a batch and recomputes each touched parent from its children (level by level, vectorised)
  instead of adding deltas up the path, so no rounding error accumulates: the root is always the sum of
  its two children as computed now.
- Duplicate indices in one ``set``: the last value wins, as Dopamine's loop over the batch does
  (``prioritized_replay_buffer.py:223-224``); numpy's fancy assignment does not promise an order, so the
  duplicates are removed explicitly.
- The descent never steps into a subtree whose sum is 0. Dopamine can, on a query that lands on a float
  boundary, return a zero-priority leaf (padding, or a leaf past the capacity) and rely on the replay's
  validity check to redraw it; here such a leaf is never returned while the total is positive, which keeps
  every returned index in ``[0, capacity)`` and every returned priority positive.
- Randomness comes from a ``numpy.random.Generator`` the caller owns (Dopamine uses the ``random``
  module), so a replay memory can checkpoint and restore it for a bit-exact resume.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["SumTree"]

#: Dopamine's initial max_recorded_priority (sum_tree.py:90)
INITIAL_MAX_PRIORITY = 1.0
#: up to this many items, ``set`` walks each path to the root in Python (cheaper than ~3 numpy calls per level)
_SCALAR_PATH_MAX = 8


class SumTree:
    """A binary sum tree over ``capacity`` non-negative priorities.

    Layout: a heap in one float64 array, node 1 is the root, node k's children are 2k and 2k+1, and the
    leaves are nodes ``leaves .. 2*leaves - 1`` (node 0 is unused).
    """

    def __init__(self, capacity: int):
        capacity = int(capacity)
        if capacity < 1:
            raise ValueError(f"a sum tree needs a capacity of at least 1, not {capacity}")
        self.capacity = capacity
        self.depth = max(0, math.ceil(math.log2(capacity)))
        self.leaves = 1 << self.depth
        self._nodes = np.zeros(2 * self.leaves, dtype=np.float64)
        self.max_recorded = INITIAL_MAX_PRIORITY

    # ------------------------------------------------------------------ reading
    @property
    def total(self) -> float:
        """The sum of all priorities (the root)."""
        return float(self._nodes[1])

    def get(self, indices) -> np.ndarray:
        """The stored priorities of ``indices`` (float64, same shape)."""
        indices = self._checked_indices(indices)
        return self._nodes[self.leaves + indices]

    def leaf_values(self) -> np.ndarray:
        """A copy of all ``capacity`` priorities."""
        return self._nodes[self.leaves : self.leaves + self.capacity].copy()

    # ------------------------------------------------------------------ writing
    def set(self, indices, values) -> None:
        """Set the priorities of ``indices`` to ``values`` (duplicates: the last one wins) and recompute their
        ancestors. Every value counts towards ``max_recorded``, also one overwritten in the same call."""
        indices = self._checked_indices(indices).reshape(-1)
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.shape != indices.shape:
            raise ValueError(f"{indices.size} indices but {values.size} priorities")
        if indices.size == 0:
            return
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            raise ValueError("priorities must be finite and at least 0")
        self.max_recorded = max(self.max_recorded, float(values.max()))
        if indices.size <= _SCALAR_PATH_MAX:
            # a few items (the replay's adds): plain Python over the path to the root beats a numpy call per level
            nodes = self._nodes
            for index, value in zip(indices.tolist(), values.tolist()):
                node = index + self.leaves
                nodes[node] = value
                for _ in range(self.depth):
                    node >>= 1
                    nodes[node] = nodes[2 * node] + nodes[2 * node + 1]
            return
        # last wins: the first occurrence of each index in the reversed batch is its last in the batch
        unique, first_in_reversed = np.unique(indices[::-1], return_index=True)
        nodes = unique + self.leaves
        self._nodes[nodes] = values[::-1][first_in_reversed]
        self._recompute_parents(nodes)

    def _recompute_parents(self, nodes: np.ndarray) -> None:
        """Recompute every ancestor of ``nodes`` (all on the leaf level) from its children, a level at a time. A
        parent shared by two nodes is written twice with the same sum (its children are final by then), so the
        levels need no de-duplication."""
        nodes = nodes.copy()
        for _ in range(self.depth):
            nodes >>= 1
            self._nodes[nodes] = self._nodes[2 * nodes] + self._nodes[2 * nodes + 1]

    def _rebuild(self) -> None:
        """Recompute every inner node from the leaves (after loading them)."""
        start = self.leaves
        while start > 1:
            parents = np.arange(start // 2, start)
            self._nodes[parents] = self._nodes[2 * parents] + self._nodes[2 * parents + 1]
            start //= 2

    # ------------------------------------------------------------------ sampling
    def find(self, queries) -> np.ndarray:
        """The leaf index for each query, a mass in ``[0, total)``: the first leaf whose cumulative sum exceeds
        it. One vectorised descent, a level at a time. A query at or past the total gives the last leaf with a
        positive priority; a subtree whose sum is 0 is never entered while its sibling's sum is positive."""
        queries = np.array(queries, dtype=np.float64, copy=True).reshape(-1)
        children = self._nodes.reshape(-1, 2)  # row k: the children 2k and 2k+1 of node k, gathered in one call
        nodes = np.ones(queries.shape, dtype=np.int64)
        for _ in range(self.depth):
            pair = children[nodes]
            left_sum = pair[:, 0]
            # a query past a zero-sum right child (float rounding at the boundary) stays left
            go_right = (queries >= left_sum) & (pair[:, 1] > 0.0)
            queries -= left_sum * go_right
            nodes = 2 * nodes + go_right
        return nodes - self.leaves

    def stratified_sample(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """``batch_size`` indices, one drawn from each of ``batch_size`` equal segments of the total mass
        (Dopamine's stratified_sample)."""
        self._check_positive_total()
        bounds = np.linspace(0.0, 1.0, batch_size + 1)
        fractions = rng.uniform(bounds[:-1], bounds[1:])
        return self.find(fractions * self.total)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` indices drawn independently with probability proportional to priority."""
        self._check_positive_total()
        return self.find(rng.random(n) * self.total)

    def _check_positive_total(self) -> None:
        if not self.total > 0.0:
            raise ValueError("cannot sample from a sum tree whose priorities are all 0")

    def _checked_indices(self, indices) -> np.ndarray:
        indices = np.asarray(indices, dtype=np.int64)
        if indices.size and (indices.min() < 0 or indices.max() >= self.capacity):
            raise IndexError(f"sum tree index out of range [0, {self.capacity})")
        return indices

    # ------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
        """The leaves and max_recorded (the inner nodes are rebuilt on load)."""
        return {"capacity": self.capacity, "leaves": self.leaf_values(), "max_recorded": float(self.max_recorded)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        leaves = np.asarray(state["leaves"], dtype=np.float64)
        if int(state["capacity"]) != self.capacity or leaves.shape != (self.capacity,):
            raise ValueError(f"a sum tree of capacity {state['capacity']} cannot load into one of {self.capacity}")
        self._nodes[:] = 0.0
        self._nodes[self.leaves : self.leaves + self.capacity] = leaves
        self._rebuild()
        self.max_recorded = float(state["max_recorded"])
