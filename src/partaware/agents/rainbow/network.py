"""The C51 Nature CNN of Dopamine's Rainbow: TensorFlow 'same' padding, 7,744 features, fc 512, A x K logits.

Dopamine's class is ``atari_lib.RainbowNetwork`` at D-2019 (``dopamine/discrete_domains/atari_lib.py:304-364``),
``legacy_networks.py:139-227`` at D-HEAD; the ``legacy_networks.py`` lines below are D-HEAD's.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

# TF 'same' padding as (left, right, top, bottom) for F.pad. TF makes the output ceil(in / stride) and pads a total
# of max((out - 1) * stride + kernel - in, 0), the odd pixel at the bottom/right:
# conv1 8x8/4 on 84: out 21, total 4 -> 2/2; conv2 4x4/2 on 21: out 11, total 3 -> 1/2; conv3 3x3/1 on 11: out 11,
# total 2 -> 1/1. Torch's padding='same' refuses stride > 1, and a symmetric padding=1 on conv2 would give 10x10
# (legacy_networks.py:163-189).
TF_SAME_PADS = ((2, 2, 2, 2), (1, 2, 1, 2), (1, 1, 1, 1))
RAINBOW_FEATURES = 64 * 11 * 11  # 7,744
HIDDEN = 512

# VarianceScaling(scale=1/sqrt(3), mode='fan_in', distribution='uniform') (legacy_networks.py:157-160) draws from
# U(+-sqrt(3 * scale / fan_in)) = U(+-3**0.25 / sqrt(fan_in)).
INIT_SCALE = 1.0 / math.sqrt(3.0)


def dopamine_init_bound(fan_in: int) -> float:
    """The half-width of Dopamine's uniform kernel initialiser for a layer with ``fan_in`` inputs."""
    return math.sqrt(3.0 * INIT_SCALE / fan_in)


def dopamine_init(layer: nn.Conv2d | nn.Linear) -> nn.Module:
    """Kernel U(+-3**0.25/sqrt(fan_in)) with fan_in = kh*kw*in_channels (conv) or in_features (dense), and a zero
    bias (the Keras default). Torch's weight layouts (out, in, kh, kw) and (out, in) give that fan_in as the
    product of every dimension but the first."""
    fan_in = math.prod(layer.weight.shape[1:])
    bound = dopamine_init_bound(fan_in)
    nn.init.uniform_(layer.weight, -bound, bound)
    nn.init.zeros_(layer.bias)
    return layer


class RainbowNetwork(nn.Module):
    """uint8 frames (B, 4, 84, 84) -> logits (B, num_actions, num_atoms) over the fixed support [-v_max, v_max].

    One stream: no dueling, no noisy layers (Dopamine's Rainbow explores epsilon-greedily).
    """

    def __init__(self, num_actions: int, num_atoms: int = 51, v_max: float = 10.0, in_channels: int = 4):
        super().__init__()
        self.num_actions = num_actions
        self.num_atoms = num_atoms
        self.v_max = v_max
        self.convs = nn.ModuleList(
            [
                dopamine_init(nn.Conv2d(in_channels, 32, 8, stride=4)),
                dopamine_init(nn.Conv2d(32, 64, 4, stride=2)),
                dopamine_init(nn.Conv2d(64, 64, 3, stride=1)),
            ]
        )
        # Dopamine flattens NHWC activations (H, W, C order); we flatten NCHW (C, H, W). The two orders differ by a
        # fixed permutation of the 7,744 inputs of the dense layer, and its init is i.i.d. over inputs, so the
        # function class and the initial distribution are the same. Only a weight copy from TF would need the
        # permutation.
        self.hidden = dopamine_init(nn.Linear(RAINBOW_FEATURES, HIDDEN))
        self.head = dopamine_init(nn.Linear(HIDDEN, num_actions * num_atoms))
        # The support is linspace(-v_max, v_max, K) (rainbow_agent.py:124 at D-2019): a buffer, so it follows
        # .to(device) and is saved with the weights.
        self.register_buffer("support", torch.linspace(-v_max, v_max, num_atoms, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.dtype != torch.uint8:
            raise TypeError(f"RainbowNetwork takes uint8 frames, got {obs.dtype} (it scales by 1/255 itself)")
        # float / 255 and nothing else (legacy_networks.py:216-217).
        x = obs.float() / 255.0
        for pads, conv in zip(TF_SAME_PADS, self.convs, strict=True):
            x = F.relu(conv(F.pad(x, pads)))
        x = F.relu(self.hidden(x.reshape(x.shape[0], -1)))
        logits = self.head(x).float()
        return logits.reshape(-1, self.num_actions, self.num_atoms)

    def q_values(self, logits: torch.Tensor) -> torch.Tensor:
        """(B, A, K) logits -> (B, A) expected returns: softmax over the atoms times the support
        (legacy_networks.py:224-226)."""
        return (torch.softmax(logits.float(), dim=-1) * self.support).sum(dim=-1)
