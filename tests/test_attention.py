"""Tests for the attention inverse-dynamics model and the discrete code (Eq. 8-13)."""

from __future__ import annotations

import math

import pytest
import torch

from partaware.bonus.attention import (
    IDM_INPUTS,
    AttentionIDM,
    code_change_fraction,
    soft_code,
    top_n_code,
)


def _obs(model: AttentionIDM, batch: int, gen: torch.Generator) -> torch.Tensor:
    return torch.randint(0, 256, (batch, *model.input_shape), dtype=torch.uint8, generator=gen)


# --------------------------------------------------------------------------- model shapes


@pytest.mark.parametrize("input_kind", IDM_INPUTS)
@pytest.mark.parametrize("num_actions", [2, 5, 18])
def test_output_shapes(input_kind: str, num_actions: int) -> None:
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    model = AttentionIDM(num_actions, input_kind, channels=32)
    assert model.map_size == (7, 7) and model.num_cells == 49
    assert model.input_shape == {"rgb160": (3, 160, 160), "gray84": (1, 84, 84)}[input_kind]
    B = 3
    x0, x1 = _obs(model, B, gen), _obs(model, B, gen)
    out = model(x0, x1)
    assert set(out) == {"f_t", "f_next", "e", "m", "alpha", "logits"}
    assert out["f_t"].shape == out["f_next"].shape == (B, 32, 7, 7)
    assert out["e"].shape == (B, num_actions, 7, 7)
    assert out["m"].shape == out["alpha"].shape == (B, 7, 7)
    assert out["logits"].shape == (B, num_actions)
    assert model.encode(x0).shape == (B, 32, 7, 7)
    assert model.attention_map(x1).shape == (B, 7, 7)
    # attention_map is the m of the next state in forward
    torch.testing.assert_close(model.attention_map(x1), out["m"])
    assert len(model.cell_receptive_fields) == 7


def test_unknown_input_kind_and_bad_shape() -> None:
    with pytest.raises(ValueError, match="input_kind"):
        AttentionIDM(5, "rgb84")
    model = AttentionIDM(5, "gray84")
    with pytest.raises(ValueError, match="shape"):
        model.encode(torch.zeros(2, 3, 160, 160, dtype=torch.uint8))


@pytest.mark.parametrize("input_kind", IDM_INPUTS)
def test_alpha_normalised_and_logits_are_weighted_sum(input_kind: str) -> None:
    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(1)
    model = AttentionIDM(6, input_kind, channels=16)
    out = model(_obs(model, 4, gen), _obs(model, 4, gen))
    alpha = out["alpha"]
    torch.testing.assert_close(alpha.sum(dim=(1, 2)), torch.ones(4))
    assert (alpha >= 0).all()
    # Eq. 11: softmax of m over the 49 cells
    torch.testing.assert_close(alpha, torch.softmax(out["m"].reshape(4, -1), 1).reshape(4, 7, 7))
    # Eq. 12: logits_a = sum_ij alpha_ij e_{a,ij}
    expected = torch.einsum("bij,baij->ba", alpha, out["e"])
    torch.testing.assert_close(out["logits"], expected)


def test_receptive_fields_match_geometry() -> None:
    # gray84: strides 4*2*1 = 8, receptive field 8 + 3*4 + 2*8 = 36 pixels
    assert AttentionIDM(3, "gray84").cell_receptive_fields == tuple((8 * j, 8 * j + 35) for j in range(7))
    # rgb160: strides 4*2*2*1 = 16, field 68, shifted by the padding of the first two layers
    assert AttentionIDM(3, "rgb160").cell_receptive_fields == tuple((16 * j - 6, 16 * j + 61) for j in range(7))


# --------------------------------------------------------------------------- the code z (Eq. 13)


@pytest.mark.parametrize("n", [1, 3, 5, 20])
def test_top_n_code_distinct_values_gives_exactly_n(n: int) -> None:
    torch.manual_seed(n)
    m = torch.randn(16, 7, 7)
    z = top_n_code(m, n)
    assert z.shape == m.shape and z.dtype == torch.float32
    assert set(z.unique().tolist()) <= {0.0, 1.0}
    assert (z.sum(dim=(1, 2)) == n).all()
    # the ones are the n largest cells of each map
    flat = m.reshape(16, -1)
    idx = flat.topk(n, dim=1).indices
    expected = torch.zeros_like(flat).scatter_(1, idx, 1.0)
    torch.testing.assert_close(z.reshape(16, -1), expected)


def test_top_n_code_accepts_flat_maps() -> None:
    m = torch.randn(4, 49)
    torch.testing.assert_close(top_n_code(m, 7), top_n_code(m.reshape(4, 7, 7), 7).reshape(4, 49))


