"""RND: a frozen target, a predictor that learns, a bonus on s_{t+1}."""

import torch

from partaware.agents.ppo.storage import Rollout
from partaware.bonus.registry import make_bonus


def _rollout(T=8, N=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    ro = Rollout.allocate(T, N, with_rgb=False, device=torch.device("cpu"))
    ro.obs[:] = torch.randint(0, 256, ro.obs.shape, generator=g, dtype=torch.uint8)
    return ro


def test_target_gets_no_gradient_and_predictor_loss_falls(tiny_cfg):
    torch.manual_seed(0)
    cfg = tiny_cfg(update_proportion=1.0, bonus_lr=1e-3)
    bonus = make_bonus(cfg, num_actions=5, device=torch.device("cpu"))
    ro = _rollout()
    bonus.score(ro)  # updates the observation statistics
    target_before = {k: v.clone() for k, v in bonus.target.state_dict().items()}
    index = torch.arange(ro.num_steps * ro.num_envs)
    losses = [bonus.update(ro, index)["rnd_loss"].item() for _ in range(60)]
    assert losses[-1] < 0.2 * losses[0], losses[::10]
    assert all(p.grad is None for p in bonus.target.parameters())
    assert not any(p.requires_grad for p in bonus.target.parameters())
    for k, v in bonus.target.state_dict().items():
        assert torch.equal(v, target_before[k]), k
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in bonus.predictor.parameters())


def test_score_shape_non_negative_and_uses_next_frames(tiny_cfg):
    cfg = tiny_cfg()
    bonus = make_bonus(cfg, num_actions=5, device=torch.device("cpu"))
    ro = _rollout()
    b = bonus.score(ro)
    assert b.shape == (ro.num_steps, ro.num_envs)
    assert (b >= 0).all() and torch.isfinite(b).all()
    # Changing s_0 (never an s_{t+1}) does not change any bonus; changing s_T's last frame does. Both sides are
    # computed under the same input statistics (score would fold the rollout in once more and move them).
    every = torch.arange(32)
    before = bonus.errors(*bonus.inputs(ro, every)).view(8, 4)
    ro.obs[0] = 0
    torch.testing.assert_close(bonus.errors(*bonus.inputs(ro, every)).view(8, 4), before)
    ro.obs[-1, :, -1] = 255 - ro.obs[-1, :, -1]
    after = bonus.errors(*bonus.inputs(ro, every)).view(8, 4)
    assert not torch.allclose(after[-1], before[-1])


def test_update_proportion_trains_on_a_share(tiny_cfg):
    cfg = tiny_cfg(update_proportion=0.25)
    bonus = make_bonus(cfg, num_actions=5, device=torch.device("cpu"))
    ro = _rollout()
    bonus.score(ro)
    seen = []
    original = bonus.inputs

    def spy(rollout, index):
        seen.append(len(index))
        return original(rollout, index)

    bonus.inputs = spy
    torch.manual_seed(0)
    for _ in range(20):
        bonus.update(ro, torch.arange(32))
    share = sum(seen) / (20 * 32)
    assert 0.15 < share < 0.35, share
