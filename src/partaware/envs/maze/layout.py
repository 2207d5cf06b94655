"""SpriteMaze's layout: a perfect maze carved by randomised depth-first search, the longest of a few
candidates kept, and shortest paths through it. Pure functions of their seeds."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

ACTION_MEANINGS = ("NOOP", "UP", "DOWN", "LEFT", "RIGHT")
# (d_row, d_col) per action; row grows downwards, like image rows.
DELTAS = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int64)


def check_int(name: str, value: Any, low: int | None = None, high: int | None = None) -> int:
    """Validate an integer parameter (bools rejected: ``True`` is not a size)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    value = int(value)
    if low is not None and value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")
    if high is not None and value > high:
        raise ValueError(f"{name} must be <= {high}, got {value}")
    return value


def check_float(name: str, value: Any, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not (low <= value <= high):  # also rejects NaN
        raise ValueError(f"{name} must be in [{low}, {high}], got {value}")
    return value


def _generate_maze(size: int, rng: np.random.Generator, loop_fraction: float) -> np.ndarray:
    """Return ``open_`` (size, size, 5) bool: ``open_[r, c, a]`` = action ``a`` may move.

    Randomised depth-first search ("recursive backtracker") carves a perfect maze: a
    spanning tree of the grid, hence every cell is reachable from every other one and
    the goal is guaranteed reachable from the start. Then each remaining interior wall
    is removed with probability ``loop_fraction`` (0 keeps the perfect maze).
    Action 0 (noop) has delta (0, 0), so marking it open is harmless and keeps the
    step a single gather.
    """
    open_ = np.zeros((size, size, 5), dtype=bool)
    open_[:, :, 0] = True
    visited = np.zeros((size, size), dtype=bool)
    stack = [(0, 0)]
    visited[0, 0] = True
    while stack:
        r, c = stack[-1]
        nbrs = []
        for a in (1, 2, 3, 4):
            nr, nc = r + DELTAS[a, 0], c + DELTAS[a, 1]
            if 0 <= nr < size and 0 <= nc < size and not visited[nr, nc]:
                nbrs.append((a, int(nr), int(nc)))
        if not nbrs:
            stack.pop()
            continue
        a, nr, nc = nbrs[int(rng.integers(len(nbrs)))]
        open_[r, c, a] = True
        open_[nr, nc, _opposite(a)] = True
        visited[nr, nc] = True
        stack.append((nr, nc))
    if loop_fraction > 0.0:
        # Only look at DOWN and RIGHT walls so that every interior wall is seen once,
        # in a fixed order (determinism).
        for r in range(size):
            for c in range(size):
                for a in (2, 4):
                    nr, nc = r + DELTAS[a, 0], c + DELTAS[a, 1]
                    if nr < size and nc < size and not open_[r, c, a] and rng.random() < loop_fraction:
                        open_[r, c, a] = True
                        open_[nr, nc, _opposite(a)] = True
    return open_


def _opposite(a: int) -> int:
    return {1: 2, 2: 1, 3: 4, 4: 3}[a]


def shortest_path(open_: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[int] | None:
    """A shortest action sequence from ``start`` to ``goal`` (None if unreachable)."""
    prev: dict[tuple[int, int], tuple[tuple[int, int], int] | None] = {start: None}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if cell == goal:
            break
        for a in (1, 2, 3, 4):
            if open_[cell[0], cell[1], a]:
                nxt = (cell[0] + int(DELTAS[a, 0]), cell[1] + int(DELTAS[a, 1]))
                if nxt not in prev:
                    prev[nxt] = (cell, a)
                    queue.append(nxt)
    if goal not in prev:
        return None
    actions: list[int] = []
    cell = goal
    while prev[cell] is not None:
        cell, a = prev[cell]
        actions.append(a)
    return actions[::-1]


def make_layout(size: int, layout_seed: int, loop_fraction: float, candidates: int) -> np.ndarray:
    """Draw ``candidates`` mazes from one generator seeded by ``layout_seed``; keep the
    one whose shortest start->goal path is longest (first one on ties).

    Why: a random perfect maze sometimes has an almost straight solution (for 7x7 the
    minimum is 12 steps, and some seeds give exactly that), which makes a poor
    hard-exploration test. Picking the longest of a few candidates keeps the layout a
    deterministic function of the settings while making long paths the norm.
    """
    rng = np.random.default_rng(layout_seed)
    start, goal = (0, 0), (size - 1, size - 1)
    best, best_len = None, -1
    for _ in range(candidates):
        open_ = _generate_maze(size, rng, loop_fraction)
        path = shortest_path(open_, start, goal)
        assert path is not None  # a carved maze is connected
        if len(path) > best_len:
            best, best_len = open_, len(path)
    assert best is not None
    return best


def ascii_layout(open_: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> str:
    """Text drawing of the maze: ``S`` start, ``G`` goal, ``#`` walls."""
    m = open_.shape[0]
    rows = []
    for r in range(m):
        top = "#"
        mid = "#"
        for c in range(m):
            top += ("  " if open_[r, c, 1] else "##") + "#"
            ch = "S" if (r, c) == start else "G" if (r, c) == goal else " "
            mid += ch + " " + (" " if open_[r, c, 4] else "#")
        rows += [top, mid]
    rows.append("#" * (3 * m + 1))
    return "\n".join(rows)
