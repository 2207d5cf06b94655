"""``partaware bench``: where a training step's time goes, in one process per bonus.

For each bonus it measures, at the given configuration (the paper's 128 envs x 128 steps unless told
otherwise): environment-only SPS with random actions; rollout SPS (environment + policy inference +
the bonus's scoring); update throughput (samples/s) of PPO, the RND predictor and the IDM; full-loop
SPS of the real trainer; the random-agent observation-statistics initialisation; and peak memory.
From the parts it derives the limit a loop with no overhead would reach,
``1 / (t_env + t_inference + t_updates)`` per agent step, and reports the full loop as a share of it.
Each bonus runs in a fresh child process so its peak memory is its own.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import platform
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..config import TrainConfig, resolve
from ..metrics import METRICS_FILE, read_jsonl


def machine_info(device: torch.device) -> dict[str, Any]:
    cpu = platform.processor() or "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__, "device": str(device)}
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _env_sps(trainer, steps: int) -> float:
    env, n = trainer.env, trainer.cfg.num_envs
    rng = np.random.default_rng(0)
    actions = rng.integers(0, trainer.num_actions, (steps, n))
    env.step(actions[0])
    start = time.perf_counter()
    for t in range(steps):
        env.step(actions[t])
        if trainer.with_rgb:
            env.rgb()
    return steps * n / (time.perf_counter() - start)


def _reset_peak_rss() -> bool:
    """Restart the kernel's peak-RSS counter (VmHWM) of this process, so a phase's own peak can be read
    (Linux >= 4.0); False where that is not possible."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _peak_rss_mib() -> float:
    """Peak resident memory since the last reset (VmHWM), or since the start (ru_maxrss) off Linux."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _rate(fn, samples: int, repeats: int, device: torch.device) -> float:
    fn()  # warm-up
    _sync(device)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    _sync(device)
    return samples * repeats / (time.perf_counter() - start)


def bench_bonus(cfg: TrainConfig, iterations: int, init_iters: int) -> dict[str, Any]:
    """Every figure for one bonus (runs in its own process)."""
    from ..agents.ppo.trainer import Trainer

    with tempfile.TemporaryDirectory() as tmp:
        cfg = dataclasses.replace(
            cfg,
            run_dir=str(Path(tmp) / "run"),
            progress=False,
            obs_norm_init_iters=init_iters,
            total_steps=cfg.batch_size * (iterations + 1),
            checkpoint_every=10**9,
        )
        trainer = Trainer(cfg)
        out: dict[str, Any] = {"bonus": cfg.bonus, "idm_input": cfg.idm_input, "precision": trainer.cfg.precision}
        out["env_sps"] = _env_sps(trainer, max(8, cfg.num_steps // 2))

        # Random-agent initialisation of the observation statistics, as the trainer runs it.
        phase_peaks = _reset_peak_rss()
        start = time.perf_counter()
        trainer.init_observation_stats()
        _sync(trainer.device)
        ran_init = init_iters and trainer.bonus.needs_input_stats  # ICM and none skip the phase
        out["obs_init_sps"] = init_iters * cfg.batch_size / (time.perf_counter() - start) if ran_init else None
        init_peak = _peak_rss_mib()

        out.update(_parts(trainer))
        out.update(_full_loop(trainer, out["parts_limit_sps"], init_peak, phase_peaks))
        trainer.env.close()
        return out


def _parts(trainer) -> dict[str, Any]:
    """The parts of one iteration, each timed alone, and the limit they imply per agent step."""
    from ..agents.ppo.learner import ppo_step
    from ..agents.ppo.storage import minibatches

    cfg, dev = trainer.cfg, trainer.device
    out: dict[str, Any] = {}
    # Rollout: environment + policy + bonus scoring (the first two phases of Trainer.iterate).
    start = time.perf_counter()
    trainer.collect_rollout()
    trainer.score_bonus()
    _sync(dev)
    out["rollout_sps"] = cfg.batch_size / (time.perf_counter() - start)
    batch = trainer.compute_batch()  # the third phase; the fourth, optimise, is timed in its parts below

    # Updates in samples per second: PPO over one whole epoch of distinct minibatches (a single
    # repeated minibatch stays warm in cache and reads optimistic), the bonus nets on one.
    cut = minibatches(cfg.batch_size, cfg.num_minibatches, dev, order=cfg.minibatch_order, num_envs=cfg.num_envs)
    epoch = [batch[i] for i in cut]

    def ppo_epoch():
        for part in epoch:
            ppo_step(trainer.policy, trainer.optimizer, part, cfg)

    out["ppo_samples_per_s"] = _rate(ppo_epoch, cfg.batch_size, 1, dev)
    # The bonus's own optimisation steps (the RND predictor, the IDM), each on its share of one minibatch.
    mb_index = epoch[0].index
    part_rates: dict[str, tuple[float, float]] = {}
    for name, (step, share) in trainer.bonus.update_parts().items():
        keep = mb_index[: max(1, int(len(mb_index) * share))]
        part_rates[name] = (
            _rate(lambda step=step, keep=keep: step(trainer.rollout, keep), len(keep), 2, dev),
            share,
        )
        out[f"{name}_samples_per_s"] = part_rates[name][0]

    # The limit implied by the parts, per agent step.
    t_step = 1.0 / out["rollout_sps"] + cfg.update_epochs / out["ppo_samples_per_s"]
    for rate, share in part_rates.values():
        t_step += cfg.update_epochs * share / rate
    out["parts_limit_sps"] = 1.0 / t_step
    return out  # the parts' own buffers (a whole epoch of minibatches) go with it, before the loop's peak


def _full_loop(trainer, parts_limit_sps: float, init_peak: float, phase_peaks: bool) -> dict[str, Any]:
    """The real loop: one warm-up update (first-touch allocations), then ``iterations`` timed ones, each timed
    by the trainer itself from its rollout to its log row; and the run's peak memory."""
    cfg, dev = trainer.cfg, trainer.device
    out: dict[str, Any] = {}
    trainer.iteration, trainer.global_step = 0, 0  # the parts' rollout does not count against the loop
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    phase_peaks = _reset_peak_rss() and phase_peaks
    trainer.train()
    _sync(dev)
    rows = read_jsonl(Path(cfg.run_dir) / METRICS_FILE)[1:]
    out["full_loop_sps"] = len(rows) * cfg.batch_size / sum(cfg.batch_size / r["sps"] for r in rows)
    out["full_over_limit"] = out["full_loop_sps"] / parts_limit_sps
    # Peak host memory of a training run: the larger of its two phases (random-agent
    # initialisation, then the loop), each measured from a reset of the kernel's counter. Without
    # that counter, the whole benchmark's peak (an upper bound).
    out["peak_host_mib"] = max(init_peak, _peak_rss_mib()) if phase_peaks else _peak_rss_mib()
    out["peak_host_scope"] = "training phases" if phase_peaks else "whole benchmark process"
    if dev.type == "cuda":
        out["peak_gpu_mib"] = torch.cuda.max_memory_allocated(dev) / 2**20
    return out


