"""Adam in TensorFlow 1's form, whose epsilon is Kingma and Ba's epsilon-hat, for agents ported from TF1.

TF1's ``AdamOptimizer`` (``tensorflow/python/training/adam.py``, its ``__init__`` docstring) steps

    lr_t  = lr * sqrt(1 - beta2**t) / (1 - beta1**t)
    theta = theta - lr_t * m_t / (sqrt(v_t) + eps_hat)

(the formulation just before section 2.1 of Kingma and Ba), while ``torch.optim.Adam`` steps
theta - lr / (1 - beta1**t) * m_t / (sqrt(v_t) / sqrt(1 - beta2**t) + eps). Multiplying through, the two are the
same step iff

    eps_torch(t) = eps_hat / sqrt(1 - beta2**t),

which changes with the step count t, so no constant torch epsilon reproduces TF. With Dopamine's Rainbow
(eps_hat 1.5e-4, beta2 0.999) it is 31.6x eps_hat at t = 1 (4.74e-3), 10x at t = 10, 1.26x at t = 1,000, 1.0034x
at t = 5,000 and 1.00002x at t = 10,000: a torch Adam with eps = 1.5e-4 takes slightly larger steps than TF's for its
first ~1,000 updates. t counts optimiser steps, which Rainbow takes once per 4 agent steps from agent step ~20,000,
so the gap is gone ~20,000 agent steps after learning starts. :class:`TFAdam` is the TF form itself, so it matches
at every step; t is kept in the state dict, so a resumed run continues the same sequence.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import torch


def torch_equivalent_eps(eps_hat: float, step: int, beta2: float = 0.999) -> float:
    """The epsilon a ``torch.optim.Adam`` step number ``step`` (from 1) would need to equal TF1's step with
    epsilon-hat ``eps_hat``: eps_hat / sqrt(1 - beta2**step). The gap it measures is what :class:`TFAdam` closes."""
    return eps_hat / math.sqrt(1.0 - beta2**step)


class TFAdam(torch.optim.Optimizer):
    """Adam with TF1's update. ``eps`` is TF's epsilon-hat (Dopamine's Rainbow: lr 6.25e-5, eps 1.5e-4; beta1 0.9
    and beta2 0.999 are TF1's defaults). ``state_dict``/``load_state_dict`` are torch's; each parameter's state
    holds ``step`` (an int), ``exp_avg`` (m) and ``exp_avg_sq`` (v), the names torch's Adam uses."""

    def __init__(
        self,
        params: Iterable[torch.Tensor] | Iterable[dict],
        lr: float,
        eps: float,
        betas: tuple[float, float] = (0.9, 0.999),
    ):
        if lr < 0 or eps < 0 or not all(0.0 <= beta < 1.0 for beta in betas):
            raise ValueError(f"TFAdam needs lr >= 0, eps >= 0 and betas in [0, 1), got {lr}, {eps}, {betas}")
        super().__init__(params, {"lr": lr, "eps": eps, "betas": tuple(betas)})

    @torch.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            # Parameters with the same step count share one bias correction, so each bucket is one set of
            # multi-tensor (foreach) kernels instead of seven small kernels per parameter on a GPU.
            buckets: dict[int, list[torch.Tensor]] = {}
            for param in group["params"]:
                if param.grad is None:
                    continue
                state = self.state[param]
                if not state:
                    state["step"] = 0
                    state["exp_avg"] = torch.zeros_like(param, memory_format=torch.preserve_format)
                    state["exp_avg_sq"] = torch.zeros_like(param, memory_format=torch.preserve_format)
                state["step"] += 1
                buckets.setdefault(state["step"], []).append(param)
            for t, params in buckets.items():
                grads = [param.grad for param in params]
                m = [self.state[param]["exp_avg"] for param in params]
                v = [self.state[param]["exp_avg_sq"] for param in params]
                torch._foreach_mul_(m, beta1)
                torch._foreach_add_(m, grads, alpha=1.0 - beta1)
                torch._foreach_mul_(v, beta2)
                torch._foreach_addcmul_(v, grads, grads, value=1.0 - beta2)
                denominator = torch._foreach_sqrt(v)
                torch._foreach_add_(denominator, group["eps"])
                # The bias corrections in float64 on the host; TF keeps its beta powers in the variable's dtype,
                # a difference of float32 rounding only.
                lr_t = group["lr"] * math.sqrt(1.0 - beta2**t) / (1.0 - beta1**t)
                torch._foreach_addcdiv_(params, m, denominator, value=-lr_t)
        return loss
