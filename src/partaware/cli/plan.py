"""What ``partaware train`` says before it starts: the run it is about to train, in one line, and, when that is
the paper's budget on a CPU, what a small run looks like. The run is legal either way; a user who typed a
bare ``partaware train`` learns what it does before waiting for it."""

from __future__ import annotations

import dataclasses
from typing import Any

from ..config import TrainConfig

#: the paper's budget per run (config.py's default): days of training at the speed of a CPU
PAPER_TOTAL_STEPS: int = next(f.default for f in dataclasses.fields(TrainConfig) if f.name == "total_steps")
#: the README's quickstart, a run of minutes on a CPU
SMALL_RUN = "--num-envs 8 --total-steps 50000"
#: a Rainbow run of minutes on a CPU (an update costs about 0.2 s on 2 AVX2 cores, so about 20 agent steps/s once
#: learning starts): a budget, a replay memory and a warm-up that fit it
SMALL_RAINBOW_RUN = "--agent rainbow --total-steps 10000 --replay-capacity 10000 --learning-starts 1000"


def plan_lines(cfg: TrainConfig, device: str, from_step: int = 0) -> list[str]:
    """The line that says what will run (agent, bonus, game, protocol, budget, envs, device, run directory; for
    Rainbow its replay memory and when learning starts) and, on a CPU with the paper's budget or more, the line
    that says so and names a small run of the same agent."""
    start = f"continuing from step {from_step:,} to" if from_step else "for"
    envs = f"{cfg.num_envs:,} env{'s' if cfg.num_envs != 1 else ''}"
    what = (
        f"partaware: training {cfg.agent} with bonus {cfg.bonus} on {cfg.game} (protocol {cfg.protocol}) {start} "
        f"{cfg.total_steps:,} steps with {envs} on {device}, in {cfg.run_dir}"
    )
    if cfg.agent == "rainbow":
        what += (
            f"; replay memory of {cfg.replay_capacity:,} transitions, learning starts after "
            f"{cfg.learning_starts:,} adds"
        )
    lines = [what]
    if device == "cpu" and cfg.total_steps >= PAPER_TOTAL_STEPS:
        small = SMALL_RAINBOW_RUN if cfg.agent == "rainbow" else SMALL_RUN
        lines.append(
            f"partaware: {cfg.total_steps:,} steps is the paper's budget, days of training on a CPU; "
            f"a small run to try it: partaware train {small}"
        )
    return lines


def announce(trainer: Any) -> None:
    """Print :func:`plan_lines` for a built trainer (its config, resolved device and the step it resumes from)."""
    for line in plan_lines(trainer.cfg, str(trainer.device), trainer.global_step):
        print(line, flush=True)
