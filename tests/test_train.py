"""The training loop on the fake env: the bonus reaches the advantages, the run directory is complete."""

import dataclasses
import json

import pytest
import torch

from partaware.agents.ppo.trainer import Trainer
from partaware.checkpoint import checkpoint_paths, load_latest


def _trainer(cfg, fake_env_cls, resume=False):
    return Trainer(cfg, env=fake_env_cls(cfg.num_envs), resume=resume)


def test_nonzero_bonus_changes_advantages_and_int_coef_zero_is_plain_ppo(tiny_cfg, fake_env_cls):
    tr = _trainer(tiny_cfg(), fake_env_cls)
    tr.collect_rollout()
    tr.rollout.int_rewards.zero_()
    no_bonus = tr.compute_batch().advantages.clone()
    tr.rollout.int_rewards.copy_(torch.rand_like(tr.rollout.int_rewards))
    with_bonus = tr.compute_batch().advantages
    assert not torch.allclose(no_bonus, with_bonus)

    # int_coef = 0: the advantages are plain PPO's (ext_coef * A_ext) whatever the bonus.
    tr.cfg = tiny_cfg(int_coef=0.0)
    a = tr.compute_batch().advantages.clone()
    tr.rollout.int_rewards.mul_(10)
    torch.testing.assert_close(a, tr.compute_batch().advantages)
    from partaware.agents.ppo.advantages import gae

    _, v_ext, _ = tr.policy(tr.obs)
    ext_adv, _ = gae(
        tr.rollout.ext_rewards, tr.rollout.ext_values, v_ext, tr.rollout.dones, tr.cfg.gamma, tr.cfg.gae_lambda
    )
    torch.testing.assert_close(a, (tr.cfg.ext_coef * ext_adv).flatten())


def test_bonus_reaches_the_loss_through_the_loop(tiny_cfg, fake_env_cls):
    # Same seed, same env: a run whose bonus is scored differs from one with int_coef 0 only through
    # the intrinsic advantage, so the policy weights must end up different.
    results = []
    for int_coef in (1.0, 0.0):
        cfg = tiny_cfg(int_coef=int_coef, total_steps=64, run_dir=str(tiny_cfg().run_dir) + f"-{int_coef}")
        tr = _trainer(cfg, fake_env_cls)
        tr.train()
        results.append(torch.cat([p.flatten() for p in tr.policy.actor.parameters()]))
    assert not torch.allclose(results[0], results[1])


def test_rewards_clipped_for_learner_raw_for_scores(tiny_cfg, fake_env_cls):
    # Blocks start a few pixels from the right edge, so episodes often end on a raw reward of 3.
    cfg = tiny_cfg(num_steps=64, total_steps=256)
    tr = Trainer(cfg, env=fake_env_cls(cfg.num_envs, spawn=(70, 78)))
    tr.train()
    learner = tr.rollout.ext_rewards
    assert learner.max() == 1.0 and learner.min() >= 0.0  # the learner saw the 3s, clipped to 1
    episodes = [json.loads(l) for l in open(tr.run_dir / "episodes.jsonl")]
    returns = {e["return"] for e in episodes}
    assert 3.0 in returns and returns <= {0.0, 3.0}  # the scores are raw: one reward of 3, or none


def test_run_directory_contents(tiny_cfg, fake_env_cls):
    cfg = tiny_cfg()
    tr = _trainer(cfg, fake_env_cls)
    tr.train()
    d = tr.run_dir
    for name in ("config.json", "env.json", "versions.json", "metrics.jsonl", "episodes.jsonl"):
        assert (d / name).is_file(), name
    assert any((d / "tb").iterdir())
    rows = [json.loads(l) for l in open(d / "metrics.jsonl")]
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert rows[-1]["global_step"] == cfg.total_steps
    for key in (
        "sps",
        "loss/pg_loss",
        "loss/ext_v_loss",
        "loss/int_v_loss",
        "loss/entropy",
        "loss/rnd_loss",
        "bonus/raw_mean",
        "bonus/scaled_mean",
        "return_mean_100",
    ):
        assert key in rows[-1], key
    saved = json.loads((d / "config.json").read_text())
    assert saved["gamma"] == 0.99 and saved["ent_coef"] == 0.01 and saved["preset"] == "dense"
    assert len(checkpoint_paths(d)) == cfg.keep_checkpoints
    state, _ = load_latest(d)
    assert state["iteration"] == 3 and state["global_step"] == cfg.total_steps


