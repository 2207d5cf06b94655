"""A trained agent stepped for its frames: what ``attention`` draws and ``pretrain-idm`` learns from.

The agent is the one :func:`partaware.playback.load_agent` rebuilds (the one agent loader: the policy in
the precision the run trained in where this device has it). Unlike :func:`partaware.playback.play`,
which plays counted episodes under a quota, this is a plain stream of steps of every env, actions chosen
by :meth:`partaware.playback.Agent.act` for either family (PPO: sampled from the policy, as in training;
Rainbow: epsilon-greedy at its epsilon_eval), from torch's global generator, which the caller seeds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np
import torch

from ...envs import make_env
from ...playback import Agent


@torch.no_grad()
def agent_frames(agent: Agent, steps: int, num_envs: int, with_rgb: bool, seed: int) -> Iterator[dict[str, np.ndarray]]:
    """Roll out ``agent`` (its actions as :meth:`~partaware.playback.Agent.act` chooses them) on its run's env;
    yields per step, for all envs: obs (N,4,84,84), rgb (N,3,160,160) or None, action (N,), done (N,) of that
    step, and next obs/rgb."""
    env = make_env(dataclasses.replace(agent.cfg, num_envs=num_envs), with_rgb=with_rgb)
    obs = env.reset(seed=seed)
    rgb = env.rgb().copy() if with_rgb else None
    try:
        for _ in range(steps):
            action = agent.act(torch.from_numpy(obs).to(agent.device), greedy=False).cpu().numpy()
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
