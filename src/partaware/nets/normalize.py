"""Running statistics kept as tensors, so checkpoints load with ``torch.load(weights_only=True)``.

- :class:`RunningMeanStd`: parallel-merge (Chan et al.) mean/variance over batches, float64.
- :class:`RewardForwardFilter`: the discounted intrinsic return, run over the TIME axis and never
  reset at episode ends (an early CleanRL RND script ran it over the envs axis).
- :class:`ObsNormalizer`: per-pixel whitening of RND inputs, clipped to [-clip, clip] (Section V-E).
"""

from __future__ import annotations

import torch


class RunningMeanStd:
    """Mean and (population) variance of everything passed to :meth:`update`, over axis 0.

    Starts with ``count = epsilon`` like the reference RND code so the first merge is well defined.
    """

    def __init__(self, shape: tuple[int, ...] = (), epsilon: float = 1e-4, device: str | torch.device = "cpu"):
        self.mean = torch.zeros(shape, dtype=torch.float64, device=device)
        self.var = torch.ones(shape, dtype=torch.float64, device=device)
        self.count = torch.tensor(epsilon, dtype=torch.float64, device=device)

    @torch.no_grad()
    def update(self, x: torch.Tensor, chunk: int = 2048) -> None:
        """x: (B, *shape), any dtype. Moments are exact: uint8 frames take an integer-exact float32 path,
        anything else float64, ``chunk`` rows at a time and merged (no huge float64 copy of a rollout)."""
        if x.dtype == torch.uint8:
            self._update_uint8(x)
            return
        for part in x.split(chunk):
            part = part.to(device=self.mean.device, dtype=torch.float64)
            self.update_from_moments(part.mean(0), part.var(0, unbiased=False), part.shape[0])

    def _update_uint8(self, x: torch.Tensor) -> None:
        # Sums of 256 values <= 255 and of their squares (<= 256 * 255^2 < 2^24) are integers that
        # float32 represents exactly, so this is exact, and ~15x faster than converting to float64.
        flat = x.reshape(x.shape[0], -1).to(self.mean.device)
        total = torch.zeros(flat.shape[1], dtype=torch.float64, device=flat.device)
        squares = torch.zeros_like(total)
        for part in flat.split(256):
            f = part.float()
            total += f.sum(0).double()
            squares += f.square_().sum(0).double()
        n = x.shape[0]
        mean = total / n
        var = (squares / n - mean.square()).clamp_min_(0.0)
        self.update_from_moments(mean.view(self.mean.shape), var.view(self.mean.shape), n)

    @torch.no_grad()
    def update_from_moments(self, batch_mean: torch.Tensor, batch_var: torch.Tensor, batch_count: int) -> None:
        delta = batch_mean - self.mean
        total = self.count + batch_count
        new_mean = self.mean + delta * (batch_count / total)
        m2 = self.var * self.count + batch_var * batch_count + delta.square() * (self.count * batch_count / total)
        self.mean, self.var, self.count = new_mean, m2 / total, total

    @property
    def std(self) -> torch.Tensor:
        return self.var.sqrt()

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"mean": self.mean.clone(), "var": self.var.clone(), "count": self.count.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        dev = self.mean.device
        self.mean, self.var, self.count = (state[k].to(dev, torch.float64) for k in ("mean", "var", "count"))


class RewardForwardFilter:
    """``R_t = gamma * R_{t-1} + r_t`` per env, carried across rollouts and across episode ends.

    The intrinsic reward is divided by the running std of these returns (reference RND); the filter
    sees one time step per call, so the statistic is over time, not over environments.
    """

    def __init__(self, gamma: float, num_envs: int, device: str | torch.device = "cpu"):
        self.gamma = gamma
        self.returns = torch.zeros(num_envs, dtype=torch.float64, device=device)

    @torch.no_grad()
    def step(self, rewards: torch.Tensor) -> torch.Tensor:
        """rewards: (N,) one step for each env. Returns the filtered returns (N,)."""
        self.returns = self.returns * self.gamma + rewards.to(self.returns)
        return self.returns

    def run(self, rewards: torch.Tensor) -> torch.Tensor:
        """rewards: (T, N) a rollout. Returns the (T, N) filtered returns, updating the carried state."""
        return torch.stack([self.step(r).clone() for r in rewards])

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"returns": self.returns.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.returns = state["returns"].to(self.returns.device, torch.float64)


class IntrinsicRewardScaler:
    """Divides intrinsic rewards by the running std of their time-filtered discounted return."""

    def __init__(self, gamma: float, num_envs: int, device: str | torch.device = "cpu"):
        self.filter = RewardForwardFilter(gamma, num_envs, device)
        self.rms = RunningMeanStd((), device=device)

    @torch.no_grad()
    def __call__(self, rewards: torch.Tensor) -> torch.Tensor:
        """rewards: (T, N) raw bonus of one rollout -> (T, N) scaled (mean not subtracted)."""
        returns = self.filter.run(rewards)
        self.rms.update(returns.reshape(-1))
        return rewards / self.rms.std.to(rewards.dtype).clamp_min(1e-8)

    def state_dict(self) -> dict[str, dict[str, torch.Tensor]]:
        return {"filter": self.filter.state_dict(), "rms": self.rms.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.filter.load_state_dict(state["filter"])
        self.rms.load_state_dict(state["rms"])


class ObsNormalizer:
    """Per-pixel running mean/std of (C, H, W) float inputs; ``normalize`` whitens and clips.

    The statistics live on the compute device as float32 copies refreshed after each update, so the
    hot path does no host/device traffic and no float64 arithmetic.
    """

    def __init__(self, shape: tuple[int, ...], clip: float = 5.0, device: str | torch.device = "cpu"):
        self.rms = RunningMeanStd(shape, device=device)
        self.clip = clip
        self._refresh()

    def _refresh(self) -> None:
        self._mean32 = self.rms.mean.float()
        self._inv_std32 = 1.0 / (self.rms.var.float().sqrt() + 1e-8)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """x: (B, C, H, W), any dtype (uint8 frames are fine)."""
        self.rms.update(x)
        self._refresh()

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, C, H, W) -> float32 whitened and clipped to [-clip, clip]."""
        return ((x.float() - self._mean32) * self._inv_std32).clamp_(-self.clip, self.clip)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.rms.state_dict()

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.rms.load_state_dict(state)
        self._refresh()
