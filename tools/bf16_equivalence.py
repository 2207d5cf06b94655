"""Does the bonus mean the same thing in bf16? (decided with evidence: what must stay in float32).

On real frames of an ALE game (a random agent's, positions from RAM), train in float32, as `partaware
novelty` does: an IDM on familiar transitions, then the RND (and part-rnd) predictors on familiar
frames. Then score the same held-out frames (familiar and novel) three ways:

- ``fp32``: everything in float32 (the reference);
- ``bf16``: the nets in bf16 autocast, their outputs cast to float32, the error (predictor - target)^2
  taken in float32 (what ``--precision bf16`` does);
- ``bf16-error``: as bf16, but the error also taken in bf16 (the outputs left in bf16), to measure what
  keeping the error in float32 buys.

Reported per variant: Spearman rank correlation with fp32, and the relative error of the *scaled*
bonus (each divided by the running std of its own intrinsic return, as the trainer scales it), median
and 95th percentile; for part-rnd also the share of code maps z that differ from fp32's and the
novelty ROC-AUC (familiar vs novel) of each. The numbers of bf16 do not depend on whether the CPU has
native bf16 (only the speed does), so this runs anywhere.

    python tools/bf16_equivalence.py --game Seaquest --out docs/results/bf16-equivalence
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from partaware.bonus.attention import top_n_code
from partaware.bonus.registry import make_bonus
from partaware.config import TrainConfig, resolve
from partaware.nets.normalize import IntrinsicRewardScaler
from partaware.nets.precision import use_precision
from partaware.stats import roc_auc
from partaware.studies.novelty import collect_atari, split_by_position, train_idm


def scaled(raw: np.ndarray, num_envs: int = 32) -> np.ndarray:
    """The trainer's scaling: divide by the running std of the discounted intrinsic return, over a (T, N)
    arrangement of the frames (time along T)."""
    usable = len(raw) // num_envs * num_envs
    grid = torch.from_numpy(raw[:usable].astype(np.float32)).view(-1, num_envs)
    scaler = IntrinsicRewardScaler(0.99, num_envs, "cpu")
    return scaler(grid).flatten().numpy()


def score(bonus, frames: torch.Tensor, codes: torch.Tensor | None, bf16_error: bool) -> np.ndarray:
    if not bf16_error:
        return bonus.score_frames(frames, codes).numpy()
    out = []
    with torch.no_grad():
        for idx in torch.arange(len(frames)).split(256):
            x, extra = bonus.net_input(frames[idx], None if codes is None else codes[idx])
            t, p = bonus.target(x, extra).bfloat16(), bonus.predictor(x, extra).bfloat16()
            out.append((p - t).square().mean(1).float())  # difference, square and mean in bf16
    return torch.cat(out).numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--game", default="Seaquest")
    ap.add_argument("--transitions", type=int, default=8000)
    ap.add_argument("--held-out", type=int, default=1500)
    ap.add_argument("--idm-steps", type=int, default=600)
    ap.add_argument("--predictor-steps", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("docs/results/bf16-equivalence"))
    ap.add_argument("--threads", type=int, default=1, help="torch threads (two spin badly on a busy 2-core machine)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    data, num_actions = collect_atari(args.game, args.seed, args.transitions, "gray84")
    split = split_by_position(data, None, args.held_out, args.seed)
    cfg = resolve(TrainConfig(game=args.game, idm_input="gray84", device="cpu", progress=False))
    idm, _ = train_idm(split.train, num_actions, "gray84", args.idm_steps, 64, cfg.idm_lr, args.seed)
    held = torch.cat([split.familiar.frames, split.novel.frames])
    held_idm = torch.cat([split.familiar.idm_next, split.novel.idm_next])
    is_novel = np.r_[np.zeros(len(split.familiar)), np.ones(len(split.novel))].astype(bool)
    results = []
    for name in ("rnd", "part-rnd"):
        torch.manual_seed(args.seed)
        bonus = make_bonus(dataclasses.replace(cfg, bonus=name, code_n=3), num_actions, torch.device("cpu"))
        train_codes = held_codes = None
        if hasattr(bonus, "idm"):
            bonus.idm.load_state_dict(idm.state_dict())
            bonus.idm.eval()
            train_codes, held_codes = bonus.extra_input(split.train.idm_next), bonus.extra_input(held_idm)
        bonus.observe_frames(split.train.frames, train_codes)
        gen = torch.Generator().manual_seed(args.seed + 1)
        for _ in range(args.predictor_steps):  # trained in float32, as a run trains it
            idx = torch.randint(len(split.train), (args.batch,), generator=gen)
            bonus.train_frames(split.train.frames[idx], None if train_codes is None else train_codes[idx])
        ref = score(bonus, held, held_codes, bf16_error=False)
        row = {"variant": name, "frames": len(held), "fp32_auc": roc_auc(ref[is_novel], ref[~is_novel])}
        for module in bonus.modules().values():
            use_precision(module, "bf16")
        codes16 = held_codes
        if hasattr(bonus, "idm"):
            with torch.no_grad():
                m16 = torch.cat([bonus.idm.attention_map(part) for part in held_idm.split(256)])
            codes16 = top_n_code(m16, 3).unsqueeze(1)
            row["z_maps_differing"] = float((codes16 != held_codes).flatten(1).any(1).float().mean())
            row["z_cells_differing"] = float((codes16 != held_codes).float().mean())
        for mode, bf16_error in (("bf16", False), ("bf16-error", True)):
            got = score(bonus, held, codes16, bf16_error)
            rel = np.abs(scaled(got) - scaled(ref)) / np.abs(scaled(ref))
            row[mode] = {
                "spearman": float(spearmanr(got, ref).statistic),
                "scaled_rel_err_median": float(np.median(rel)),
                "scaled_rel_err_p95": float(np.percentile(rel, 95)),
                "auc": roc_auc(got[is_novel], got[~is_novel]),
            }
        results.append(row)
        print(json.dumps(row))
    report = {
        "game": args.game,
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "familiar": len(split.familiar),
        "novel": len(split.novel),
        "results": results,
        "seconds": time.perf_counter() - started,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bf16-equivalence.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [
        f"# bf16 against fp32 on the same {args.game} frames ({len(held)} held out)",
        "",
        "| variant | mode | Spearman vs fp32 | scaled rel. err. median | p95 | AUC (fp32 AUC) | z maps differing |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in results:
        for mode in ("bf16", "bf16-error"):
            r = row[mode]
            z = f"{row['z_maps_differing']:.3f}" if "z_maps_differing" in row else "-"
            lines.append(
                f"| {row['variant']} | {mode} | {r['spearman']:.4f} | {r['scaled_rel_err_median']:.4f} | "
                f"{r['scaled_rel_err_p95']:.4f} | {r['auc']:.3f} ({row['fp32_auc']:.3f}) | {z} |"
            )
    lines += ["", f"`python tools/bf16_equivalence.py --game {args.game}`; {report['seconds']:.0f} s."]
    (args.out / "bf16-equivalence.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
