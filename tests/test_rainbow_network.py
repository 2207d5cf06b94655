"""The Rainbow network: TF 'same' padding shapes, 7,744 features, Dopamine's init, uint8 / 255 input, q values."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from partaware.agents.rainbow.network import RAINBOW_FEATURES, TF_SAME_PADS, RainbowNetwork

NUM_ACTIONS = 6


@pytest.fixture(scope="module")
def net() -> RainbowNetwork:
    torch.manual_seed(0)
    return RainbowNetwork(NUM_ACTIONS)


def frames(batch: int = 2, high: int = 256, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randint(0, high, (batch, 4, 84, 84), dtype=torch.uint8, generator=generator)


def tf_same_pads(size: int, kernel: int, stride: int) -> tuple[int, int]:
    """TF's rule: output ceil(size / stride), total pad max((out - 1) * stride + kernel - size, 0), odd pixel last."""
    out = -(-size // stride)
    total = max((out - 1) * stride + kernel - size, 0)
    return total // 2, total - total // 2


def test_pads_are_tf_same_and_give_21_11_11(net):
    sizes = []
    hooks = [conv.register_forward_hook(lambda _m, _i, out: sizes.append(tuple(out.shape[1:]))) for conv in net.convs]
    logits = net(frames())
    for hook in hooks:
        hook.remove()
    assert sizes == [(32, 21, 21), (64, 11, 11), (64, 11, 11)]
    assert RAINBOW_FEATURES == 7_744 == net.hidden.in_features
    assert TF_SAME_PADS == ((2, 2, 2, 2), (1, 2, 1, 2), (1, 1, 1, 1))
    for (size, kernel, stride), pads in zip([(84, 8, 4), (21, 4, 2), (11, 3, 1)], TF_SAME_PADS, strict=True):
        assert pads == tf_same_pads(size, kernel, stride) * 2
    assert logits.shape == (2, NUM_ACTIONS, 51) and logits.dtype == torch.float32
    assert net.head.out_features == NUM_ACTIONS * 51 and net.hidden.out_features == 512


def test_dopamine_init_bounds_and_zero_biases(net):
    # 3**0.25 / sqrt(fan_in), fan_in = kh * kw * in_channels or in_features, computed by hand.
    root = 3**0.25  # 1.31607...
    expected = {
        "convs.0": root / 16.0,  # 8*8*4 = 256
        "convs.1": root / math.sqrt(512),  # 4*4*32
        "convs.2": root / 24.0,  # 3*3*64 = 576
        "hidden": root / 88.0,  # 7,744 = 88**2
        "head": root / math.sqrt(512),
    }
    layers = dict(net.named_modules())
    for name, bound in expected.items():
        weight = layers[name].weight.detach()
        assert weight.abs().max() <= bound
        # A uniform over the whole interval: its extremes near the bound and its std at bound / sqrt(3).
        assert weight.abs().max() > 0.98 * bound
        assert weight.std().item() == pytest.approx(bound / math.sqrt(3), rel=0.05)
        assert torch.count_nonzero(layers[name].bias) == 0
    # Keras VarianceScaling(scale=1/sqrt(3), fan_in, uniform) draws U(+-sqrt(3 * scale / fan_in)): the same bound.
    assert expected["convs.0"] == pytest.approx(math.sqrt(3 / math.sqrt(3) / 256)) == pytest.approx(0.0822546, rel=1e-6)


def test_input_is_scaled_by_1_over_255_and_nothing_else(net):
    """An independent forward pass: zero-pad each input by TF's rule into a bigger tensor, no F.pad."""
    obs = frames(batch=1)
    x = obs.float() / 255.0
    for conv, (size, kernel, stride) in zip(net.convs, [(84, 8, 4), (21, 4, 2), (11, 3, 1)], strict=True):
        before, after = tf_same_pads(size, kernel, stride)
        padded = torch.zeros(x.shape[0], x.shape[1], size + before + after, size + before + after, dtype=x.dtype)
        padded[:, :, before : before + size, before : before + size] = x
        x = F.relu(F.conv2d(padded, conv.weight, conv.bias, stride=stride))
    x = F.relu(F.linear(x.flatten(1), net.hidden.weight, net.hidden.bias))
    expected = F.linear(x, net.head.weight, net.head.bias).reshape(-1, NUM_ACTIONS, 51)
    torch.testing.assert_close(net(obs), expected)
    # Twice the pixel values give twice the logits (a ReLU net with zero biases): a linear scaling, no offset.
    torch.testing.assert_close(net(frames(batch=1, high=128) * 2), 2 * net(frames(batch=1, high=128)))
    # Black frames give zero logits (zero biases, no mean subtraction): q = the mean of the support = 0.
    zeros = net(torch.zeros(1, 4, 84, 84, dtype=torch.uint8))
    assert torch.count_nonzero(zeros) == 0


def test_float_input_is_refused(net):
    with pytest.raises(TypeError, match="uint8"):
        net(frames().float())


def test_support_and_q_values(net):
    assert net.support.shape == (51,)
    torch.testing.assert_close(net.support[[0, 25, 26, 50]], torch.tensor([-10.0, 0.0, 0.4, 10.0]))
    assert "support" in net.state_dict()
    logits = torch.full((1, 3, 51), -1e4)
    logits[0, 0, 50] = 0.0  # all mass on +10
    logits[0, 1] = 0.0  # uniform: mean of a symmetric support
    logits[0, 2, [20, 30]] = torch.log(torch.tensor([0.25, 0.75]))  # 0.25 * -2 + 0.75 * 2
    torch.testing.assert_close(net.q_values(logits), torch.tensor([[10.0, 0.0, 1.0]]), atol=1e-5, rtol=0)


def test_nchw_flatten_is_a_permutation_of_dopamine_hwc(net):
    """The comment in network.py: an HWC flatten with the dense weights' columns permuted is the same function."""
    features = torch.randn(2, 64, 11, 11)
    nchw = features.flatten(1)
    hwc = features.permute(0, 2, 3, 1).flatten(1)
    # Column of the NCHW weight for (c, h, w) sits at HWC position (h, w, c).
    order = torch.arange(RAINBOW_FEATURES).reshape(64, 11, 11).permute(1, 2, 0).flatten()
    weight = net.hidden.weight.detach()
    torch.testing.assert_close(hwc @ weight[:, order].T, nchw @ weight.T)


def test_channels_last_gives_the_same_logits(net):
    obs = frames()
    expected = net(obs)
    other = RainbowNetwork(NUM_ACTIONS).to(memory_format=torch.channels_last)
    other.load_state_dict(net.state_dict())
    torch.testing.assert_close(other(obs.contiguous(memory_format=torch.channels_last)), expected)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu(net):
    obs = frames()
    gpu = RainbowNetwork(NUM_ACTIONS).cuda()
    gpu.load_state_dict(net.state_dict())
    torch.testing.assert_close(gpu(obs.cuda()).cpu(), net(obs), rtol=1e-3, atol=1e-4)
    assert gpu.support.is_cuda
