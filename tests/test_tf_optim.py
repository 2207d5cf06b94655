"""TFAdam takes TF1 AdamOptimizer's steps (epsilon-hat), and its state survives a state_dict round trip."""

from __future__ import annotations

import copy
import io
import math

import numpy as np
import pytest
import torch

from partaware.nets.tf_optim import TFAdam, torch_equivalent_eps

LR, EPS_HAT, BETAS = 0.01, 1e-3, (0.9, 0.999)
# Gradients of the size of eps_hat, so where epsilon sits changes the step visibly.
GRADS = np.random.default_rng(7).normal(0.0, 2e-3, size=(10, 5))
THETA0 = np.array([0.5, -1.0, 2.0, 0.0, 3.0])


def tf1_adam_reference(theta: np.ndarray, grads: np.ndarray) -> np.ndarray:
    """TF1 AdamOptimizer's docstring, in float64: lr_t = lr sqrt(1-b2^t)/(1-b1^t); theta -= lr_t m/(sqrt(v)+eps)."""
    beta1, beta2 = BETAS
    m, v, theta = np.zeros_like(theta), np.zeros_like(theta), theta.copy()
    for t, g in enumerate(grads, start=1):
        m = beta1 * m + (1 - beta1) * g
        v = beta2 * v + (1 - beta2) * g * g
        lr_t = LR * math.sqrt(1 - beta2**t) / (1 - beta1**t)
        theta = theta - lr_t * m / (np.sqrt(v) + EPS_HAT)
    return theta


def run(optimizer: torch.optim.Optimizer, param: torch.Tensor, grads: np.ndarray) -> None:
    for g in grads:
        param.grad = torch.as_tensor(g, dtype=param.dtype)
        optimizer.step()


def test_tfadam_matches_tf1_formula_for_ten_steps():
    param = torch.tensor(THETA0, dtype=torch.float64, requires_grad=True)
    run(TFAdam([param], lr=LR, eps=EPS_HAT, betas=BETAS), param, GRADS)
    expected = tf1_adam_reference(THETA0, GRADS)
    # Compare the displacement, not theta itself, so 1e-6 relative is about the update and not swamped by theta.
    np.testing.assert_allclose(param.detach().numpy() - THETA0, expected - THETA0, rtol=1e-6, atol=0)


def test_float32_params_match_to_float32_rounding():
    param = torch.tensor(THETA0, dtype=torch.float32, requires_grad=True)
    run(TFAdam([param], lr=LR, eps=EPS_HAT, betas=BETAS), param, GRADS)
    np.testing.assert_allclose(param.detach().numpy(), tf1_adam_reference(THETA0, GRADS), rtol=1e-6, atol=1e-7)


def test_torch_adam_with_constant_eps_differs_and_mapped_eps_matches():
    """The mapping of the module docstring: torch's Adam equals TF's only with eps_hat/sqrt(1-beta2^t) per step."""
    expected = tf1_adam_reference(THETA0, GRADS)
    plain = torch.tensor(THETA0, dtype=torch.float64, requires_grad=True)
    run(torch.optim.Adam([plain], lr=LR, eps=EPS_HAT, betas=BETAS), plain, GRADS)
    gap = np.abs(plain.detach().numpy() - expected).max() / np.abs(expected - THETA0).max()
    assert gap > 1e-2

    mapped = torch.tensor(THETA0, dtype=torch.float64, requires_grad=True)
    adam = torch.optim.Adam([mapped], lr=LR, eps=EPS_HAT, betas=BETAS, foreach=False)
    for t, g in enumerate(GRADS, start=1):
        adam.param_groups[0]["eps"] = torch_equivalent_eps(EPS_HAT, t, BETAS[1])
        mapped.grad = torch.as_tensor(g)
        adam.step()
    np.testing.assert_allclose(mapped.detach().numpy() - THETA0, expected - THETA0, rtol=1e-6, atol=0)


def test_equivalent_eps_values_for_dopamine_rainbow():
    """eps_hat 1.5e-4, beta2 0.999: 31.6x at step 1 (1/sqrt(0.001)), 10x at 10, within 0.34% at 5,000."""
    assert torch_equivalent_eps(1.5e-4, 1) == pytest.approx(1.5e-4 / math.sqrt(0.001))
    assert torch_equivalent_eps(1.5e-4, 1) / 1.5e-4 == pytest.approx(31.62, abs=0.01)
    assert torch_equivalent_eps(1.5e-4, 10) / 1.5e-4 == pytest.approx(10.0, rel=0.003)
    assert 1.0 < torch_equivalent_eps(1.5e-4, 5_000) / 1.5e-4 < 1.0034


def test_state_dict_round_trip_continues_identically():
    def fresh(theta: np.ndarray) -> tuple[torch.Tensor, TFAdam]:
        param = torch.tensor(theta, dtype=torch.float32, requires_grad=True)
        return param, TFAdam([param], lr=LR, eps=EPS_HAT, betas=BETAS)

    param, optimizer = fresh(THETA0)
    run(optimizer, param, GRADS[:5])
    buffer = io.BytesIO()
    torch.save({"param": param.detach().clone(), "optimizer": optimizer.state_dict()}, buffer)
    buffer.seek(0)
    saved = torch.load(buffer, weights_only=True)
    assert saved["optimizer"]["state"][0]["step"] == 5

    resumed, resumed_optimizer = fresh(saved["param"].numpy())
    resumed_optimizer.load_state_dict(copy.deepcopy(saved["optimizer"]))
    run(optimizer, param, GRADS[5:])
    run(resumed_optimizer, resumed, GRADS[5:])
    assert torch.equal(param, resumed)
    assert resumed_optimizer.state_dict()["state"][0]["step"] == 10


def test_parameters_without_gradient_are_left_alone():
    used = torch.ones(3, requires_grad=True)
    unused = torch.ones(3, requires_grad=True)
    optimizer = TFAdam([used, unused], lr=LR, eps=EPS_HAT)
    used.grad = torch.ones(3)
    optimizer.step()
    assert torch.equal(unused, torch.ones(3)) and unused not in optimizer.state
    assert not torch.equal(used, torch.ones(3))


def test_parameters_at_different_step_counts_each_get_their_own_bias_correction():
    """A parameter that joins late (no gradient at first) starts its own count: its first step is TF's step 1."""
    early = torch.tensor(THETA0, dtype=torch.float64, requires_grad=True)
    late = torch.tensor(THETA0, dtype=torch.float64, requires_grad=True)
    optimizer = TFAdam([early, late], lr=LR, eps=EPS_HAT, betas=BETAS)
    for step, g in enumerate(GRADS):
        early.grad = torch.as_tensor(g)
        late.grad = torch.as_tensor(g) if step >= 4 else None
        optimizer.step()
    np.testing.assert_allclose(early.detach().numpy() - THETA0, tf1_adam_reference(THETA0, GRADS) - THETA0, rtol=1e-6)
    np.testing.assert_allclose(
        late.detach().numpy() - THETA0, tf1_adam_reference(THETA0, GRADS[4:]) - THETA0, rtol=1e-6
    )
    assert optimizer.state[late]["step"] == 6
