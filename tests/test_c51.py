"""The C51 loss pieces against Dopamine's worked case and hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from partaware.agents.rainbow.c51 import (
    cross_entropy,
    importance_weights,
    priorities,
    project_distribution,
    target_distribution,
)

SUPPORT = torch.linspace(-10.0, 10.0, 51)  # dz = 0.4, atom i at -10 + 0.4 i
SUPPORT64 = torch.linspace(-10.0, 10.0, 51, dtype=torch.float64)  # float32 atoms are not evenly spaced to 1e-12
NEG = -1e4  # a logit whose softmax is exactly 0 in float32


def delta_logits(*atoms_and_masses: tuple[int, float]) -> torch.Tensor:
    """Logits (51,) whose softmax puts the given masses on the given atoms and 0 elsewhere."""
    logits = torch.full((51,), NEG)
    for atom, mass in atoms_and_masses:
        logits[atom] = math.log(mass)
    return logits


def test_projection_equals_dopamine_docstring_case():
    """rainbow_agent.py project_distribution docstring (D-2019 :329-480): the expected result, exactly."""
    supports = torch.tensor([[0.0, 2, 4, 6, 8], [1, 3, 4, 5, 6]])
    weights = torch.tensor([[0.1, 0.6, 0.1, 0.1, 0.1], [0.1, 0.2, 0.5, 0.1, 0.1]])
    projected = project_distribution(supports, weights, torch.tensor([4.0, 5, 6, 7, 8]))
    expected = torch.tensor([[0.8, 0.0, 0.1, 0.0, 0.1], [0.8, 0.1, 0.1, 0.0, 0.0]])
    torch.testing.assert_close(projected, expected, atol=1e-7, rtol=0)


def neighbour_split_reference(supports: np.ndarray, weights: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Eq. 7 the other common way, one atom at a time: b = (clip(z) - v_min) / dz, floor/ceil neighbours share p."""
    delta = target[1] - target[0]
    out = np.zeros((supports.shape[0], target.shape[0]))
    for row in range(supports.shape[0]):
        for z, p in zip(supports[row], weights[row], strict=True):
            # Clipped again after the division: 20 / 0.4 in floating point can land a hair past atom 50.
            b = min((np.clip(z, target[0], target[-1]) - target[0]) / delta, target.shape[0] - 1)
            low, high = int(np.floor(b)), int(np.ceil(b))
            if low == high:
                out[row, low] += p
            else:
                out[row, low] += p * (high - b)
                out[row, high] += p * (b - low)
    return out


def test_projection_matches_a_neighbour_split_reference_and_keeps_mass():
    rng = np.random.default_rng(3)
    supports = rng.uniform(-16.0, 16.0, size=(32, 51))
    weights = rng.dirichlet(np.ones(51), size=32)
    projected = project_distribution(torch.tensor(supports, dtype=torch.float64), torch.tensor(weights), SUPPORT64)
    np.testing.assert_allclose(
        projected.numpy(), neighbour_split_reference(supports, weights, SUPPORT64.numpy()), atol=1e-12
    )
    np.testing.assert_allclose(projected.sum(dim=1).numpy(), 1.0, atol=1e-12)


def test_terminal_row_puts_the_reward_between_two_atoms():
    """r = 0.3, terminal: 0.3 is 0.75 of the way from atom 25 (0.0) to atom 26 (0.4): 0.25 / 0.75."""
    target_logits = torch.randn(1, 4, 51)
    target = target_distribution(target_logits, torch.tensor([0.3]), torch.tensor([1.0]), 0.99**3, SUPPORT)
    expected = torch.zeros(1, 51)
    expected[0, 25], expected[0, 26] = 0.25, 0.75
    # float32 atoms (0.4 is not exact in binary) leave ~1e-6.
    torch.testing.assert_close(target, expected, atol=1e-5, rtol=0)


def test_past_v_max_all_mass_on_the_last_atom():
    target_logits = torch.randn(2, 4, 51)
    rewards, terminals = torch.tensor([12.0, 5.0]), torch.tensor([1.0, 0.0])
    # Row 1: 5 + z >= 10 for every z >= 5 (atoms 38..50), so a next distribution on atoms >= 38 all lands on 50.
    target_logits[1] = NEG
    target_logits[1, :, 38:] = 0.0
    target = target_distribution(target_logits, rewards, terminals, 1.0, SUPPORT)
    expected = torch.zeros(2, 51)
    expected[:, 50] = 1.0
    torch.testing.assert_close(target, expected, atol=1e-6, rtol=0)


