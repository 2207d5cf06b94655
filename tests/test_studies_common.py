"""The studies' shared room: the one IDM training loop (guarded against non-finite steps), the rows picked
by name, the sizes fitted to the seeds and transitions, and the "within one cell of the agent" test."""

from __future__ import annotations

import pytest
import torch

from partaware.errors import ConfigError, NonFiniteError
from partaware.studies import novelty, stability
from partaware.studies.common.idm import IDMLearner, near_agent, new_idm, train_idm
from partaware.studies.common.params import StudyParams, check_source, fit_settings
from partaware.studies.common.variants import pick_variants


def _batch(n: int = 8) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (2, n, 1, 84, 84), generator=gen, dtype=torch.uint8)
    return frames[0], frames[1], torch.randint(0, 5, (n,), generator=gen)


def test_a_non_finite_idm_step_is_refused_before_it_is_applied():
    learner = IDMLearner(new_idm(5, "gray84", "fp32", seed=1), lr=1e-3)
    loss, acc = learner.step(*_batch())
    assert loss > 0 and 0 <= acc <= 1
    before = {k: v.clone() for k, v in learner.idm.state_dict().items()}
    with torch.no_grad():  # a diverged IDM: its outputs, so its loss and gradients, are NaN
        next(learner.idm.parameters()).fill_(float("nan"))
    poisoned = {k: v.clone() for k, v in learner.idm.state_dict().items()}
    with pytest.raises(NonFiniteError, match="idm_loss"):
        learner.step(*_batch())
    for key, value in learner.idm.state_dict().items():  # no Adam update was applied to any weight
        torch.testing.assert_close(value, poisoned[key], equal_nan=True)
    assert set(before) == set(poisoned)


def test_the_training_loop_records_every_nth_step_and_learns_from_a_fixed_seed():
    def run() -> list[dict[str, float]]:
        learner = IDMLearner(new_idm(5, "gray84", "fp32", seed=3), lr=1e-3)
        batch = _batch(16)
        return train_idm(learner, lambda: batch, steps=6, record_every=3)

    curve = run()
    assert [c["step"] for c in curve] == [3, 6] and curve[1]["loss"] < curve[0]["loss"]
    assert run() == curve  # the same seed, the same numbers


def test_within_one_cell_of_the_agent():
    true = torch.tensor([24, 24, 24, 0, 6])  # cell 24 is the middle of the 7x7 grid; 6 is row 0, col 6
    cell = torch.tensor([16, 32, 26, 8, 13])  # diagonal neighbours, two columns away, (1, 1), (1, 6)
    assert near_agent(cell, true).tolist() == [True, True, False, True, True]
    assert not near_agent(torch.tensor([7]), torch.tensor([6])).item()  # row 1 col 0 vs row 0 col 6: no wrap


def test_rows_are_picked_by_name_and_an_unknown_one_is_one_line():
    assert pick_variants(novelty.VARIANTS, None) == novelty.VARIANTS
    picked = pick_variants(stability.VARIANTS, ["oracle", "rnd", "oracle"])
    assert [v.name for v in picked] == ["oracle", "rnd"] and picked[0].oracle
    with pytest.raises(ConfigError, match="'icm'.*choose from"):
        pick_variants(stability.VARIANTS, ["icm"])


def test_sizes_fit_the_seeds_and_the_transitions():
    fitted = fit_settings(novelty.QUICK, first_seed=5, num_seeds=3, idm_steps=7, predictor_steps=None)
    assert fitted.seeds == (5, 6, 7) and fitted.idm_steps == 7
    assert fitted.predictor_steps == novelty.QUICK.predictor_steps  # None: not overridden
    assert fit_settings(stability.QUICK, 1).seeds == stability.QUICK.seeds  # as many seeds as the settings have
    small = fit_settings(novelty.QUICK, 1, transitions=600)  # 500 held out per side cannot come from 600
    assert small.held_out == 60 and small.transitions == 600


def test_study_parameters_are_checked():
    with pytest.raises(ConfigError, match="source"):
        StudyParams(source="atar")
    with pytest.raises(ConfigError, match="Pong"):
        check_source("atari", "Pong")  # no RAM address of the agent's position is known for it
    check_source("maze", "anything")  # the maze source takes no game
    assert StudyParams().game_label == "SpriteMaze (10x10)" and StudyParams(source="atari").game_label == "Seaquest"
