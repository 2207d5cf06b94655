"""A uniform sample of the transitions :func:`.episodes.play` sees, of a size fixed in advance."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


class Reservoir:
    """A uniform sample of exactly ``size`` items from a stream of unknown length (Vitter's Algorithm R):
    item j (0-based) enters when j < size, else replaces slot r ~ U{0..j} when r < size. Deterministic for
    a given stream and seed, and it holds ``size`` transitions only, never all of them (10 episodes of
    Seaquest in RGB would be ~3 GB)."""

    def __init__(self, size: int, views: tuple[str, ...], seed: int):
        self.size = size
        self.views = views
        self.rng = np.random.default_rng(seed)
        self.seen = 0
        self.actions = np.zeros(size, dtype=np.int64)
        self.obs: dict[str, np.ndarray] = {}
        self.next_obs: dict[str, np.ndarray] = {}

    def add(self, obs: dict[str, np.ndarray], action: int, next_obs: dict[str, np.ndarray]) -> None:
        j = self.seen
        self.seen += 1
        if j < self.size:
            slot = j
        else:
            slot = int(self.rng.integers(0, j + 1))
            if slot >= self.size:
                return
        for view in self.views:
            if view not in self.obs:
                self.obs[view] = np.zeros((self.size, *obs[view].shape), dtype=np.uint8)
                self.next_obs[view] = np.zeros_like(self.obs[view])
            self.obs[view][slot] = obs[view]
            self.next_obs[view][slot] = next_obs[view]
        self.actions[slot] = action

    def result(self) -> dict[str, Any]:
        kept = min(self.seen, self.size)
        out: dict[str, Any] = {"actions": torch.from_numpy(self.actions[:kept].copy())}
        for view in self.views:
            if view in self.obs:
                out[view] = {
                    "obs": torch.from_numpy(self.obs[view][:kept].copy()),
                    "next_obs": torch.from_numpy(self.next_obs[view][:kept].copy()),
                }
        return out
