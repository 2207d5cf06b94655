"""Attention inverse-dynamics model (IDM) and the discrete code z (paper Section IV-B, Eq. 8-13).

The IDM predicts the action a_t from two consecutive observations (o_t, o_{t+1}). Its attention
map m_{t+1} over the h x w = 7 x 7 cells of the encoder's feature map says which part of the
frame the prediction relies on; the top-n cells of m form the binary code z (Eq. 13) that is fed
to RND next to the frame.

Shapes used below: B = batch, C = encoder channels, A = number of actions, 7 x 7 = map size.

Interpretation choices (the paper gives no layer sizes; see docs/protocol.md):
- every encoder conv, the last one included, is followed by a ReLU, so f >= 0;
- h_cls and h_a are stacks of 1x1 convs (256-256-A and 64-1) with ReLUs between them and no
  activation on the output;
- ``top_n_code`` follows Eq. 13 literally: ties at the n-th value all get a 1.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..nets.layers import as_conv_input
from ..nets.precision import compute_region

IDM_INPUTS = ("rgb160", "gray84")
#: side of the attention map m (and of the code z) over the frame: 7 x 7 cells
MAP_SIDE = 7
#: side of the gray frame RND sees, in pixels (each code cell covers 12 x 12 of them)
FRAME_PX = 84

_INPUT_SHAPES: dict[str, tuple[int, int, int]] = {
    "rgb160": (3, 160, 160),
    "gray84": (1, 84, 84),
}


def _encoder(input_kind: str, channels: int) -> nn.Sequential:
    """h_e (Eq. 8): uint8 frames -> feature map of shape (B, channels, 7, 7)."""
    if input_kind == "rgb160":
        # 160 -> 40 -> 20 -> 9 -> 7
        layers = [
            nn.Conv2d(3, 32, kernel_size=8, stride=4, padding=2),
            nn.Conv2d(32, 64, kernel_size=4, stride=2, padding=1),
            nn.Conv2d(64, 64, kernel_size=3, stride=2),
            nn.Conv2d(64, channels, kernel_size=3, stride=1),
        ]
    else:
        # 84 -> 20 -> 9 -> 7
        layers = [
            nn.Conv2d(1, 32, kernel_size=8, stride=4),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.Conv2d(64, channels, kernel_size=3, stride=1),
        ]
    mods: list[nn.Module] = []
    for conv in layers:
        mods += [conv, nn.ReLU()]
    return nn.Sequential(*mods)


def _receptive_fields(convs: list[nn.Conv2d], n_out: int) -> tuple[tuple[int, int], ...]:
    """Inclusive pixel interval [first, last] that each output cell sees along one axis.

    Intervals can reach outside the image where a layer pads. They overlap heavily (e.g. gray84:
    cell j sees pixels [8j, 8j + 35]), so they do NOT tile the frame into equal blocks.
    """
    first, size, jump = 0, 1, 1
    for conv in convs:
        first -= conv.padding[0] * jump
        size += (conv.kernel_size[0] - 1) * jump
        jump *= conv.stride[0]
    return tuple((first + j * jump, first + j * jump + size - 1) for j in range(n_out))


class AttentionIDM(nn.Module):
    """Attention inverse-dynamics model: h_e (Eq. 8), h_cls (Eq. 9), h_a (Eq. 10-12).

    ``cell_receptive_fields[j]`` is the inclusive pixel interval seen by map row/column j.

    Args:
        num_actions: size A of the discrete action space.
        input_kind: ``"rgb160"`` (uint8 (B, 3, 160, 160)) or ``"gray84"`` (uint8 (B, 1, 84, 84)).
        channels: C, the number of channels of the encoder's feature map f.
    """

    def __init__(self, num_actions: int, input_kind: str = "rgb160", channels: int = 64) -> None:
        super().__init__()
        if input_kind not in IDM_INPUTS:
            raise ValueError(f"unknown IDM input_kind {input_kind!r}; expected one of {IDM_INPUTS}")
        if num_actions < 1:
            raise ValueError(f"num_actions must be >= 1, got {num_actions}")
        self.num_actions = num_actions
        self.input_kind = input_kind
        self.channels = channels
        self.input_shape: tuple[int, int, int] = _INPUT_SHAPES[input_kind]
        self.map_size: tuple[int, int] = (MAP_SIDE, MAP_SIDE)
        self.num_cells: int = MAP_SIDE * MAP_SIDE
        self.channels_last = False  # set by networks.use_channels_last: NHWC convs are faster on CPU
        #: compute precision of h_e and h_cls (agent.precision); h_a, hence m, alpha and z, stays float32
        self.precision = "fp32"

        # Eq. 8: f_t = h_e(s_t), a (C, 7, 7) convolutional feature map.
        self.encoder = _encoder(input_kind, channels)
        # Pixels seen by map row/column j (same along both axes); for interpreting m and z.
        self.cell_receptive_fields = _receptive_fields(
            [mod for mod in self.encoder if isinstance(mod, nn.Conv2d)], self.map_size[0]
        )
        # Eq. 9: e_{t+1} = h_cls([f_{t+1}, f_{t+1} - f_t]), one action score vector per cell.
        self.classifier = nn.Sequential(
            nn.Conv2d(2 * channels, 256, kernel_size=1),
            nn.ReLU(),
            nn.Conv2d(256, 256, kernel_size=1),
            nn.ReLU(),
            nn.Conv2d(256, num_actions, kernel_size=1),
        )
        # Eq. 10: m_{t+1} = h_a(f_{t+1}), one attention score per cell.
        self.attention = nn.Sequential(
            nn.Conv2d(channels, 64, kernel_size=1),
            nn.ReLU(),
            nn.Conv2d(64, 1, kernel_size=1),
        )
        for mod in self.modules():
            if isinstance(mod, nn.Conv2d):
                nn.init.orthogonal_(mod.weight, gain=math.sqrt(2.0))
                nn.init.zeros_(mod.bias)

    def _check_obs(self, x: torch.Tensor) -> None:
        if tuple(x.shape[1:]) != self.input_shape or x.dim() != 4:
            raise ValueError(
                f"{self.input_kind} IDM expects observations of shape (B, {', '.join(map(str, self.input_shape))}),"
                f" got {tuple(x.shape)}"
            )

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Eq. 8. x: uint8 (or float in [0, 255]) (B, *input_shape) -> f: float (B, C, 7, 7)."""
        self._check_obs(x)
        with compute_region(self, x):
            f = self.encoder(as_conv_input(x, self.channels_last, 1.0 / 255.0))
        return f.float()

    def attention_logits(self, f: torch.Tensor) -> torch.Tensor:
        """Eq. 10. f: (B, C, 7, 7) -> m: (B, 7, 7) (the unnormalised attention map), float32 in every
        precision: the top-n of Eq. 13 is taken over m, and bf16's 8-bit mantissa would make ties common."""
        with torch.autocast(f.device.type, enabled=False):
            return self.attention(f.float()).squeeze(1)

    def forward(self, obs_t: torch.Tensor, obs_next: torch.Tensor) -> dict[str, torch.Tensor]:
        """Run the full IDM on a batch of transitions.

        Args:
            obs_t, obs_next: observations o_t and o_{t+1}, each (B, *input_shape).

        Returns:
            dict with "f_t", "f_next" (B, C, 7, 7); "e" (B, A, 7, 7); "m", "alpha" (B, 7, 7);
            "logits" (B, A) (pre-softmax; the cross-entropy applies the softmax of Eq. 12).
        """
        f_t = self.encode(obs_t)
        f_next = self.encode(obs_next)
        # Eq. 9: per-cell action scores from the next features and the feature difference.
        with compute_region(self, f_next):
            e = self.classifier(torch.cat([f_next, f_next - f_t], dim=1))
        e = e.float()
        # Eq. 10-11: attention map of s_{t+1} and its softmax over all h*w cells.
        m = self.attention_logits(f_next)
        alpha = soft_code(m)
        # Eq. 12: attention-weighted sum of the per-cell scores, sum_ij alpha_ij * e_ij.
        logits = (e * alpha.unsqueeze(1)).sum(dim=(2, 3))
        return {"f_t": f_t, "f_next": f_next, "e": e, "m": m, "alpha": alpha, "logits": logits}

    def attention_map(self, obs: torch.Tensor) -> torch.Tensor:
        """m for single states (encoder + attention net only). obs: (B, *input_shape) -> (B, 7, 7)."""
        return self.attention_logits(self.encode(obs))

    def loss(
        self,
        obs_t: torch.Tensor,
        obs_next: torch.Tensor,
        actions: torch.Tensor,
        mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Inverse-dynamics cross-entropy L_inv and accuracy over the samples selected by mask.

        Args:
            obs_t, obs_next: (B, *input_shape).
            actions: int (B,) actions a_t taken between o_t and o_{t+1}.
            mask: optional bool (B,); only samples where it is True count (e.g. to drop transitions
                that cross an episode boundary). None means all samples.

        Returns:
            (loss, accuracy): scalar tensors. loss is the mean cross-entropy over the selected
            samples (with a grad path); accuracy is the detached fraction of them whose argmax
            logit equals the action. If mask selects no sample, loss is 0 (still connected to the
            graph, so ``backward`` works and gives zero gradients) and accuracy is NaN.
        """
        logits = self(obs_t, obs_next)["logits"]
        actions = actions.long().reshape(-1)
        if actions.shape[0] != logits.shape[0]:
            raise ValueError(f"actions has {actions.shape[0]} entries for a batch of {logits.shape[0]}")
        ce = F.cross_entropy(logits, actions, reduction="none")
        correct = (logits.detach().argmax(dim=1) == actions).float()
        if mask is None:
            return ce.mean(), correct.mean()
        mask = mask.reshape(-1).to(device=ce.device, dtype=torch.bool)
        if mask.shape[0] != ce.shape[0]:
            raise ValueError(f"mask has {mask.shape[0]} entries for a batch of {ce.shape[0]}")
        weight = mask.float()
        count = weight.sum()
        loss = (ce * weight).sum() / count.clamp(min=1.0)
        accuracy = (correct * weight).sum() / count if count > 0 else torch.full((), float("nan"), device=ce.device)
        return loss, accuracy


def top_n_code(m: torch.Tensor, n: int) -> torch.Tensor:
    """Binary code z of Eq. 13: z_ij = 1 where m_ij >= m_n (the n-th largest value of m), else 0.

    Args:
        m: attention maps, (B, h, w) or (B, cells); every dimension after the first is a cell.
        n: number of cells to keep, 1 <= n <= cells.

    Returns:
        float32 tensor of m's shape with values in {0, 1}, computed per sample.

    Ties follow Eq. 13 literally: every cell whose value equals the n-th largest one gets a 1, so a
    sample can have MORE than n ones (e.g. a constant map gives all ones). With distinct values
    (the normal case for a float network output) there are exactly n ones.
    """
    if m.dim() < 2:
        raise ValueError(f"top_n_code expects a batched map (B, h, w) or (B, cells), got shape {tuple(m.shape)}")
    flat = m.reshape(m.shape[0], -1)
    cells = flat.shape[1]
    if not 1 <= n <= cells:
        raise ValueError(f"top_n_code needs 1 <= n <= number of cells ({cells}), got n={n}")
    m_n = torch.topk(flat, n, dim=1).values[:, -1:]  # (B, 1): the n-th largest value per sample
    return (flat >= m_n).to(torch.float32).reshape(m.shape)


def soft_code(m: torch.Tensor) -> torch.Tensor:
    """alpha of Eq. 11: softmax of m over its cells, per sample. (B, h, w) or (B, cells) -> same shape."""
    flat = m.reshape(m.shape[0], -1)
    return torch.softmax(flat, dim=1).reshape(m.shape)


def code_change_fraction(old: torch.Tensor, new: torch.Tensor) -> float:
    """Fraction of entries that differ between two binary codes of the same shape (0.0 = identical)."""
    if old.shape != new.shape:
        raise ValueError(f"codes have different shapes: {tuple(old.shape)} vs {tuple(new.shape)}")
    if old.numel() == 0:
        return 0.0
    return (old.detach() != new.detach()).sum().item() / old.numel()


def code_cell(position: torch.Tensor) -> torch.Tensor:
    """(B, 2) agent centres (y, x) in 84x84 frame pixels -> (B,) flat index of the 7x7 code cell
    holding each point."""
    rc = (position.clamp(0, FRAME_PX - 1e-3) * MAP_SIDE / FRAME_PX).long()
    return rc[:, 0] * MAP_SIDE + rc[:, 1]


def oracle_code(position: torch.Tensor) -> torch.Tensor:
    """The upper-bound control: the code z (n=1) of an IDM whose attention were perfect, a single 1 at
    the cell of the agent's true position. (B, 2) frame pixels -> (B, 1, 7, 7) float, on their device."""
    z = torch.zeros(position.shape[0], MAP_SIDE * MAP_SIDE, device=position.device)
    z[torch.arange(position.shape[0], device=position.device), code_cell(position)] = 1.0
    return z.view(-1, 1, MAP_SIDE, MAP_SIDE)
