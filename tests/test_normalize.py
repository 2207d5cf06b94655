"""Running statistics against numpy."""

import numpy as np
import torch

from partaware.nets.normalize import IntrinsicRewardScaler, ObsNormalizer, RewardForwardFilter, RunningMeanStd


def test_running_mean_std_matches_numpy_over_merged_batches():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, (n, 3, 4)) for n in (1, 7, 100, 33)]
    rms = RunningMeanStd((3, 4), epsilon=1e-12)
    for b in batches:
        rms.update(torch.from_numpy(b))
    full = np.concatenate(batches)
    np.testing.assert_allclose(rms.mean.numpy(), full.mean(0), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rms.var.numpy(), full.var(0), rtol=1e-7)
    assert abs(rms.count.item() - len(full)) < 1e-6


def test_running_mean_std_chunked_uint8_equals_numpy():
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (5000, 1, 6, 6), dtype=np.uint8)
    rms = RunningMeanStd((1, 6, 6), epsilon=1e-12)
    rms.update(torch.from_numpy(frames), chunk=999)  # several chunks merged
    np.testing.assert_allclose(rms.mean.numpy(), frames.mean(0), rtol=1e-10)
    np.testing.assert_allclose(rms.var.numpy(), frames.astype(np.float64).var(0), rtol=1e-8)


def test_obs_normalizer_whitens_and_clips():
    rng = np.random.default_rng(2)
    x = torch.from_numpy(rng.normal(100, 10, (2000, 1, 5, 5)).astype(np.float32))
    norm = ObsNormalizer((1, 5, 5), clip=1.0)
    norm.update(x)
    y = norm.normalize(x)
    assert y.dtype == torch.float32
    assert y.max() <= 1.0 and y.min() >= -1.0
    unclipped = ObsNormalizer((1, 5, 5), clip=1e9)
    unclipped.update(x)
    z = unclipped.normalize(x).numpy()
    np.testing.assert_allclose(z.mean(0), 0, atol=1e-3)
    np.testing.assert_allclose(z.std(0), 1, atol=1e-3)


def test_reward_filter_runs_over_time_and_never_resets():
    f = RewardForwardFilter(gamma=0.5, num_envs=2)
    rewards = torch.tensor([[1.0, 0.0], [1.0, 2.0], [0.0, 0.0]])
    out = f.run(rewards)
    # Per env along time: env0: 1, 1.5, 0.75 ; env1: 0, 2, 1 (no mixing across envs).
    torch.testing.assert_close(out, torch.tensor([[1.0, 0.0], [1.5, 2.0], [0.75, 1.0]], dtype=torch.float64))
    # The next rollout continues from the carried state: there is no reset, not even at episode ends
    # (the filter is never told about them).
    out2 = f.run(torch.tensor([[0.0, 0.0]]))
    torch.testing.assert_close(out2, torch.tensor([[0.375, 0.5]], dtype=torch.float64))


def test_intrinsic_scaler_divides_by_std_of_filtered_returns():
    rng = np.random.default_rng(3)
    r = rng.exponential(1.0, (20, 3))
    scaler = IntrinsicRewardScaler(gamma=0.9, num_envs=3)
    scaled = scaler(torch.from_numpy(r))
    ret = np.zeros(3)
    rets = []
    for t in range(20):
        ret = ret * 0.9 + r[t]
        rets.append(ret.copy())
    rets = np.array(rets).reshape(-1)
    # The running std starts from count 1e-4 with var 1: merge exactly as RunningMeanStd does.
    n0, m0, v0 = 1e-4, 0.0, 1.0
    n1, m1, v1 = len(rets), rets.mean(), rets.var()
    tot = n0 + n1
    var = (v0 * n0 + v1 * n1 + (m1 - m0) ** 2 * n0 * n1 / tot) / tot
    np.testing.assert_allclose(scaled.numpy(), r / np.sqrt(var), rtol=1e-6)
