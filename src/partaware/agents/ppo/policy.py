"""The policy network of reference RND: a shared trunk, an actor branch and two value heads."""

from __future__ import annotations

import torch
from torch import nn

from ...nets.layers import POLICY_FEATURES, as_conv_input, layer_init, nature_convs
from ...nets.precision import compute_region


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