def test_top_n_code_ties_follow_eq13() -> None:
    m = torch.zeros(3, 7, 7)
    m[0, 0, 0] = m[0, 3, 3] = m[0, 6, 6] = 5.0  # three equal top values, n = 1 -> 3 ones
    m[1] = 2.0  # constant map -> every cell equals the n-th largest -> all ones
    m[2] = torch.arange(49.0).reshape(7, 7)  # distinct, for contrast
    z = top_n_code(m, 1)
    assert z[0].sum() == 3 and z[0, 0, 0] == z[0, 3, 3] == z[0, 6, 6] == 1
    assert z[1].sum() == 49
    assert z[2].sum() == 1 and z[2, 6, 6] == 1
    # ties below the n-th value are not promoted
    m2 = torch.zeros(1, 49)
    m2[0, :3] = torch.tensor([3.0, 2.0, 1.0])
    assert top_n_code(m2, 2).sum() == 2


@pytest.mark.parametrize("n", [0, -1, 50])
def test_top_n_code_invalid_n(n: int) -> None:
    with pytest.raises(ValueError, match="n"):
        top_n_code(torch.randn(2, 7, 7), n)


def test_soft_code_and_code_change_fraction() -> None:
    m = torch.randn(5, 7, 7)
    alpha = soft_code(m)
    assert alpha.shape == m.shape
    torch.testing.assert_close(alpha.sum(dim=(1, 2)), torch.ones(5))
    z = top_n_code(m, 5)
    assert code_change_fraction(z, z) == 0.0
    z2 = z.clone()
    z2[0, 0, 0] = 1 - z2[0, 0, 0]
    z2[1, 2, 3] = 1 - z2[1, 2, 3]
    assert math.isclose(code_change_fraction(z, z2), 2 / z.numel())
    assert code_change_fraction(z, 1 - z) == 1.0
    with pytest.raises(ValueError):
        code_change_fraction(z, z[:2])


# --------------------------------------------------------------------------- loss, gradients, mask


def test_loss_backpropagates_into_all_parts() -> None:
    torch.manual_seed(2)
    gen = torch.Generator().manual_seed(2)
    model = AttentionIDM(4, "gray84", channels=16)
    x0, x1 = _obs(model, 8, gen), _obs(model, 8, gen)
    loss, acc = model.loss(x0, x1, torch.randint(0, 4, (8,), generator=gen))
    assert loss.dim() == 0 and acc.dim() == 0 and 0.0 <= acc.item() <= 1.0
    loss.backward()
    for name, part in (("encoder", model.encoder), ("classifier", model.classifier), ("attention", model.attention)):
        grads = [p.grad for p in part.parameters()]
        assert all(g is not None for g in grads), name
        assert any(g.abs().sum() > 0 for g in grads), name


def test_mask_selects_samples_and_handles_all_false() -> None:
    torch.manual_seed(3)
    gen = torch.Generator().manual_seed(3)
    model = AttentionIDM(5, "gray84", channels=16)
    x0, x1 = _obs(model, 6, gen), _obs(model, 6, gen)
    a = torch.randint(0, 5, (6,), generator=gen)
    mask = torch.tensor([True, False, True, True, False, False])
    loss_m, acc_m = model.loss(x0, x1, a, mask)
    loss_s, acc_s = model.loss(x0[mask], x1[mask], a[mask])
    torch.testing.assert_close(loss_m, loss_s)
    torch.testing.assert_close(acc_m, acc_s)
    loss_all, _ = model.loss(x0, x1, a, torch.ones(6, dtype=torch.bool))
    torch.testing.assert_close(loss_all, model.loss(x0, x1, a)[0])

    # all-False mask: loss 0 with a grad path (zero gradients), accuracy NaN
    model.zero_grad()
    loss_0, acc_0 = model.loss(x0, x1, a, torch.zeros(6, dtype=torch.bool))
    assert loss_0.item() == 0.0 and loss_0.requires_grad
    assert math.isnan(acc_0.item())
    loss_0.backward()
    assert all(p.grad is not None and p.grad.abs().sum() == 0 for p in model.parameters())


# --------------------------------------------------------------------------- learning on synthetic frames

_MOVES = torch.tensor([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])  # stay, up, down, left, right


