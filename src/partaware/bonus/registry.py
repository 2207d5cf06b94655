"""Bonus registry: the trainer builds a bonus by name and never imports a concrete one.

Importing this module imports the built-in bonuses, whose ``@register`` decorators fill
:data:`~partaware.bonus.base.REGISTRY`; the registry itself uses nothing of theirs but the classes'
own declarations (:meth:`Bonus.uses_rgb`, :attr:`Bonus.needs_input_stats`).
"""

from __future__ import annotations

import torch

from ..config import TrainConfig
from ..errors import ConfigError
from ..nets.precision import resolve_precision, use_precision
from . import icm, oracle, part_rnd, rnd  # noqa: F401  (registers the built-in bonuses)
from .base import REGISTRY, Bonus, register

__all__ = ["register", "available", "bonus_class", "needs_rgb", "make_bonus"]


def available() -> list[str]:
    return sorted(REGISTRY)


def bonus_class(name: str) -> type[Bonus]:
    if name not in REGISTRY:
        raise ConfigError(f"unknown bonus {name!r}; registered: {', '.join(available())}")
    return REGISTRY[name]


def needs_rgb(cfg: TrainConfig) -> bool:
    """Whether the bonus, so configured, reads RGB frames (the env must then provide them)."""
    return bonus_class(cfg.bonus).uses_rgb(cfg)


def make_bonus(cfg: TrainConfig, num_actions: int, device: torch.device) -> Bonus:
    """The bonus ``cfg.bonus``, its nets set to ``cfg.precision`` (every net the bonus lists in
    :meth:`Bonus.modules`, a user's registered bonus included)."""
    bonus = bonus_class(cfg.bonus)(cfg, num_actions, device)
    precision = resolve_precision(cfg.precision, device, warn=False)
    for module in bonus.modules().values():
        use_precision(module, precision)
    return bonus
