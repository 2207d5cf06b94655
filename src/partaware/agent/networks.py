"""The policy network of reference RND (two value heads) and shared init helpers."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

from .precision import compute_region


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


class PolicyNet(nn.Module):
    """Reference RND's policy (policies/cnn_policy_param_matched.py, ``apply_policy``, lines 91-125).

    conv 32 8x8/4, 64 4x4/2, 64 4x4/1 (ReLU) -> fc 256 -> fc 448 (ReLU), shared. Then two residual
    branches of the same 448-d X, each ``X + relu(fc448(X))`` with init scale 0.1 (lines 116-117): the
    actor's, under the policy logits (0.01), and the critic's, under both value heads (0.01 each, the
    same features). Orthogonal init with gain sqrt(2) elsewhere, zero biases.

    Input: uint8 frames (B, 4, 84, 84), scaled by 1/255 inside (the policy sees unnormalised pixels,
    only RND whitens its input).
    """

    def __init__(self, num_actions: int, in_channels: int = 4):
        super().__init__()
        self.trunk = nn.Sequential(
            nature_convs(in_channels, last_kernel=4),
            layer_init(nn.Linear(POLICY_FEATURES, 256)),
            nn.ReLU(),
            layer_init(nn.Linear(256, 448)),
            nn.ReLU(),
        )
        self.actor_branch = nn.Sequential(layer_init(nn.Linear(448, 448), gain=0.1), nn.ReLU())
        self.critic_branch = nn.Sequential(layer_init(nn.Linear(448, 448), gain=0.1), nn.ReLU())
        self.actor = layer_init(nn.Linear(448, num_actions), gain=0.01)
        self.critic_ext = layer_init(nn.Linear(448, 1), gain=0.01)
        self.critic_int = layer_init(nn.Linear(448, 1), gain=0.01)
        self.channels_last = False
        #: compute precision of the trunk and branches (agent.precision); the three heads stay float32
        self.precision = "fp32"

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """obs (B,4,84,84) uint8 -> (logits (B,A), v_ext (B,), v_int (B,)), float32."""
        with compute_region(self, obs):
            hidden = self.trunk(as_conv_input(obs, self.channels_last, 1.0 / 255.0))
            actor = hidden + self.actor_branch(hidden)  # residual, reference RND line 117
            critic = hidden + self.critic_branch(hidden)  # residual, line 116
        # The heads in float32: bf16 values would round every advantage's baseline to 8 bits of mantissa.
        actor, critic = actor.float(), critic.float()
        return self.actor(actor), self.critic_ext(critic).squeeze(-1), self.critic_int(critic).squeeze(-1)