class _SpriteWorld:
    """Textured static background, one controllable sprite, two distractors moving at random.

    The sprite (brightest object) moves by `step` pixels according to the action; the distractors
    (same size, dimmer, grey) make the same kind of moves, independent of the action.
    """

    def __init__(self, input_kind: str, seed: int) -> None:
        self.gen = torch.Generator().manual_seed(seed)
        if input_kind == "gray84":
            self.size, chans, self.k, self.step = 84, 1, 3, 4
            self.sprite_col, self.distractor_col = (255,), (170,)
        else:
            self.size, chans, self.k, self.step = 160, 3, 6, 8
            self.sprite_col, self.distractor_col = (255, 255, 60), (170, 170, 170)
        self.background = torch.randint(0, 101, (chans, self.size, self.size), dtype=torch.uint8, generator=self.gen)

    def _positions(self, batch: int, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        lo, hi = self.step, self.size - self.k - self.step  # keep every move inside the frame
        p0 = torch.randint(lo, hi + 1, (batch, 2), generator=self.gen)
        return p0, p0 + _MOVES[actions] * self.step

    def _draw(self, frames: torch.Tensor, pos: torch.Tensor, colour: tuple[int, ...]) -> None:
        B, k = frames.shape[0], self.k
        r = torch.arange(k)
        ys = (pos[:, 0, None] + r)[:, :, None].expand(B, k, k)
        xs = (pos[:, 1, None] + r)[:, None, :].expand(B, k, k)
        b = torch.arange(B)[:, None, None].expand(B, k, k)
        for c, v in enumerate(colour):
            frames[b, c, ys, xs] = v

    def sample(self, batch: int) -> tuple[torch.Tensor, ...]:
        """-> obs_t, obs_next (uint8), actions (B,), sprite top-left at t+1 (B, 2), distractor top-lefts (D, B, 2)."""
        actions = torch.randint(0, 5, (batch,), generator=self.gen)
        s0, s1 = self._positions(batch, actions)
        f0 = self.background.expand(batch, -1, -1, -1).clone()
        f1 = f0.clone()
        distractors = []
        for _ in range(2):
            d0, d1 = self._positions(batch, torch.randint(0, 5, (batch,), generator=self.gen))
            self._draw(f0, d0, self.distractor_col)
            self._draw(f1, d1, self.distractor_col)
            distractors.append(d1)
        self._draw(f0, s0, self.sprite_col)
        self._draw(f1, s1, self.sprite_col)
        return f0, f1, actions, s1, torch.stack(distractors)


def _attention_stats(model: AttentionIDM, world: _SpriteWorld, batch: int) -> dict[str, float]:
    with torch.no_grad():
        f0, f1, a, sprite, distractors = world.sample(batch)
        out = model(f0, f1)
    am = out["m"].reshape(batch, -1).argmax(1)
    cell = torch.stack([am // 7, am % 7], dim=1)  # (B, 2) argmax (row, col) of m_{t+1}

    def grid_cell(top_left: torch.Tensor) -> torch.Tensor:  # uniform 7x7 grid: 84 px -> 12 px cells
        return (top_left + world.k // 2) * 7 // world.size

    def near(top_left: torch.Tensor) -> torch.Tensor:
        return ((cell - grid_cell(top_left)).abs() <= 1).all(dim=1)

    rf = torch.tensor(model.cell_receptive_fields)  # (7, 2) inclusive pixel intervals
    in_rf = ((rf[cell, 0] <= sprite) & (rf[cell, 1] >= sprite + world.k - 1)).all(dim=1)
    near_sprite = near(sprite)
    near_distractor = torch.stack([near(d) for d in distractors]).any(0)
    return {
        "accuracy": (out["logits"].argmax(1) == a).float().mean().item(),
        "exact_grid_cell": (cell == grid_cell(sprite)).all(dim=1).float().mean().item(),
        "within_one_cell": near_sprite.float().mean().item(),
        "sprite_in_receptive_field": in_rf.float().mean().item(),
        "distractor_not_sprite": (near_distractor & ~near_sprite).float().mean().item(),
        "alpha_max": out["alpha"].reshape(batch, -1).max(1).values.mean().item(),
    }


@pytest.mark.slow
@pytest.mark.parametrize(("input_kind", "steps", "batch"), [("gray84", 300, 64), ("rgb160", 300, 32)])
def test_idm_learns_and_attends_to_controllable_sprite(input_kind: str, steps: int, batch: int) -> None:
    torch.manual_seed(0)
    world = _SpriteWorld(input_kind, seed=0)
    held_out = _SpriteWorld(input_kind, seed=0)
    held_out.gen.manual_seed(1234)  # same background ("game"), fresh transitions
    model = AttentionIDM(5, input_kind)
    before = _attention_stats(model, held_out, 500)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    for _ in range(steps):
        f0, f1, a, _, _ = world.sample(batch)
        loss, _ = model.loss(f0, f1, a)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = _attention_stats(model, held_out, 1000)
    print(f"{input_kind} before: {before}\n{input_kind} after {steps} steps: {after}")

    # untrained: chance accuracy and attention not on the sprite (so the checks below mean something)
    assert before["accuracy"] < 0.3 and before["within_one_cell"] < 0.5
    # trained: inverse dynamics solved (chance 0.2) despite distractors making the same moves.
    # Measured over seeds 0-4: gray84 accuracy 0.95-0.98, rgb160 0.97-0.99 at these step counts
    # (rgb160 at 200 steps still took off late on some seeds: 0.67 / 0.86).
    assert after["accuracy"] > 0.9
    # attention argmax of m_{t+1} sits on the sprite, not on the distractors. The exact uniform-grid
    # cell (pixel // 12 for 84 px) is NOT asserted: the 7x7 cells have overlapping receptive fields
    # (36 px at stride 8 for gray84) that do not tile the frame into 12 px blocks, and the loss does
    # not prefer the centred cell over a neighbour that also sees the sprite. Measured: exact cell
    # 0.21-0.27 (chance ~0.02), within one cell 0.92-0.99, sprite inside the argmax cell's field 0.975-0.99.
    assert after["sprite_in_receptive_field"] > 0.9
    assert after["within_one_cell"] > 0.85
    assert after["distractor_not_sprite"] < 0.1
