"""Pretraining an IDM encoder for the fixed-feature ablation (Fig. 2 of the paper).

The paper trains the encoder "on data collected by a pre-trained agent", then freezes it. Here:
``partaware pretrain-idm CHECKPOINT`` rolls out the agent stored in a training checkpoint, gathers
its (o_t, a_t, o_{t+1}) triples, trains the attention IDM on them with its own Adam, reports held-out
accuracy, and saves the IDM for ``partaware train --bonus fixed-feature-rnd --fixed-encoder FILE``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..agents.ppo.learner import act
from ..agents.ppo.policy import PolicyNet
from ..bonus.attention import AttentionIDM
from ..bonus.pretrained import PRETRAINED_FORMAT, load_pretrained_idm, save_pretrained  # noqa: F401 (re-exported)
from ..checkpoint import CheckpointError, load_any, load_weights
from ..config import TrainConfig
from ..envs import make_env


def load_agent(path: Path, device: torch.device) -> tuple[TrainConfig, dict[str, Any], Path]:
    """The config and learner state of a training checkpoint (a run directory or a file)."""
    state, ckpt = load_any(path, map_location=device)
    if "policy" not in state:
        raise CheckpointError(f"{ckpt}: not a training checkpoint")
    return TrainConfig.from_dict(state["config"]), state, ckpt


@torch.no_grad()
def agent_frames(
    cfg: TrainConfig,
    policy_state: dict[str, Any],
    steps: int,
    num_envs: int,
    with_rgb: bool,
    seed: int,
    device: torch.device,
) -> Iterator[dict[str, np.ndarray]]:
    """Roll out a trained policy (sampling its actions); yields per step, for all envs:
    obs (N,4,84,84), rgb (N,3,160,160) or None, action (N,), done (N,) of that step, and next obs/rgb."""
    env_cfg = dataclasses.replace(cfg, num_envs=num_envs)
    env = make_env(env_cfg, with_rgb=with_rgb)
    policy = PolicyNet(env.num_actions).to(device)
    load_weights(policy, policy_state, "the checkpoint", "policy")
    policy.eval()
    obs = env.reset(seed=seed)
    rgb = env.rgb().copy() if with_rgb else None
    try:
        for _ in range(steps):
            action, *_ = act(policy, torch.from_numpy(obs).to(device))
            action = action.cpu().numpy()
            next_obs, _, terminated, truncated, _ = env.step(action)
            next_rgb = env.rgb().copy() if with_rgb else None
            yield {
                "obs": obs,
                "rgb": rgb,
                "action": action,
                "done": terminated | truncated,
                "next_obs": next_obs,
                "next_rgb": next_rgb,
            }
            obs, rgb = next_obs, next_rgb
    finally:
        env.close()


def gather_transitions(
    cfg: TrainConfig,
    policy_state: dict[str, Any],
    idm_input: str,
    num_transitions: int,
    num_envs: int,
    seed: int,
    device: torch.device,
) -> dict[str, torch.Tensor]:
    """(o_t, a_t, o_{t+1}) triples of the IDM's input kind, without episode-crossing steps."""
    with_rgb = idm_input == "rgb160"
    o_t, acts, o_next = [], [], []
    kept = 0
    for step in agent_frames(
        cfg, policy_state, steps=10**9, num_envs=num_envs, with_rgb=with_rgb, seed=seed, device=device
    ):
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
    cat = lambda xs: torch.from_numpy(np.concatenate(xs)[:num_transitions])  # noqa: E731
    return {"obs": cat(o_t), "actions": cat(acts).long(), "next_obs": cat(o_next)}


def train_idm(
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
    """Adam on the IDM cross-entropy; returns train loss and held-out accuracy."""
    g = torch.Generator().manual_seed(seed)
    n = data["actions"].shape[0]
    perm = torch.randperm(n, generator=g)
    n_test = max(1, int(n * holdout))
    test, train = perm[:n_test], perm[n_test:]
    opt = torch.optim.Adam(idm.parameters(), lr=lr)
    take = lambda idx: (data["obs"][idx].to(device), data["next_obs"][idx].to(device), data["actions"][idx].to(device))  # noqa: E731
    batches = range(epochs * max(1, len(train) // batch_size))
    if progress:
        from tqdm import tqdm

        batches = tqdm(batches, desc="pretrain IDM", unit="batch")
    loss = torch.tensor(float("nan"))
    for _ in batches:
        idx = train[torch.randint(len(train), (batch_size,), generator=g)]
        loss, _ = idm.loss(*take(idx))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        accs = [idm.loss(*take(part))[1].item() * len(part) for part in test.split(1024)]
    return {"train_loss": loss.item(), "heldout_accuracy": sum(accs) / n_test, "transitions": n}
