"""One optimiser step that never applies a non-finite update: the loss and the gradients are checked before
the step, so a NaN step is never applied and the last good checkpoint keeps good weights."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

from ..errors import NonFiniteError


def guarded_step(
    optimizer: torch.optim.Optimizer,
    params: Iterable[nn.Parameter],
    terms: dict[str, torch.Tensor],
    max_grad_norm: float = 0.0,
) -> torch.Tensor:
    """Check that the loss terms and the gradient norm are finite, clip the gradients to ``max_grad_norm``
    if it is > 0, then step. Returns the gradient norm before clipping.

    Raises :class:`NonFiniteError` naming the first non-finite quantity *before* the step, so the
    parameters (and the optimiser's moments) stay as they were.
    """
    params = [p for p in params if p.grad is not None]
    norm = nn.utils.get_total_norm([p.grad for p in params])
    for key, value in {**terms, "grad_norm": norm}.items():
        if not bool(torch.isfinite(value).all()):
            raise NonFiniteError(f"{key} is {float(value.detach().float().mean())}")
    if max_grad_norm > 0:
        nn.utils.clip_grads_with_norm_(params, max_grad_norm, norm)
    optimizer.step()
    return norm