def _child(queue, cfg_dict: dict[str, Any], iterations: int, init_iters: int) -> None:
    try:
        queue.put(bench_bonus(TrainConfig.from_dict(cfg_dict), iterations, init_iters))
    except Exception as exc:  # reported by the parent
        queue.put({"bonus": cfg_dict["bonus"], "error": f"{type(exc).__name__}: {exc}"})


def run_bench(
    base: TrainConfig,
    bonuses: list[str],
    idm_inputs: list[str],
    iterations: int,
    init_iters: int,
    precisions: tuple[str, ...] = ("fp32",),
) -> dict[str, Any]:
    """Every bonus (and IDM input) in every precision, each in its own process. Ratios: ``full_over_rnd``
    against rnd in the same precision, ``full_over_fp32`` against the same bonus in fp32."""
    from ..nets.precision import native_bf16
    from ..run.device import resolve_device

    ctx = mp.get_context("spawn")
    results = []
    for precision in precisions:
        for bonus in bonuses:
            for idm_input in idm_inputs if bonus not in ("none", "rnd", "icm") else [idm_inputs[0]]:
                cfg = resolve(dataclasses.replace(base, bonus=bonus, idm_input=idm_input, precision=precision))
                queue = ctx.Queue()
                proc = ctx.Process(target=_child, args=(queue, cfg.to_dict(), iterations, init_iters))
                proc.start()
                res = queue.get()
                proc.join()
                res["requested_precision"] = precision
                if bonus in ("none", "rnd", "icm"):
                    res["idm_input"] = None
                results.append(res)
                print(format_row(res), flush=True)

    def find(bonus: str, idm_input: str | None, precision: str) -> dict[str, Any] | None:
        for r in results:
            if (r.get("bonus"), r.get("idm_input"), r.get("precision")) == (bonus, idm_input, precision):
                return r if "full_loop_sps" in r else None
        return None

    for r in results:
        if "full_loop_sps" not in r:
            continue
        rnd = find("rnd", None, r["precision"])
        if rnd is not None:
            r["full_over_rnd"] = r["full_loop_sps"] / rnd["full_loop_sps"]
        fp32 = find(r["bonus"], r["idm_input"], "fp32")
        if fp32 is not None and r["precision"] != "fp32":
            r["full_over_fp32"] = r["full_loop_sps"] / fp32["full_loop_sps"]
    device = resolve_device(base.device)
    native, why = native_bf16(device)
    return {
        "machine": {**machine_info(device), "native_bf16": native, "bf16_note": why},
        "config": {
            "game": base.game,
            "num_envs": base.num_envs,
            "num_steps": base.num_steps,
            "update_epochs": base.update_epochs,
            "num_minibatches": base.num_minibatches,
            "iterations": iterations,
            "init_iters": init_iters,
            "torch_threads": base.torch_threads,
            "channels_last": base.channels_last,
            "precisions": list(precisions),
        },
        "results": results,
    }


