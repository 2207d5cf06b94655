"""Mixed precision: bfloat16 autocast for the convolutions and linear layers of every net,
float32 for everything that is kept or accumulated.

What runs in bf16 (``--precision bf16``): the bodies of the policy, of RND's target and predictor, of
the IDM and of ICM's nets, under ``torch.autocast`` on the device they run on. What stays float32, by
construction and not by autocast's op lists:

- the master weights and the optimisers' moments (autocast never changes a parameter's dtype);
- every net's output: each forward casts what it returns to float32, so the losses, the RND error
  ``(predictor - target)^2`` (Eq. 14), GAE, the return filter and the normalisers' statistics are
  float32 arithmetic;
- the last layer of the policy's heads (logits, both values) and the IDM's attention head (m, Eq. 10),
  which run in float32 on the bf16 body's features: a bf16 m would round the 49 scores to 8 bits of
  mantissa and make ties in the top-n code (Eq. 13) common, and bf16 values would put a rounding error
  of ~0.4% into every advantage.

What was measured rather than assumed is in the docs/performance.md (Mixed precision).
"""

from __future__ import annotations

import contextlib
import functools
import sys
from pathlib import Path

import torch
from torch import nn

PRECISIONS = ("fp32", "bf16", "auto")

#: CPU features with which oneDNN runs bf16 matrix products natively (else it emulates them, slower)
_NATIVE_CPU_FLAGS = ("amx_bf16", "avx512_bf16")


@functools.cache
def _cpu_flags() -> frozenset[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:  # not Linux: no way to tell here
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def native_bf16(device: torch.device | str) -> tuple[bool, str]:
    """Whether ``device`` computes bf16 matrix products natively, and a line that says why."""
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return False, "no CUDA device"
        major, minor = torch.cuda.get_device_capability(device)
        name = torch.cuda.get_device_name(device)
        if major >= 8:
            return True, f"{name} (compute capability {major}.{minor}) has bf16 tensor cores"
        return False, f"{name} (compute capability {major}.{minor}) has no bf16 tensor cores (needs 8.0+)"
    if device.type != "cpu":
        return False, f"bf16 autocast is not supported here on {device.type}"
    found = [flag for flag in _NATIVE_CPU_FLAGS if flag in _cpu_flags()]
    if found:
        return True, f"this CPU has {' and '.join(found)}"
    return False, "this CPU has neither amx_bf16 nor avx512_bf16: bf16 would be emulated, and slower than fp32"


def resolve_precision(name: str, device: torch.device | str, warn: bool = True) -> str:
    """``fp32`` or ``bf16`` for the requested ``name``: ``auto`` is bf16 where the hardware does it natively,
    fp32 elsewhere. An explicit ``bf16`` is honoured everywhere (the numbers are the same, emulated or
    not), with a warning where it is emulated."""
    if name not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {name!r}")
    if name == "fp32":
        return "fp32"
    native, why = native_bf16(device)
    if name == "auto":
        return "bf16" if native else "fp32"
    if not native and warn:
        print(f"partaware: warning: --precision bf16: {why}", file=sys.stderr)
    return "bf16"


def use_precision(module: nn.Module, precision: str) -> nn.Module:
    """Set the compute precision of every net in ``module`` that supports one (has a ``precision``
    attribute, as the networks of this package do). ``precision`` is ``fp32`` or ``bf16`` (resolved)."""
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"use_precision takes a resolved precision (fp32 or bf16), got {precision!r}")
    for sub in module.modules():
        if hasattr(sub, "precision"):
            sub.precision = precision
    return module


def compute_region(module: nn.Module, x: torch.Tensor) -> contextlib.AbstractContextManager:
    """The autocast region a net's body runs in for input ``x``: bf16 autocast on ``x``'s device where
    ``module.precision`` is ``bf16``, nothing otherwise."""
    if getattr(module, "precision", "fp32") == "bf16":
        return torch.autocast(x.device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()
