"""Pretraining an IDM encoder for the fixed-feature ablation (Fig. 2 of the paper).

The paper trains the encoder "on data collected by a pre-trained agent", then freezes it. Here:
``partaware pretrain-idm CHECKPOINT`` rolls out the agent stored in a training checkpoint (loaded by
:func:`partaware.playback.load_agent`), gathers its (o_t, a_t, o_{t+1}) triples, trains the attention IDM
on them with its own Adam (the studies' one IDM training loop, :mod:`.common.idm`), reports held-out
accuracy, and saves the IDM for ``partaware train --bonus fixed-feature-rnd --fixed-encoder FILE``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..bonus.attention import AttentionIDM
from ..bonus.pretrained import PRETRAINED_FORMAT, load_pretrained_idm, save_pretrained  # noqa: F401 (re-exported)
from ..playback import Agent, load_agent
from .common.idm import IDMLearner, train_idm
from .common.rollout import agent_frames


@dataclass(frozen=True)
class PretrainParams:
    """Everything ``partaware pretrain-idm`` is run with."""

    #: the trained agent: a run directory (its newest good checkpoint) or a checkpoint file
    path: Path
    #: the file the pretrained IDM is written to (.pt)
    out: Path
    #: the IDM's input, "rgb160" or "gray84"; None: the run's
    idm_input: str | None = None
    transitions: int = 40_000
    num_envs: int = 16
    epochs: int = 5
    idm_lr: float = 1e-3
    batch_size: int = 256
    #: seed of the environments, of the agent's actions and of training
    seed: int = 0
    device: str = "cpu"
    progress: bool = True


def pretrain_idm(params: PretrainParams) -> dict[str, Any]:
    """Gather the agent's transitions, train a fresh IDM on them and save it to ``params.out``; returns the
    training record saved with it (train loss, held-out accuracy, transitions)."""
    device = torch.device(params.device)
    agent = load_agent(params.path, device)  # a CheckpointError is a UserError: one line
    idm_input = params.idm_input or agent.cfg.idm_input
    torch.manual_seed(params.seed)
    data = gather_transitions(agent, idm_input, params.transitions, params.num_envs, params.seed)
    idm = AttentionIDM(agent.num_actions, idm_input).to(device)
    result = fit_pretrained(
        idm, data, params.epochs, params.idm_lr, params.batch_size, device, seed=params.seed, progress=params.progress
    )
    save_pretrained(idm, params.out, {"game": agent.cfg.game, "source": str(agent.checkpoint), **result})
    return result


def gather_transitions(
    agent: Agent, idm_input: str, num_transitions: int, num_envs: int, seed: int
) -> dict[str, torch.Tensor]:
    """(o_t, a_t, o_{t+1}) triples of the IDM's input kind, without episode-crossing steps."""
    with_rgb = idm_input == "rgb160"
    o_t, acts, o_next = [], [], []
    kept = 0
    for step in agent_frames(agent, steps=10**9, num_envs=num_envs, with_rgb=with_rgb, seed=seed):
        valid = ~step["done"]
        if with_rgb:
            o_t.append(step["rgb"][valid])
            o_next.append(step["next_rgb"][valid])
        else:
            o_t.append(step["obs"][valid][:, -1:])
            o_next.append(step["next_obs"][valid][:, -1:])
        acts.append(step["action"][valid])
        kept += int(valid.sum())
        if kept >= num_transitions:
            break

    def cat(xs: list[np.ndarray]) -> torch.Tensor:
        return torch.from_numpy(np.concatenate(xs)[:num_transitions])

    return {"obs": cat(o_t), "actions": cat(acts).long(), "next_obs": cat(o_next)}


def fit_pretrained(
    idm: AttentionIDM,
    data: dict[str, torch.Tensor],
    epochs: int,
    lr: float,
    batch_size: int,
    device: torch.device,
    holdout: float = 0.1,
    seed: int = 0,
    progress: bool = True,
) -> dict[str, float]:
    """Adam on the IDM cross-entropy over ``epochs`` passes of minibatches; returns the last train loss and
    the accuracy on a held-out ``holdout`` share of the transitions."""
    g = torch.Generator().manual_seed(seed)
    n = data["actions"].shape[0]
    perm = torch.randperm(n, generator=g)
    n_test = max(1, int(n * holdout))
    test, train = perm[:n_test], perm[n_test:]

    def take(idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return data["obs"][idx].to(device), data["next_obs"][idx].to(device), data["actions"][idx].to(device)

    steps = epochs * max(1, len(train) // batch_size)
    curve = train_idm(
        IDMLearner(idm, lr),
        lambda: take(train[torch.randint(len(train), (batch_size,), generator=g)]),
        steps,
        record_every=max(1, steps),
        progress="pretrain IDM" if progress else None,
    )
    with torch.no_grad():
        accs = [idm.loss(*take(part))[1].item() * len(part) for part in test.split(1024)]
    train_loss = curve[-1]["loss"] if curve else float("nan")
    return {"train_loss": train_loss, "heldout_accuracy": sum(accs) / n_test, "transitions": n}
