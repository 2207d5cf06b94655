"""Train a tiny SpriteMaze run, resume it to a larger budget, and read its metrics back.

    python examples/train_resume_read.py [RUN_DIR]

RUN_DIR (default: a new temporary folder) must not hold a run yet. It takes a few seconds on a CPU.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
from pathlib import Path

import pandas as pd

from partaware.api import TrainConfig, train


def main(run_dir: Path) -> None:
    # A tiny run: 4 envs x 16 steps per update. gamma, int_gamma and ent_coef are left to the game's preset
    # (Section V-E of the paper); train() fills them in and checks every value, as `partaware train` does.
    cfg = TrainConfig(
        game="SpriteMaze",
        bonus="rnd",
        num_envs=4,
        num_steps=16,
        num_minibatches=2,
        update_epochs=1,
        obs_norm_init_iters=1,
        total_steps=128,
        run_dir=str(run_dir),
        progress=False,
    )
    row = train(cfg)
    print(f"trained: step {row['global_step']}, update {row['iteration']}")

    # Resume the same run to twice the budget; its config.json then records total_steps=256.
    row = train(dataclasses.replace(cfg, total_steps=256), resume=True)
    print(f"resumed: step {row['global_step']}, update {row['iteration']}")

    # One row per update in metrics.jsonl, one per finished episode in episodes.jsonl.
    metrics = pd.read_json(run_dir / "metrics.jsonl", lines=True)
    print(metrics[["global_step", "bonus/raw_mean", "loss/rnd_loss", "coverage/cells"]].to_string(index=False))


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="partaware-")) / "run")
