"""The studies' attention IDM: built from a seed, trained by its own Adam, and asked where it looks.

There is one IDM training loop for every study (``novelty``, ``stability``, ``pretrain-idm``): the
IDM's cross-entropy of Eq. 12 on (o_t, a_t, o_{t+1}) minibatches, stepped through
:func:`partaware.nets.optim.guarded_step`, so a non-finite loss or gradient stops the study before the
step is applied (as it does the trainer's IDM update in ``bonus/idm_input.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import torch

from ...bonus.attention import MAP_SIDE, AttentionIDM, code_cell
from ...nets.layers import use_channels_last
from ...nets.optim import guarded_step
from ...nets.precision import use_precision
from .data import Transitions

#: (o_t, o_{t+1}, a_t) of a minibatch, in the IDM's view
IDMBatch = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


def new_idm(num_actions: int, idm_input: str, precision: str, seed: int, channels_last: bool = False) -> AttentionIDM:
    """A freshly initialised IDM (Eq. 8-12), its weights drawn from ``seed``, its nets in ``precision``
    (resolved: fp32 or bf16) as in training."""
    torch.manual_seed(seed)
    return use_channels_last(use_precision(AttentionIDM(num_actions, idm_input), precision), channels_last)


class IDMLearner:
    """The IDM and its own Adam at the trainer's IDM learning rate; one guarded step per minibatch."""

    def __init__(self, idm: AttentionIDM, lr: float) -> None:
        self.idm = idm
        self.optimizer = torch.optim.Adam(idm.parameters(), lr=lr)

    def step(self, prev: torch.Tensor, nxt: torch.Tensor, actions: torch.Tensor) -> tuple[float, float]:
        """One Adam step on the minibatch; returns its loss and accuracy (before the step). The IDM is left
        in eval mode, as its codes are read between steps."""
        self.idm.train()
        loss, acc = self.idm.loss(prev, nxt, actions)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        guarded_step(self.optimizer, self.idm.parameters(), {"idm_loss": loss})
        self.idm.eval()
        return loss.item(), acc.item()


def train_idm(
    learner: IDMLearner,
    next_batch: Callable[[], IDMBatch],
    steps: int,
    record_every: int = 1,
    progress: str | None = None,
) -> list[dict[str, float]]:
    """``steps`` steps of ``learner``, each on the minibatch ``next_batch()`` draws; returns the loss and
    accuracy of every ``record_every``-th step. ``progress`` names a tqdm bar over the steps (None: no bar)."""
    batches: Iterable[int] = range(1, steps + 1)
    if progress is not None:
        from tqdm import tqdm

        batches = tqdm(batches, desc=progress, unit="batch")
    curve = []
    for step in batches:
        loss, acc = learner.step(*next_batch())
        if step % record_every == 0:
            curve.append({"step": step, "loss": loss, "acc": acc})
    return curve


def near_agent(cell: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """Per state, whether the attention's argmax cell is within one cell of the agent's true cell (both as
    indices into the MAP_SIDE x MAP_SIDE code grid)."""
    return ((cell // MAP_SIDE - true // MAP_SIDE).abs() <= 1) & ((cell % MAP_SIDE - true % MAP_SIDE).abs() <= 1)


@torch.no_grad()
def attention_hits(idm: AttentionIDM, data: Transitions) -> float:
    """Share of states whose attention argmax is within one cell of the agent's true cell."""
    m = torch.cat([idm.attention_map(part) for part in data.idm_next.split(1024)]).flatten(1)
    return float(near_agent(m.argmax(1), code_cell(data.position)).float().mean())
