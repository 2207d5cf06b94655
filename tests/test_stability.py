"""The stability experiment: its widening stream, its drift and stability measures by hand and against
controls that must give exactly zero, the IDM views against the bonuses' own inputs, tiny runs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from partaware.bonus.attention import AttentionIDM
from partaware.bonus.registry import make_bonus
from partaware.cli import main
from partaware.config import TrainConfig, resolve
from partaware.nets.layers import use_channels_last
from partaware.studies.common.data import collect_maze, split_by_position
from partaware.studies.stability import (
    VARIANTS,
    Settings,
    StabilityParams,
    bonus_change,
    frontier,
    idm_views,
    input_drift,
    rank_correlation,
    run_seed,
    run_stability,
)

TINY = Settings(
    transitions=600,
    held_out=60,
    steps=6,
    idm_batch=16,
    predictor_batch=16,
    evals=3,
    step_probe=16,
    idm_pretrain_steps=2,
    seeds=(1,),
)
CFG = resolve(TrainConfig(game="SpriteMaze", idm_input="gray84", progress=False, device="cpu"))


@pytest.fixture(scope="module")
def maze():
    data, num_actions = collect_maze(seed=1, num=TINY.transitions, idm_input="gray84", num_envs=8)
    return data, num_actions


def _split(maze):
    data, _ = maze
    return split_by_position(data, 42.0, TINY.held_out, seed=1)


def test_the_stream_widens_monotonically_from_the_familiar_region_to_the_whole_space():
    us = np.linspace(0, 1, 101)
    edges = [frontier(u, 42.0, 78.0) for u in us]
    assert edges[0] == 42.0 and edges[-1] == 78.0
    assert all(b >= a for a, b in zip(edges, edges[1:])) and edges[50] == pytest.approx(60.0)
    assert frontier(-0.5, 42.0, 78.0) == 42.0 and frontier(2.0, 42.0, 78.0) == 78.0


def test_drift_and_bonus_measures_by_hand():
    z_old = torch.zeros(2, 1, 7, 7)
    z_old[0, 0, 0, 0] = z_old[1, 0, 3, 3] = 1
    z_new = z_old.clone()
    z_new[1, 0, 3, 3], z_new[1, 0, 3, 4] = 0, 1  # one state's code moved by one cell: 2 of 98 cells flip
    alpha = torch.full((2, 1, 7, 7), 1 / 49)
    alpha_new = alpha.clone()
    alpha_new[:, 0, 0, 0] += 0.1
    alpha_new[:, 0, 0, 1] -= 0.1
    f = torch.ones(2, 4, 7, 7)
    d = input_drift({"z1": z_old, "alpha": alpha, "f": f}, {"z1": z_new, "alpha": alpha_new, "f": 1.5 * f})
    assert d["z1_flip"] == pytest.approx(2 / 98) and d["z1_rel"] == pytest.approx(2 / 2)
    assert d["alpha_rel"] == pytest.approx(0.4 / 2) and d["f_rel"] == pytest.approx(0.5)
    same = input_drift({"z1": z_old, "alpha": alpha, "f": f}, {"z1": z_old, "alpha": alpha, "f": f})
    assert set(same.values()) == {0.0}
    assert bonus_change(np.array([1.0, 2.0, 4.0]), np.array([1.5, 2.0, 2.0])) == pytest.approx(0.5)
    assert rank_correlation(np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0])) == 1.0
    assert rank_correlation(np.array([1.0, 2.0, 3.0]), np.array([3.0, 2.0, 1.0])) == pytest.approx(-1.0)
    assert rank_correlation(np.ones(3), np.ones(3)) == 1.0


def test_idm_views_are_the_bonuses_own_extra_inputs(maze):
    data, num_actions = maze
    torch.manual_seed(0)
    idm = use_channels_last(AttentionIDM(num_actions, "gray84"), CFG.channels_last)  # as the bonuses' own IDMs
    frames = data.idm_next[:40]
    views = idm_views(idm, frames)
    for variant in VARIANTS:
        if variant.view not in ("z", "alpha", "f"):
            continue
        bonus = make_bonus(dataclasses.replace(CFG, bonus=variant.bonus, code_n=variant.code_n), num_actions, "cpu")
        bonus.idm.load_state_dict(idm.state_dict())
        key = f"z{variant.code_n}" if variant.view == "z" else variant.view
        torch.testing.assert_close(views[key], bonus.extra_input(frames), rtol=0, atol=0)
    assert (views["z3"].flatten(1).sum(1) == 3).all() and views["f"].shape == (40, 64, 7, 7)


def _curves(rows):
    return {r["variant"]: r["curve"] for r in rows}


def test_frozen_idm_and_frozen_predictors_measure_exactly_zero(maze):
    _, num_actions = maze
    info, rows = run_seed(_split(maze), num_actions, CFG, TINY, 1, freeze_idm=True, freeze_predictors=True)
    for record in info["evals"][1:]:
        assert set(record["drift"].values()) == {0.0} and set(record["drift_per_step"].values()) == {0.0}
    for name, curve in _curves(rows).items():
        assert [c["bonus_change"] for c in curve[1:]] == [0.0] * TINY.evals, name
        assert [c["rank_corr"] for c in curve] == [1.0] * (TINY.evals + 1), name


def test_a_drifting_idm_moves_the_learned_inputs_but_not_rnd_or_the_oracle(maze):
    # Predictors and statistics frozen: any change of a bonus is the drift of its input. RND's and the
    # oracle's inputs do not depend on the IDM, so theirs must stay exactly; alpha's and f's must move.
    _, num_actions = maze
    info, rows = run_seed(_split(maze), num_actions, CFG, TINY, 1, freeze_predictors=True)
    curves = _curves(rows)
    for name in ("rnd", "oracle"):
        assert all(c["bonus_change"] == 0.0 for c in curves[name][1:]), name
    for name in ("soft-rnd", "feature-rnd"):
        assert all(c["bonus_change"] > 0 and c["drift"] > 0 for c in curves[name][1:]), name
    assert all(e["drift_per_step"]["f_rel"] > 0 for e in info["evals"][1:])
    assert all(c["drift"] == 0.0 for c in curves["oracle"][1:]) and curves["rnd"][1]["drift"] is None


def test_tiny_experiment_end_to_end(tmp_path):
    settings = dataclasses.replace(TINY, seeds=(1, 2))
    result = run_stability(StabilityParams(settings=settings, progress=False), tmp_path, log=lambda _: None)
    for name in ("stability.json", "stability.md", "stability.png"):
        assert (tmp_path / name).stat().st_size > 0
    saved = json.loads((tmp_path / "stability.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert [e["variant"] for e in saved["table"]] == [v.name for v in VARIANTS]
    assert "| part-rnd n=3 | z |" in (tmp_path / "stability.md").read_text()
    for info in result["seeds"]:
        sizes = [e["stream_states"] for e in info["evals"]]
        assert sizes == sorted(sizes) and sizes[0] == info["stream_start"] < sizes[-1] == info["stream"]
        assert [e["step"] for e in info["evals"]] == [0, 2, 4, 6]
    for run in result["runs"]:
        curve = run["curve"]
        assert len(curve) == TINY.evals + 1 and curve[-1]["rank_corr"] == pytest.approx(1.0)
        assert all(0.0 <= c["auc"] <= 1.0 and -1.0 <= c["rank_corr"] <= 1.0 for c in curve)
        assert curve[0]["bonus_change"] is None and all(c["bonus_change"] >= 0 for c in curve[1:])
    for name, curve in result["curves"].items():
        if name != "_idm":
            assert len(curve["auc"]) == len(curve["auc_ci"]) == TINY.evals + 1
    row = {e["variant"]: e for e in result["table"]}
    assert row["part-rnd n=1"]["drift_per_step"] >= 0 and row["feature-rnd"]["drift_per_step"] > 0
    assert 0 <= row["part-rnd n=5"]["flip_per_step"] <= 1 and row["oracle"]["flip_per_step"] == 0.0
    assert np.isnan(row["rnd"]["drift_per_step"]) and row["rnd"]["auc_end_ci"] >= 0


def test_rgb160_idm_on_the_maze_and_the_cli(tmp_path, capsys):
    out = tmp_path / "rgb"
    argv = ["stability", "--idm-input", "rgb160", "--transitions", "400", "--steps", "2", "--evals", "2",
            "--idm-pretrain-steps", "1", "--num-seeds", "1", "--variants", "part-rnd n=1", "soft-rnd",
            "--no-progress", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    saved = json.loads((out / "stability.json").read_text())
    assert saved["idm_input"] == "rgb160" and [e["variant"] for e in saved["table"]] == ["part-rnd n=1", "soft-rnd"]
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["stability", "--num-seeds", "0"], "--num-seeds"),
        (["stability", "--steps", "1"], "--steps"),
        (["stability", "--evals", "1"], "--evals"),
        (["stability", "--steps", "4", "--evals", "5"], "--evals 5"),
        (["stability", "--variants", "icm"], "'icm'"),
        (["stability", "--idm-pretrain-steps", "-1"], "--idm-pretrain-steps"),
        (["stability", "--split-x", "nan"], "finite"),
        (["stability", "--source", "atari", "--game", "Pong"], "Pong"),
        (["stability", "--source", "atari", "--game", "NoSuchGame"], "NoSuchGame"),
    ],
)
def test_stability_bad_input_is_one_line(argv, message, capsys, tmp_path):
    assert main(argv + ["--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("partaware: error:") and message in err and "\n" not in err
    assert not (tmp_path / "out").exists()


def test_stability_out_that_is_a_file_is_one_line(capsys, tmp_path):
    (tmp_path / "notes.txt").write_text("keep me\n")
    assert main(["stability", "--quick", "--out", str(tmp_path / "notes.txt")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("partaware: error:") and "not a directory" in err and "\n" not in err
    assert (tmp_path / "notes.txt").read_text() == "keep me\n"