COLUMNS = [
    ("bonus", "bonus", "{}"),
    ("idm_input", "idm", "{}"),
    ("precision", "prec", "{}"),
    ("env_sps", "env SPS", "{:.0f}"),
    ("obs_init_sps", "init SPS", "{:.0f}"),
    ("rollout_sps", "rollout SPS", "{:.0f}"),
    ("ppo_samples_per_s", "PPO smp/s", "{:.0f}"),
    ("rnd_samples_per_s", "RND smp/s", "{:.0f}"),
    ("idm_samples_per_s", "IDM smp/s", "{:.0f}"),
    ("icm_samples_per_s", "ICM smp/s", "{:.0f}"),
    ("parts_limit_sps", "limit SPS", "{:.0f}"),
    ("full_loop_sps", "full SPS", "{:.0f}"),
    ("full_over_limit", "full/limit", "{:.2f}"),
    ("full_over_rnd", "full/rnd", "{:.2f}"),
    ("full_over_fp32", "full/fp32", "{:.2f}"),
    ("peak_host_mib", "host MiB", "{:.0f}"),
    ("peak_gpu_mib", "GPU MiB", "{:.0f}"),
]


def format_row(r: dict[str, Any]) -> str:
    if "error" in r:
        return f"{r['bonus']}: ERROR {r['error']}"
    return " | ".join(f"{label} {fmt.format(r[key])}" for key, label, fmt in COLUMNS if r.get(key) is not None)


def format_table(report: dict[str, Any]) -> str:
    head = "| " + " | ".join(label for _, label, _ in COLUMNS) + " |"
    lines = [head, "|" + "---|" * len(COLUMNS)]
    for r in report["results"]:
        if "error" in r:
            lines.append(f"| {r['bonus']} | error: {r['error']} |")
            continue
        cells = [(fmt.format(r[k]) if r.get(k) is not None else "") for k, _, fmt in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    m = report["machine"]
    lines.append("")
    lines.append(
        f"machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']}, "
        f"device {m['device']}{', ' + m['gpu'] if 'gpu' in m else ''}; config {json.dumps(report['config'])}"
    )
    if "bf16_note" in m:
        lines.append(f"bf16: {'native' if m['native_bf16'] else 'not native'} ({m['bf16_note']})")
    return "\n".join(lines)
