"""ICM (Pathak et al. 2017) as a plug-in bonus: its loss by hand, its bonus falls on familiar transitions,
it trains through the unchanged trainer on SpriteMaze, and it works on frames outside a rollout."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from partaware.agents.ppo.trainer import Trainer
from partaware.bonus.registry import make_bonus
from partaware.envs.maze import SpriteMazeVecEnv


def _maze_transitions(n: int, seed: int = 0):
    env = SpriteMazeVecEnv(16, maze_size=7)
    rng = np.random.default_rng(seed)
    obs = env.reset(seed=seed)
    prev, nxt, acts = [], [], []
    while sum(len(a) for a in acts) < n:
        a = rng.integers(0, env.num_actions, 16)
        new, _, term, trunc, _ = env.step(a)
        keep = ~(term | trunc)
        prev.append(obs[keep, -1:])
        nxt.append(new[keep, -1:])
        acts.append(a[keep])
        obs = new
    cat = lambda xs: torch.from_numpy(np.concatenate(xs)[:n])  # noqa: E731
    return cat(prev), cat(nxt), cat(acts).long()


def test_icm_loss_and_bonus_by_hand(tiny_cfg):
    cfg = tiny_cfg(bonus="icm")
    bonus = make_bonus(cfg, 5, torch.device("cpu"))
    prev, nxt, acts = _maze_transitions(32)
    net = bonus.net
    with torch.no_grad():
        phi_t, phi_n = net.encode(prev), net.encode(nxt)
        pred = net.forward_model(torch.cat([phi_t, F.one_hot(acts, 5).float()], 1))
        logits = net.inverse(torch.cat([phi_t, phi_n], 1))
    fwd = 0.5 * ((pred - phi_n) ** 2).sum(1)  # Pathak's Eq. 6 with eta = 1
    ce = -torch.log_softmax(logits, 1)[torch.arange(32), acts]
    torch.testing.assert_close(bonus.score_frames(nxt, prev_frames=prev, actions=acts), fwd)
    out = bonus.train_frames(nxt, prev_frames=prev, actions=acts)
    assert out["loss"] == pytest.approx((0.8 * ce.mean() + 0.2 * fwd.mean()).item(), rel=1e-5)  # Eq. 7, beta 0.2
    with pytest.raises(ValueError, match="prev_frames"):
        bonus.score_frames(nxt)


def test_icm_bonus_drops_on_familiar_transitions_not_on_novel_ones(tiny_cfg):
    torch.manual_seed(0)
    cfg = tiny_cfg(bonus="icm", bonus_lr=1e-3)
    bonus = make_bonus(cfg, 5, torch.device("cpu"))
    prev, nxt, acts = _maze_transitions(1200, seed=1)
    train, held = slice(0, 1000), slice(1000, 1200)
    novel_prev, novel_next, novel_acts = prev[held].flip(-1), nxt[held].flip(-1), acts[held]  # a mirrored maze

    def mean_bonus(p, n, a):
        return bonus.score_frames(n, prev_frames=p, actions=a).mean().item()

    before_fam = mean_bonus(prev[held], nxt[held], acts[held])
    for step in range(150):
        idx = torch.randint(0, 1000, (64,), generator=torch.Generator().manual_seed(step))
        bonus.train_frames(nxt[train][idx], prev_frames=prev[train][idx], actions=acts[train][idx])
    after_fam = mean_bonus(prev[held], nxt[held], acts[held])
    after_nov = mean_bonus(novel_prev, novel_next, novel_acts)
    assert after_fam < 0.5 * before_fam  # it learned the familiar dynamics
    assert after_nov > after_fam  # and a never-seen picture earns more


def test_icm_trains_through_the_unchanged_trainer_on_the_maze(tiny_cfg):
    cfg = tiny_cfg(bonus="icm", game="SpriteMaze", total_steps=4 * 16 * 6, update_proportion=1.0, bonus_lr=1e-3)
    tr = Trainer(cfg, env=SpriteMazeVecEnv(cfg.num_envs, maze_size=5))
    row = tr.train()
    assert row["loss/icm_loss"] > 0 and np.isfinite(row["bonus/raw_mean"]) and row["bonus/scaled_mean"] > 0
    rows = [r for r in (tr.run_dir / "metrics.jsonl").read_text().splitlines()]
    import json

    losses = [json.loads(r)["loss/icm_loss"] for r in rows]
    assert losses[-1] < losses[0]
