"""Layer helpers every net shares: PPO/RND initialisation, the Nature convs, conv input layout, pass sizes."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn


def layer_init(layer: nn.Module, gain: float = math.sqrt(2), bias: float = 0.0) -> nn.Module:
    """Orthogonal weights and constant bias, the PPO/RND convention."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.constant_(layer.bias, bias)
    return layer


def nature_convs(
    in_channels: int, activation: Callable[[], nn.Module] = nn.ReLU, last_kernel: int = 3
) -> nn.Sequential:
    """conv 32 8x8/4, conv 64 4x4/2, conv 64 ``last_kernel``/1 on 84x84, flattened: 64x7x7 = 3,136 features
    with the 3x3 last conv of RND's target and predictor, 64x6x6 = 2,304 with the 4x4 one of reference
    RND's policy (cnn_policy_param_matched.py:102-104)."""
    return nn.Sequential(
        layer_init(nn.Conv2d(in_channels, 32, 8, stride=4)),
        activation(),
        layer_init(nn.Conv2d(32, 64, 4, stride=2)),
        activation(),
        layer_init(nn.Conv2d(64, 64, last_kernel, stride=1)),
        activation(),
        nn.Flatten(),
    )


NATURE_FEATURES = 64 * 7 * 7
POLICY_FEATURES = 64 * 6 * 6


def as_conv_input(x: torch.Tensor, channels_last: bool, scale: float | None = None) -> torch.Tensor:
    """A (B,C,H,W) input as float32 in the memory format its convolutions run fastest in, times
    ``scale`` if given. The layout change happens before the float conversion, so a uint8 frame is
    reordered at one byte per element and then converted in place of a second float copy."""
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    x = x.float()  # keeps the memory format
    return x.mul_(scale) if scale is not None else x


def pass_size(device: torch.device, cpu: int, gpu: int) -> int:
    """Samples per forward (and backward) pass for ``device``. On a CPU, passes of 64-256 samples keep
    activations in cache and under glibc's 32 MB mmap threshold, so buffers are reused instead of being
    mapped (and page-faulted) afresh each pass: measured here 1.2x (PPO) to 1.7x (IDM inference) the
    samples/s of 1,024-2,048 sample passes. A GPU wants large passes to fill the device."""
    return gpu if torch.device(device).type == "cuda" else cpu


def use_channels_last(module: nn.Module, enabled: bool) -> nn.Module:
    """Switch a module's conv weights (and its ``channels_last`` input flag, if any) to NHWC."""
    if enabled:
        module.to(memory_format=torch.channels_last)
    for sub in module.modules():
        if hasattr(sub, "channels_last"):
            sub.channels_last = enabled
    return module