def test_bootstrap_uses_the_target_nets_argmax_q_and_gamma_n():
    """Action 0: 0.6 on atom 20 (-2) and 0.4 on atom 50 (10), q = 2.8; action 1: all on atom 30 (2), q = 2.
    The bootstrap action is 0 (highest expected value, not highest probability); r = 1, gamma_n = 0.5 moves
    atom 20 to 1 + 0.5 * -2 = 0 (atom 25) and atom 50 to 1 + 5 = 6 (atom 40)."""
    target_logits = torch.stack([delta_logits((20, 0.6), (50, 0.4)), delta_logits((30, 1.0))])[None]
    target = target_distribution(target_logits, torch.tensor([1.0]), torch.tensor([0.0]), 0.5, SUPPORT)
    expected = torch.zeros(1, 51)
    expected[0, 25], expected[0, 40] = 0.6, 0.4
    torch.testing.assert_close(target, expected, atol=1e-6, rtol=0)
    # The same with terminal = 1: gamma_n * (1 - terminal) = 0, all mass at r = 1 (atom 27.5 -> 27/28 halves).
    terminal = target_distribution(target_logits, torch.tensor([1.0]), torch.tensor([1.0]), 0.5, SUPPORT)
    assert terminal[0, 27].item() == pytest.approx(0.5, abs=1e-5) == terminal[0, 28].item()


def test_target_carries_no_gradient():
    target_logits = torch.randn(3, 4, 51, requires_grad=True)
    target = target_distribution(target_logits, torch.zeros(3), torch.zeros(3), 0.99**3, SUPPORT)
    assert not target.requires_grad


def test_cross_entropy_per_sample_on_the_taken_action():
    online = torch.zeros(2, 3, 51, requires_grad=False)
    online[0, 2] = delta_logits((10, 0.5), (11, 0.25), (12, 0.25))
    online[1, 0] = delta_logits((10, 0.5), (11, 0.5))
    target = torch.zeros(2, 51)
    target[0, 10] = 1.0  # -log 0.5
    target[1, 10], target[1, 11] = 0.5, 0.5  # -(0.5 log 0.5 + 0.5 log 0.5)
    online.requires_grad_(True)
    ce = cross_entropy(online, torch.tensor([2, 0]), target)
    torch.testing.assert_close(ce, torch.tensor([math.log(2), math.log(2)]), atol=1e-6, rtol=0)
    ce.sum().backward()
    # Only the taken actions' logits get a gradient.
    assert torch.count_nonzero(online.grad[0, :2]) == 0 and torch.count_nonzero(online.grad[0, 2]) > 0


def test_importance_weights_are_inverse_sqrt_over_the_batch_max():
    p = torch.tensor([1.0, 0.25, 0.04], dtype=torch.float64)  # 1/sqrt: 1, 2, 5; max 5
    torch.testing.assert_close(importance_weights(p), torch.tensor([0.2, 0.4, 1.0], dtype=torch.float64))
    # The replay hands back numpy float64: the same.
    torch.testing.assert_close(importance_weights(p.numpy()), torch.tensor([0.2, 0.4, 1.0], dtype=torch.float64))
    # The 1e-10 matters for tiny priorities: 1/sqrt(2e-10) and 1/sqrt(5e-10), ratio sqrt(2/5).
    tiny = importance_weights(torch.tensor([1e-10, 4e-10], dtype=torch.float64))
    torch.testing.assert_close(tiny, torch.tensor([1.0, math.sqrt(0.4)], dtype=torch.float64))
    # Raw stored priorities: scaling them all (dividing by the total) does not change the weights.
    q = torch.tensor([3.0, 0.7, 1.9, 0.05], dtype=torch.float64)
    formula = (1 / np.sqrt(q.numpy() + 1e-10)) / (1 / np.sqrt(q.numpy() + 1e-10)).max()
    np.testing.assert_allclose(importance_weights(q).numpy(), formula, rtol=1e-12)
    np.testing.assert_allclose(importance_weights(q / q.sum()).numpy(), np.sqrt(q.min().item() / q.numpy()), rtol=1e-6)


def test_priorities_are_sqrt_of_ce_plus_1e_10():
    ce = torch.tensor([0.0, 1.0, 4.0, 0.09], dtype=torch.float64, requires_grad=True)
    written = priorities(ce)
    torch.testing.assert_close(
        written,
        torch.tensor([1e-5, math.sqrt(1 + 1e-10), math.sqrt(4 + 1e-10), math.sqrt(0.09 + 1e-10)], dtype=torch.float64),
    )
    assert not written.requires_grad
