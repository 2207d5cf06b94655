"""``partaware idm-accuracy``: how well the attention IDM predicts actions, by the protocol of Table I.

The paper (Section VI-A, Table I): "we ran 10 episodes using the test agent and collected about 40,000
triples (o_t, a_t, o_{t+1}). We randomly select 2500 from these triples as the test data", and reports
each IDM's accuracy on them after 50M, 100M and 200M steps of training. Here:

- the test agent is any training checkpoint; it plays ``episodes`` full episodes by
  :func:`partaware.playback.play` under its training protocol, sampling its actions;
- the triples are those of steps within an episode (a step that ends one has the reset frame as
  o_{t+1}, which a_t did not cause, so it is left out), recorded in every IDM view the IDMs need
  (``gray84``: the newest 84x84 gray frame; ``rgb160``: the 160x160 RGB frame), so IDMs of both kinds
  are scored on the same transitions;
- ``samples`` of them are drawn uniformly without replacement with a fixed seed (one reservoir sample
  as they stream by; the same agent, episodes and seed give the same sample);
- each IDM's accuracy is the share whose argmax logit (Eq. 12) is a_t. Chance is 1/A; the majority line
  is the share of the commonest action in the sample (an IDM that always answers it scores that).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..checkpoint import checkpoint_paths
from ..errors import CheckpointError
from ..fileio import write_text_atomic
from ..games import rom_id
from ..metrics import METRICS_FILE, read_jsonl
from ..playback import load_agent, load_checkpoint_agent, play, run_dir_of

#: transitions per IDM forward pass
CHUNK = 256


def expand_idm_paths(paths: list[Path]) -> list[Path]:
    """Checkpoint files: a file as given, a run directory as all of its checkpoints, oldest first."""
    out: list[Path] = []
    for path in map(Path, paths):
        if path.is_dir():
            found = checkpoint_paths(path)
            if not found:
                raise CheckpointError(f"--idm {path}: no checkpoint in {path / 'checkpoints'}")
            out.extend(found)
        elif path.is_file():
            out.append(path)
        else:
            raise CheckpointError(f"--idm {path}: no such run directory or checkpoint file")
    return out


def _score_at(run_dir: Path | None, global_step: int) -> float | None:
    """The run's return_mean_100 (Table I's game performance) logged at ``global_step``, if any."""
    if run_dir is None:
        return None
    for row in read_jsonl(run_dir / METRICS_FILE):
        if row.get("global_step") == global_step:
            return row.get("return_mean_100")
    return None


@torch.no_grad()
def accuracy(idm: torch.nn.Module, obs: torch.Tensor, next_obs: torch.Tensor, actions: torch.Tensor) -> float:
    """Share of transitions whose predicted action (argmax of the IDM's logits) is the one taken."""
    device = next(idm.parameters()).device
    correct = 0
    for part in torch.arange(actions.shape[0]).split(CHUNK):
        logits = idm(obs[part].to(device), next_obs[part].to(device))["logits"]
        correct += int((logits.argmax(dim=1).cpu() == actions[part]).sum())
    return correct / max(1, actions.shape[0])


def run_idm_accuracy(
    agent_path: Path,
    idm_paths: list[Path],
    episodes: int = 10,
    samples: int = 2500,
    seed: int = 0,
    device: str = "cpu",
    num_envs: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Table I's protocol; returns the report (see the module docstring and ``format_table``)."""
    agent = load_agent(agent_path, device)
    ckpts = expand_idm_paths(idm_paths)
    # Every IDM is loaded (and checked) before anything is played: a wrong file fails at once.
    idms = []
    for ckpt in ckpts:
        other = load_checkpoint_agent(ckpt, device, idm=True)
        if rom_id(other.cfg.game) != rom_id(agent.cfg.game) or other.num_actions != agent.num_actions:
            raise CheckpointError(
                f"--idm {ckpt}: an IDM of {other.cfg.game} ({other.num_actions} actions), the agent plays "
                f"{agent.cfg.game} ({agent.num_actions} actions)"
            )
        idms.append((ckpt, other.global_step, other.idm))
    views = tuple(sorted({idm.input_kind for _, _, idm in idms}))
    pb = play(
        agent,
        episodes,
        seed=seed,
        num_envs=num_envs,
        transitions=samples,
        transition_views=views,
        transition_seed=seed,
        progress=progress,
        desc="test agent episodes",
    )
    data = pb.transitions
    actions = data["actions"]
    if actions.numel() == 0:
        raise CheckpointError(f"{agent_path}: its {episodes} episodes gave no transition to test on")
    counts = np.bincount(actions.numpy(), minlength=agent.num_actions)
    results = []
    items = idms
    if progress:
        from tqdm import tqdm

        items = tqdm(idms, desc="IDMs", unit="IDM", leave=False, dynamic_ncols=True)
    for ckpt, step, idm in items:
        view = data[idm.input_kind]
        run_dir = run_dir_of(ckpt)
        results.append(
            {
                "checkpoint": str(ckpt),
                "run_dir": str(run_dir if run_dir is not None else ckpt.parent),
                "global_step": step,
                "accuracy": accuracy(idm, view["obs"], view["next_obs"], actions),
                "idm_input": idm.input_kind,
                "return_mean_100": _score_at(run_dir, step),
            }
        )
    return {
        "agent": str(agent.checkpoint),
        "agent_global_step": agent.global_step,
        "game": agent.cfg.game,
        "episodes": episodes,
        "episode_returns": pb.returns.tolist(),
        "transitions": pb.transitions_seen,
        "samples": int(actions.numel()),
        "seed": seed,
        "num_actions": agent.num_actions,
        "chance": 1.0 / agent.num_actions,
        "majority": float(counts.max() / counts.sum()),
        "action_counts": counts.tolist(),
        "results": results,
    }


def write_json(report: dict[str, Any], path: Path) -> None:
    write_text_atomic(Path(path), json.dumps(report, indent=2) + "\n", make_parents=True)


def format_table(report: dict[str, Any]) -> str:
    """Markdown: one row per IDM checkpoint, with the chance levels under it."""
    lines = [
        f"IDM accuracy on {report['samples']:,} of {report['transitions']:,} transitions from "
        f"{report['episodes']} episodes of {report['agent']} (seed {report['seed']})",
        "",
        "| checkpoint | step | IDM input | accuracy | run's return_mean_100 |",
        "|---|---:|---|---:|---:|",
    ]
    for r in report["results"]:
        score = "n/a" if r.get("return_mean_100") is None else f"{r['return_mean_100']:.1f}"
        lines.append(
            f"| {r['checkpoint']} | {r['global_step']:,} | {r['idm_input']} | {100 * r['accuracy']:.1f}% | {score} |"
        )
    lines += [
        "",
        f"chance 1/A = {100 * report['chance']:.1f}% (A = {report['num_actions']}); "
        f"commonest action in the sample: {100 * report['majority']:.1f}%",
    ]
    return "\n".join(lines)
