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
