"""PPO: a minibatch step accumulated over chunks is the one-pass step."""

import copy

import torch

from partaware.agents.ppo.learner import ppo_step
from partaware.agents.ppo.trainer import Trainer


def test_chunked_ppo_step_equals_one_pass(tiny_cfg, fake_env_cls):
    cfg = tiny_cfg(num_envs=4, num_steps=32, num_minibatches=1)
    tr = Trainer(cfg, env=fake_env_cls(cfg.num_envs))
    tr.collect_rollout()
    tr.rollout.int_rewards.copy_(torch.rand_like(tr.rollout.int_rewards))
    batch = tr.compute_batch()
    results = []
    for chunk in (128, 50):
        policy = copy.deepcopy(tr.policy)
        opt = torch.optim.Adam(policy.parameters(), lr=1e-3, eps=1e-5)
        terms = ppo_step(policy, opt, batch, cfg, chunk=chunk)
        results.append((terms, list(policy.parameters())))
    (t1, p1), (t2, p2) = results
    for key in t1:
        torch.testing.assert_close(t1[key], t2[key], rtol=1e-5, atol=1e-6)
    for a, b in zip(p1, p2):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    assert any(not torch.equal(a, b) for a, b in zip(p1, tr.policy.parameters()))  # it did step
