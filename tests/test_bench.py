"""The benchmark runs end to end and reports every figure (speed targets live in its output, not here)."""

import json

from partaware.cli import main


def test_bench_reports_every_figure(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = main(
        [
            "bench",
            "--game",
            "SpriteMaze",
            "--num-envs",
            "4",
            "--num-steps",
            "8",
            "--bonus",
            "rnd",
            "part-rnd",
            "--idm-input",
            "gray84",
            "--torch-threads",
            "1",
            "--json",
            str(out),
        ]
    )
    assert code == 0
    report = json.loads(out.read_text())
    assert report["machine"]["cores"] >= 1 and report["machine"]["cpu"]
    rnd, part = report["results"]
    for key in (
        "env_sps",
        "obs_init_sps",
        "rollout_sps",
        "ppo_samples_per_s",
        "rnd_samples_per_s",
        "parts_limit_sps",
        "full_loop_sps",
        "full_over_limit",
        "peak_host_mib",
    ):
        assert rnd[key] > 0, key
    assert part["idm_samples_per_s"] > 0 and part["full_over_rnd"] > 0
    assert "| rnd |" in capsys.readouterr().out


def test_bench_measures_each_bonus_in_each_precision_with_the_ratio(tmp_path, capsys):
    out = tmp_path / "bench.json"
    args = ["bench", "--game", "SpriteMaze", "--num-envs", "4", "--num-steps", "8", "--bonus", "rnd"]
    args += ["--torch-threads", "1", "--precision", "fp32", "bf16", "--json", str(out)]
    assert main(args) == 0
    report = json.loads(out.read_text())
    fp32, bf16 = report["results"]
    assert (fp32["precision"], bf16["precision"]) == ("fp32", "bf16")
    assert bf16["full_over_fp32"] == bf16["full_loop_sps"] / fp32["full_loop_sps"]
    assert "full_over_fp32" not in fp32
    assert isinstance(report["machine"]["native_bf16"], bool) and report["machine"]["bf16_note"]
    assert "bf16:" in capsys.readouterr().out