def test_none_bonus_runs_same_loop(tiny_cfg, fake_env_cls):
    tr = _trainer(tiny_cfg(bonus="none"), fake_env_cls)
    row = tr.train()
    assert row["bonus/raw_mean"] == 0.0


def test_seed_makes_run_reproducible(tiny_cfg, fake_env_cls, tmp_path):
    weights = []
    for k in range(2):
        cfg = tiny_cfg(run_dir=str(tmp_path / f"r{k}"))
        tr = _trainer(cfg, fake_env_cls)
        tr.train()
        weights.append(torch.cat([p.flatten() for p in tr.policy.parameters()]))
    assert torch.equal(weights[0], weights[1])


def test_resume_continues_without_gap_or_duplicate(tiny_cfg, fake_env_cls, tmp_path):
    full_cfg = tiny_cfg(run_dir=str(tmp_path / "full"), total_steps=4 * 16 * 4)
    full = _trainer(full_cfg, fake_env_cls)
    full.train()

    part_cfg = tiny_cfg(run_dir=str(tmp_path / "part"), total_steps=4 * 16 * 4)
    part = _trainer(dataclasses.replace(part_cfg, total_steps=4 * 16 * 2), fake_env_cls)  # stops halfway
    part.train()
    resumed = _trainer(part_cfg, fake_env_cls, resume=True)
    assert resumed.iteration == 2
    resumed.train()
    rows = [json.loads(l) for l in open(tmp_path / "part" / "metrics.jsonl")]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    for a, b in zip(full.policy.parameters(), resumed.policy.parameters()):
        assert torch.equal(a, b)
    full_rows = [json.loads(l) for l in open(tmp_path / "full" / "metrics.jsonl")]
    assert [r["loss/pg_loss"] for r in rows] == [r["loss/pg_loss"] for r in full_rows]


@pytest.mark.parametrize("reset", [True, False], ids=["reset (reference)", "continue"])
def test_random_agent_phase_feeds_statistics_then_resets_or_hands_over(tiny_cfg, fake_env_cls, reset):
    cfg = tiny_cfg(obs_norm_init_iters=3, reset_after_obs_init=reset)
    tr = _trainer(cfg, fake_env_cls)
    count = tr.bonus.obs_norm.rms.count.item()
    tr.init_observation_stats()
    assert round(tr.bonus.obs_norm.rms.count.item() - count) == 3 * cfg.num_steps * cfg.num_envs
    # 48 random steps with episodes of <= 40: some ended (not logged)
    assert len(tr.episodes.recent) == 0 and tr.episodes.total_episodes == 0
    if reset:  # reference RND: the learner's first step resets every env (ppo_agent.py:418-420)
        assert (tr.episodes.lengths == 0).all()
    else:  # every env is mid-episode, and the learner continues it
        assert (tr.episodes.lengths > 0).all()


def test_train_is_the_random_agent_phase_then_one_iterate_per_update(tiny_cfg, fake_env_cls, tmp_path):
    looped = _trainer(tiny_cfg(run_dir=str(tmp_path / "looped")), fake_env_cls)
    last = looped.train()
    stepped = _trainer(tiny_cfg(run_dir=str(tmp_path / "stepped")), fake_env_cls)
    stepped.init_observation_stats()
    rows = [stepped.iterate() for _ in range(stepped.cfg.num_iterations)]
    stepped.logger.close()
    assert [r["iteration"] for r in rows] == [1, 2, 3] and rows[-1]["global_step"] == stepped.cfg.total_steps
    assert [r["loss/pg_loss"] for r in rows][-1] == last["loss/pg_loss"]
    for a, b in zip(looped.policy.parameters(), stepped.policy.parameters()):
        assert torch.equal(a, b)
    assert set(last["seconds"]) == {"rollout", "bonus", "advantages", "optimise", "record"}
    assert all(t >= 0 for t in last["seconds"].values())
    logged = [json.loads(line) for line in open(tmp_path / "looped" / "metrics.jsonl")]
    assert "seconds" not in logged[-1]  # wall-clock phases are returned, never logged
