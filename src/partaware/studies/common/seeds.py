"""The seed loop every off-policy study runs: per seed, fresh transitions and their familiar/novel split.

Each seed collects its own transitions (the maze's layout and the agents' walks, or the ALE's random
policy, are drawn from it) and splits them by the agent's position (:func:`.data.split_by_position`);
what the study does with the split is its own. A progress bar, where asked, counts the study's units of
work (runs, steps) over all seeds.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from .data import MAZE_SPLIT_X, Split, collect, split_by_position
from .params import StudyParams


@dataclass
class SeedData:
    """One seed's data: its split, the env's action count and how long collecting it took."""

    seed: int
    split: Split
    num_actions: int
    started: float  # time.perf_counter() when the seed began (the studies time the seed's other work from it)
    collect_seconds: float


def split_x_of(params: StudyParams) -> float | None:
    """The familiar/novel boundary: the one asked for, else the maze's middle (None for ALE: the median)."""
    if params.source == "maze" and params.split_x is None:
        return MAZE_SPLIT_X
    return params.split_x


def seed_splits(params: StudyParams, seeds: tuple[int, ...], transitions: int, held_out: int) -> Iterator[SeedData]:
    """Per seed of ``seeds``: ``transitions`` transitions of ``params.source``, split with ``held_out``
    held-out states per side."""
    for seed in seeds:
        yield _seed_data(params, seed, transitions, held_out)  # no reference kept here while the study runs


def _seed_data(params: StudyParams, seed: int, transitions: int, held_out: int) -> SeedData:
    started = time.perf_counter()
    data, num_actions = collect(params.source, params.game, seed, transitions, params.idm_input)
    split = split_by_position(data, split_x_of(params), held_out, seed)  # the split holds copies of data
    return SeedData(seed, split, num_actions, started, time.perf_counter() - started)


def progress_bar(enabled: bool, total: int, desc: str, unit: str) -> Any:
    """A tqdm bar over the whole study (None when not ``enabled``)."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True)
