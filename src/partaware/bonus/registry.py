"""Bonus registry: the trainer builds a bonus by name and never imports a concrete one."""

from __future__ import annotations

from collections.abc import Callable

import torch

from ..config import TrainConfig
from .base import Bonus, NoBonus

_REGISTRY: dict[str, Callable[..., Bonus]] = {}


def register(name: str) -> Callable[[type[Bonus]], type[Bonus]]:
    def deco(cls: type[Bonus]) -> type[Bonus]:
        if name in _REGISTRY:
            raise ValueError(f"bonus {name!r} registered twice")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def _load_builtin() -> None:
    # Importing the modules runs their @register decorators.
    from . import part_rnd, rnd  # noqa: F401


def available() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def needs_rgb(cfg: TrainConfig) -> bool:
    _load_builtin()
    return _REGISTRY[cfg.bonus].uses_rgb(cfg)


def make_bonus(cfg: TrainConfig, num_actions: int, device: torch.device) -> Bonus:
    _load_builtin()
    if cfg.bonus not in _REGISTRY:
        raise KeyError(f"unknown bonus {cfg.bonus!r}; registered: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[cfg.bonus](cfg, num_actions, device)


_REGISTRY["none"] = NoBonus
