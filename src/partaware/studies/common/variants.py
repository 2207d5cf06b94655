"""The rows of an off-policy study: one bonus, its code size and which extra input it is fed.

``partaware novelty`` and ``partaware stability`` compare the same bonuses side by side; a row is a
:class:`Variant`, chosen by name on the command line (:func:`pick_variants`), and each seed builds a fresh
bonus for it (:func:`variant_bonus`) from the study's training config.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

from ...bonus.registry import make_bonus
from ...config import TrainConfig
from ...errors import ConfigError

#: the extra inputs a variant can take: the top-n code z (Eq. 13), the soft map alpha (Eq. 11), the IDM's
#: features f (Eq. 8), the agent's true cell (the oracle, a perfect attention map at n = 1), or none
VIEWS = ("z", "alpha", "f", "oracle", None)


@dataclass(frozen=True)
class Variant:
    name: str  # row label
    bonus: str  # registry name of the bonus whose nets and fusion are used
    code_n: int = 1
    #: the extra input: "z" (top-n code), "alpha", "f", "oracle" (true cell) or None (plain RND, ICM)
    view: str | None = None

    @property
    def oracle(self) -> bool:
        """Whether the extra input is the agent's true cell rather than anything the IDM computes."""
        return self.view == "oracle"


def pick_variants(available: tuple[Variant, ...], names: list[str] | tuple[str, ...] | None) -> tuple[Variant, ...]:
    """The rows named in ``names`` (in that order, each once), or all of ``available`` for none; an unknown
    name is one :class:`ConfigError` line that lists the known ones."""
    if not names:
        return available
    known = {v.name: v for v in available}
    unknown = [name for name in names if name not in known]
    if unknown:
        raise ConfigError(
            f"--variants: unknown {', '.join(map(repr, unknown))}; choose from {', '.join(map(repr, known))}"
        )
    return tuple(known[name] for name in dict.fromkeys(names))


def variant_bonus(variant: Variant, cfg: TrainConfig, num_actions: int, seed: int) -> Any:
    """A fresh bonus (target, predictor, statistics) for ``variant`` on the CPU, its nets initialised from
    ``seed`` so that every variant of a seed starts from the same random state."""
    torch.manual_seed(seed)
    vcfg = dataclasses.replace(cfg, bonus=variant.bonus, code_n=variant.code_n)
    return make_bonus(vcfg, num_actions, torch.device("cpu"))
