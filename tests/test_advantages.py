"""GAE against values computed by hand."""

import torch

from partaware.agents.ppo.advantages import gae


def test_gae_by_hand_episodic():
    # One env, three steps, the episode ends at step 1 (so s_2 starts a new episode).
    r = torch.tensor([[1.0], [2.0], [3.0]])
    v = torch.tensor([[0.5], [1.0], [1.5]])
    next_v = torch.tensor([2.0])
    d = torch.tensor([[0.0], [1.0], [0.0]])
    g, lam = 0.9, 0.8
    # deltas: t0 = 1 + .9*1.0 - .5 = 1.4 ; t1 = 2 + 0 - 1 = 1.0 ; t2 = 3 + .9*2 - 1.5 = 3.3
    # A2 = 3.3 ; A1 = 1.0 (no carry over the episode end) ; A0 = 1.4 + .72 * 1.0 = 2.12
    adv, ret = gae(r, v, next_v, d, g, lam)
    torch.testing.assert_close(adv, torch.tensor([[2.12], [1.0], [3.3]]))
    torch.testing.assert_close(ret, adv + v)


def test_gae_by_hand_non_episodic_ignores_dones():
    r = torch.tensor([[1.0], [2.0], [3.0]])
    v = torch.tensor([[0.5], [1.0], [1.5]])
    next_v = torch.tensor([2.0])
    g, lam = 0.9, 0.8
    # deltas: 1.4 ; 2 + .9*1.5 - 1 = 2.35 ; 3.3
    # A2 = 3.3 ; A1 = 2.35 + .72*3.3 = 4.726 ; A0 = 1.4 + .72*4.726 = 4.80272
    adv, _ = gae(r, v, next_v, None, g, lam)
    torch.testing.assert_close(adv, torch.tensor([[4.80272], [4.726], [3.3]]))


def test_gae_constant_value_lambda_one_is_discounted_return():
    # With V = 0 and lambda = 1, the advantage is the discounted return to the episode end (SB3 test).
    T, N, g = 6, 2, 0.5
    r = torch.ones(T, N)
    d = torch.zeros(T, N)
    d[2, 0] = 1.0
    adv, _ = gae(r, torch.zeros(T, N), torch.zeros(N), d, g, 1.0)
    expected0 = [1 + g + g * g, 1 + g, 1.0] + [sum(g**k for k in range(3 - i)) for i in range(3)]
    expected1 = [sum(g**k for k in range(T - i)) for i in range(T)]
    torch.testing.assert_close(adv[:, 0], torch.tensor(expected0))
    torch.testing.assert_close(adv[:, 1], torch.tensor(expected1))


def test_gae_batched_over_envs_matches_one_env_at_a_time():
    torch.manual_seed(0)
    T, N = 9, 5
    r, v, nv = torch.randn(T, N), torch.randn(T, N), torch.randn(N)
    d = (torch.rand(T, N) < 0.2).float()
    adv, _ = gae(r, v, nv, d, 0.99, 0.95)
    for n in range(N):
        one, _ = gae(r[:, n : n + 1], v[:, n : n + 1], nv[n : n + 1], d[:, n : n + 1], 0.99, 0.95)
        torch.testing.assert_close(adv[:, n : n + 1], one)
