"""The trainer is reference RND (openai/random-network-distillation): one update's losses
computed by hand in numpy, no advantage normalisation and no gradient clipping by default, the reference
policy network, minibatches of whole envs, and one preset per game whatever its spelling."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from partaware.agents.ppo import learner as ppo
from partaware.agents.ppo.policy import PolicyNet
from partaware.agents.ppo.storage import minibatches
from partaware.agents.ppo.trainer import Trainer
from partaware.config import TrainConfig, resolve
from partaware.games import check_game


def _gae_np(rewards, values, next_value, dones, gamma, lam):
    T = rewards.shape[0]
    adv = np.zeros_like(rewards)
    last = np.zeros_like(next_value)
    for t in reversed(range(T)):
        nv = next_value if t == T - 1 else values[t + 1]
        nd = np.ones_like(next_value) if dones is None else 1.0 - dones[t]
        delta = rewards[t] + gamma * nv * nd - values[t]
        last = delta + gamma * lam * nd * last
        adv[t] = last
    return adv


def _scored_trainer(cfg, fake_env_cls):
    tr = Trainer(cfg, env=fake_env_cls(cfg.num_envs))
    tr.init_observation_stats()
    tr.collect_rollout()
    tr.score_bonus()
    return tr


def test_one_ppo_rnd_update_by_hand(tiny_cfg, fake_env_cls):
    cfg = tiny_cfg(bonus="rnd", obs_norm_init_iters=1)
    assert not cfg.norm_adv and cfg.max_grad_norm == 0 and cfg.minibatch_order == "envs"
    tr = _scored_trainer(cfg, fake_env_cls)
    ro = tr.rollout
    batch = tr.compute_batch()

    # Advantages: episodic extrinsic GAE, non-episodic intrinsic GAE, 2 * A_ext + 1 * A_int, not normalised.
    with torch.no_grad():
        _, nv_ext, nv_int = tr.policy(tr.obs)
    f = lambda x: x.double().cpu().numpy()  # noqa: E731
    a_ext = _gae_np(f(ro.ext_rewards), f(ro.ext_values), f(nv_ext), f(ro.dones), cfg.gamma, cfg.gae_lambda)
    a_int = _gae_np(f(ro.int_rewards), f(ro.int_values), f(nv_int), None, cfg.int_gamma, cfg.gae_lambda)
    np.testing.assert_allclose(f(batch.advantages), (2.0 * a_ext + 1.0 * a_int).reshape(-1), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(f(batch.ext_returns), (a_ext + f(ro.ext_values)).reshape(-1), rtol=1e-5, atol=1e-6)

    # The first minibatch as the trainer cuts it (whole envs), with old log-probs moved so the clip bites.
    mb = batch[next(minibatches(cfg.batch_size, cfg.num_minibatches, tr.device, order="envs", num_envs=cfg.num_envs))]
    gen = torch.Generator().manual_seed(0)
    mb = dataclasses.replace(mb, logprobs=mb.logprobs + 0.3 * torch.randn(mb.logprobs.shape, generator=gen))
    terms = ppo.ppo_losses(tr.policy, mb, cfg)
    with torch.no_grad():
        logits, v_ext, v_int = (f(x) for x in tr.policy(mb.obs))
    logp = (
        logits
        - np.log(np.exp(logits - logits.max(1, keepdims=True)).sum(1, keepdims=True))
        - logits.max(1, keepdims=True)
    )
    a = mb.actions.numpy()
    ratio = np.exp(logp[np.arange(len(a)), a] - f(mb.logprobs))
    adv = f(mb.advantages)
    pg = np.mean(np.maximum(-adv * ratio, -adv * np.clip(ratio, 1 - cfg.clip_coef, 1 + cfg.clip_coef)))
    v_loss_ext = 0.5 * np.mean((v_ext - f(mb.ext_returns)) ** 2)
    v_loss_int = 0.5 * np.mean((v_int - f(mb.int_returns)) ** 2)
    entropy = np.mean(-(np.exp(logp) * logp).sum(1))
    total = pg - cfg.ent_coef * entropy + cfg.vf_coef * (v_loss_ext + v_loss_int)
    assert np.any(np.abs(ratio - 1) > cfg.clip_coef)  # the clipped branch is exercised
    for key, want in (("pg_loss", pg), ("ext_v_loss", v_loss_ext), ("int_v_loss", v_loss_int),
                      ("entropy", entropy), ("loss", total)):  # fmt: skip
        assert terms[key].item() == pytest.approx(want, rel=1e-4, abs=1e-6), key

    # The predictor's loss on a random 25% of the minibatch: whitened newest frame of s_{t+1}, clipped to
    # [-5, 5], mean squared error over the 512 features, mean over the kept samples.
    bonus = tr.bonus
    torch.manual_seed(7)
    keep = (torch.rand(mb.index.shape[0]) < cfg.update_proportion).numpy()
    frames = f(ro.next_frames.flatten(0, 1)[mb.index])[keep]
    mean, var = f(bonus.obs_norm.rms.mean), f(bonus.obs_norm.rms.var)
    x = np.clip((frames - mean) / (np.sqrt(var) + 1e-8), -5, 5)
    with torch.no_grad():
        xt = torch.from_numpy(x).float()
        err = ((f(bonus.target(xt)) - f(bonus.predictor(xt))) ** 2).mean(1)
    torch.manual_seed(7)
    got = bonus.update(ro, mb.index)["rnd_loss"].item()
    assert 0 < keep.sum() < len(keep)
    assert got == pytest.approx(err.mean(), rel=1e-4)


def test_by_default_no_advantage_normalisation_and_no_gradient_clipping(tiny_cfg, fake_env_cls, monkeypatch):
    cfg = tiny_cfg(bonus="rnd", obs_norm_init_iters=1, update_epochs=1)
    tr = _scored_trainer(cfg, fake_env_cls)
    batch = tr.compute_batch()
    seen = []
    real = ppo.ppo_losses

    def spy(policy, mb, c):
        seen.append(mb.advantages.clone())
        return real(policy, mb, c)

    def no_clip(*a, **k):
        raise AssertionError("gradients were clipped")

    monkeypatch.setattr(ppo, "ppo_losses", spy)
    monkeypatch.setattr(torch.nn.utils, "clip_grads_with_norm_", no_clip)
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", no_clip)
    terms = tr.optimise(batch)
    assert terms["loss/grad_norm"] > 0
    fed = torch.cat(seen)
    order = torch.cat(list(minibatches(cfg.batch_size, cfg.num_minibatches, tr.device, order="envs",
                                       num_envs=cfg.num_envs)))  # fmt: skip
    torch.testing.assert_close(fed, batch.advantages[order])  # exactly the raw combined advantages
    # the spy can fail: with the CleanRL settings both happen
    tr2 = _scored_trainer(dataclasses.replace(cfg, run_dir=cfg.run_dir + "-2", max_grad_norm=0.5), fake_env_cls)
    with pytest.raises(AssertionError, match="clipped"):
        tr2.optimise(tr2.compute_batch())


def test_minibatches_are_whole_envs_in_a_fixed_order():
    cuts = [list(m) for m in minibatches(12, 2, torch.device("cpu"), order="envs", num_envs=4)]
    # 3 steps x 4 envs, flat t * 4 + n: minibatch 0 = envs 0-1, minibatch 1 = envs 2-3
    assert [sorted(c) for c in cuts] == [[0, 1, 4, 5, 8, 9], [2, 3, 6, 7, 10, 11]]
    again = [list(m) for m in minibatches(12, 2, torch.device("cpu"), order="envs", num_envs=4)]
    assert cuts == again


def test_policy_is_reference_rnds_network():
    net = PolicyNet(num_actions=18)
    convs = [m for m in net.trunk.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (32, (8, 8), (4, 4)), (64, (4, 4), (2, 2)), (64, (4, 4), (1, 1))]  # fmt: skip
    linears = [m for m in net.trunk.modules() if isinstance(m, torch.nn.Linear)]
    assert [(lin.in_features, lin.out_features) for lin in linears] == [(64 * 6 * 6, 256), (256, 448)]
    for branch in (net.actor_branch[0], net.critic_branch[0]):  # residual branches, init scale 0.1
        assert branch.weight.shape == (448, 448)
        torch.testing.assert_close(torch.linalg.svdvals(branch.weight), torch.full((448,), 0.1), atol=1e-5, rtol=0)
    for head, rows in ((net.actor, 18), (net.critic_ext, 1), (net.critic_int, 1)):  # heads, init scale 0.01
        assert head.weight.shape == (rows, 448)
        assert torch.linalg.svdvals(head.weight).max().item() == pytest.approx(0.01, rel=1e-4)
    # both branches are residual: zeroing them leaves the trunk's features
    obs = torch.randint(0, 255, (3, 4, 84, 84), dtype=torch.uint8)
    with torch.no_grad():
        for branch in (net.actor_branch[0], net.critic_branch[0]):
            branch.weight.zero_()
            branch.bias.zero_()
        hidden = net.trunk(obs.float() / 255)
        logits, v_ext, _ = net(obs)
    torch.testing.assert_close(logits, net.actor(hidden))
    torch.testing.assert_close(v_ext, net.critic_ext(hidden).squeeze(-1))


SPELLINGS = {
    "Seaquest": ("Seaquest", "ALE/Seaquest-v5", "seaquest"),
    "Qbert": ("Qbert", "ALE/Qbert-v5", "qbert"),
    "Zaxxon": ("Zaxxon", "ALE/Zaxxon-v5", "zaxxon"),
    "Hero": ("Hero", "ALE/Hero-v5", "hero"),
    "Solaris": ("Solaris", "ALE/Solaris-v5", "solaris"),
    "MontezumaRevenge": ("MontezumaRevenge", "ALE/MontezumaRevenge-v5", "montezuma_revenge"),
}


@pytest.mark.parametrize("game", sorted(SPELLINGS))
def test_every_accepted_spelling_gives_the_same_preset(game):
    sparse = game in ("Solaris", "MontezumaRevenge")
    for name in SPELLINGS[game]:
        check_game(name)  # the env layer accepts it
        cfg = resolve(TrainConfig(game=name))
        assert cfg.preset == ("sparse" if sparse else "dense"), name
        assert (cfg.gamma, cfg.int_gamma, cfg.ent_coef) == ((0.999, 0.99, 0.001) if sparse else (0.99, 0.99, 0.01))
        assert cfg.run_dir == f"runs/{game}-rnd-s1"
