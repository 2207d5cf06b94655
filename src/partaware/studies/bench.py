"""``partaware bench``: where a training step's time goes, in one process per bonus.

For each bonus it measures, at the given configuration (the paper's 128 envs x 128 steps unless told
otherwise): environment-only SPS with random actions; rollout SPS (environment + policy inference +
the bonus's scoring); update throughput (samples/s) of PPO, the RND predictor and the IDM; full-loop
SPS of the real trainer; the random-agent observation-statistics initialisation; and peak memory.
From the parts it derives the limit a loop with no overhead would reach,
``1 / (t_env + t_inference + t_advantages + t_updates)`` per agent step, and reports the full loop as a share of it.
Each bonus runs in a fresh child process so its peak memory is its own.

With ``loaded=K`` every measurement runs twice: idle, then beside K CPU-bound processes that the bench
starts and always kills (:func:`busy_processes`); the full loop's CPU-seconds per 1,000 agent steps and its
steps/s are then reported loaded against idle. Threads that spin while they wait for a core show there as
CPU time that buys no steps.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..config import TrainConfig, resolve
from ..metrics import METRICS_FILE, read_jsonl
from .common.bench_parts import machine_info, peak_rss_mib, rate, reset_peak_rss, sync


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
        phase_peaks = reset_peak_rss()
        start = time.perf_counter()
        trainer.init_observation_stats()
        sync(trainer.device)
        ran_init = init_iters and trainer.bonus.needs_input_stats  # ICM and none skip the phase
        out["obs_init_sps"] = init_iters * cfg.batch_size / (time.perf_counter() - start) if ran_init else None
        init_peak = peak_rss_mib()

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
    sync(dev)
    out["rollout_sps"] = cfg.batch_size / (time.perf_counter() - start)
    # The third phase, advantages, is work the loop cannot skip: it counts in the limit too.
    start = time.perf_counter()
    batch = trainer.compute_batch()
    sync(dev)
    t_advantages = time.perf_counter() - start

    # Updates in samples per second: PPO over one whole epoch of distinct minibatches (a single
    # repeated minibatch stays warm in cache and reads optimistic), each gathered from the batch inside
    # the timing as the loop gathers it; the bonus nets on one.
    cut = list(minibatches(cfg.batch_size, cfg.num_minibatches, dev, order=cfg.minibatch_order, num_envs=cfg.num_envs))

    def ppo_epoch():
        for i in cut:
            ppo_step(trainer.policy, trainer.optimizer, batch[i], cfg)

    out["ppo_samples_per_s"] = rate(ppo_epoch, cfg.batch_size, 1, dev)
    # The bonus's own optimisation steps (the RND predictor, the IDM), each on its share of one minibatch.
    mb_index = cut[0]  # flat sample indices, as Batch.index holds them
    part_rates: dict[str, tuple[float, float]] = {}
    for name, (step, share) in trainer.bonus.update_parts().items():
        keep = mb_index[: max(1, int(len(mb_index) * share))]
        part_rates[name] = (
            rate(lambda step=step, keep=keep: step(trainer.rollout, keep), len(keep), 2, dev),
            share,
        )
        out[f"{name}_samples_per_s"] = part_rates[name][0]

    # The limit implied by the parts, per agent step.
    t_step = 1.0 / out["rollout_sps"] + t_advantages / cfg.batch_size + cfg.update_epochs / out["ppo_samples_per_s"]
    for part_rate, share in part_rates.values():
        t_step += cfg.update_epochs * share / part_rate
    out["parts_limit_sps"] = 1.0 / t_step
    return out


def _full_loop(trainer, parts_limit_sps: float, init_peak: float, phase_peaks: bool) -> dict[str, Any]:
    """The real loop: one warm-up update (first-touch allocations), then ``iterations`` timed ones, each timed
    by the trainer itself from its rollout to its log row; and the run's peak memory."""
    cfg, dev = trainer.cfg, trainer.device
    out: dict[str, Any] = {}
    trainer.iteration, trainer.global_step = 0, 0  # the parts' rollout does not count against the loop
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    phase_peaks = reset_peak_rss() and phase_peaks
    cpu_start, wall_start = time.process_time(), time.perf_counter()  # process time: every thread's
    trainer.train()
    sync(dev)
    cpu, wall = time.process_time() - cpu_start, time.perf_counter() - wall_start
    out["loop_cpu_s_per_1k_steps"] = 1000 * cpu / max(1, trainer.global_step)
    out["loop_wall_sps"] = trainer.global_step / wall
    rows = read_jsonl(Path(cfg.run_dir) / METRICS_FILE)[1:]
    out["full_loop_sps"] = len(rows) * cfg.batch_size / sum(cfg.batch_size / r["sps"] for r in rows)
    out["full_over_limit"] = out["full_loop_sps"] / parts_limit_sps
    # Peak host memory of a training run: the larger of its two phases (random-agent
    # initialisation, then the loop), each measured from a reset of the kernel's counter. Without
    # that counter, the whole benchmark's peak (an upper bound).
    out["peak_host_mib"] = max(init_peak, peak_rss_mib()) if phase_peaks else peak_rss_mib()
    out["peak_host_scope"] = "training phases" if phase_peaks else "whole benchmark process"
    if dev.type == "cuda":
        out["peak_gpu_mib"] = torch.cuda.max_memory_allocated(dev) / 2**20
    return out


def _child(queue, cfg_dict: dict[str, Any], iterations: int, init_iters: int) -> None:
    try:
        queue.put(bench_bonus(TrainConfig.from_dict(cfg_dict), iterations, init_iters))
    except Exception as exc:  # reported by the parent
        queue.put({"bonus": cfg_dict["bonus"], "error": f"{type(exc).__name__}: {exc}"})


# A CPU-bound child that says when it runs, and ends by itself once its parent is gone (so that not even
# a SIGKILL of the bench leaves one spinning).
_BUSY_LOOP = "import os, sys\nparent = os.getppid()\nprint(flush=True)\nwhile os.getppid() == parent:\n    pass\n"


@contextmanager
def busy_processes(count: int) -> Iterator[list[int]]:
    """``count`` CPU-bound processes, each running when this yields their pids; killed and reaped on the way
    out, whatever ends the block (an error, Ctrl-C)."""
    procs: list[subprocess.Popen] = []
    try:
        for _ in range(count):
            procs.append(
                subprocess.Popen([sys.executable, "-c", _BUSY_LOOP], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE)
            )
        for proc in procs:
            assert proc.stdout is not None
            proc.stdout.readline()  # its readiness line: it is now spinning
        yield [proc.pid for proc in procs]
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()


def _measure_all(
    base: TrainConfig,
    bonuses: list[str],
    idm_inputs: list[str],
    iterations: int,
    init_iters: int,
    precisions: tuple[str, ...],
    load: int,
) -> list[dict[str, Any]]:
    """Every bonus (and IDM input) in every precision, each in its own process, tagged with the load."""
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
                res["load"] = load
                if bonus in ("none", "rnd", "icm"):
                    res["idm_input"] = None
                results.append(res)
                print(format_row(res), flush=True)
    return results


def _add_ratios(results: list[dict[str, Any]]) -> None:
    """``full_over_rnd`` against rnd in the same precision, ``full_over_fp32`` against the same bonus in fp32."""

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


def loaded_against_idle(idle: list[dict[str, Any]], loaded: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per measurement, the full loop's CPU-seconds per 1,000 steps and steps/s, loaded against idle."""
    rows = []
    for a, b in zip(idle, loaded, strict=True):
        if "error" in a or "error" in b:
            continue
        rows.append(
            {
                "bonus": a["bonus"],
                "idm_input": a["idm_input"],
                "precision": a["precision"],
                "idle_cpu_s_per_1k": a["loop_cpu_s_per_1k_steps"],
                "loaded_cpu_s_per_1k": b["loop_cpu_s_per_1k_steps"],
                "cpu_ratio": b["loop_cpu_s_per_1k_steps"] / a["loop_cpu_s_per_1k_steps"],
                "idle_sps": a["loop_wall_sps"],
                "loaded_sps": b["loop_wall_sps"],
                "sps_ratio": b["loop_wall_sps"] / a["loop_wall_sps"],
            }
        )
    return rows


def run_bench(
    base: TrainConfig,
    bonuses: list[str],
    idm_inputs: list[str],
    iterations: int,
    init_iters: int,
    precisions: tuple[str, ...] = ("fp32",),
    loaded: int = 0,
) -> dict[str, Any]:
    """Every bonus (and IDM input) in every precision, each in its own process, idle; with ``loaded`` > 0
    all of it again beside that many CPU-bound processes, and the comparison (:func:`loaded_against_idle`)."""
    from ..nets.precision import native_bf16
    from ..run.device import resolve_device
    from ..run.threads import default_threads, wait_policy

    measure = (base, bonuses, idm_inputs, iterations, init_iters, precisions)
    results = _measure_all(*measure, load=0)
    _add_ratios(results)
    report: dict[str, Any] = {}
    if loaded:
        print(f"now beside {loaded} CPU-bound process{'es' if loaded != 1 else ''}:", flush=True)
        with busy_processes(loaded) as pids:
            loaded_results = _measure_all(*measure, load=loaded)
        _add_ratios(loaded_results)
        report["loaded"] = {
            "processes": loaded,
            "pids": pids,
            "results": loaded_results,
            "against_idle": loaded_against_idle(results, loaded_results),
        }
    device = resolve_device(base.device)
    native, why = native_bf16(device)
    info = machine_info(device)
    info.update(native_bf16=native, bf16_note=why, usable_cpus=default_threads(), omp_wait_policy=wait_policy())
    config = {
        "game": base.game,
        "num_envs": base.num_envs,
        "num_steps": base.num_steps,
        "update_epochs": base.update_epochs,
        "num_minibatches": base.num_minibatches,
        "iterations": iterations,
        "init_iters": init_iters,
        "torch_threads": base.torch_threads,
        "env_threads": base.env_threads,
        "channels_last": base.channels_last,
        "precisions": list(precisions),
    }
    return {"machine": info, "config": config, "results": results, **report}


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
    if "loaded" in report:
        lines.extend(format_loaded(report["loaded"]))
    return "\n".join(lines)


def format_loaded(loaded: dict[str, Any]) -> list[str]:
    """The full loop beside ``loaded['processes']`` CPU-bound processes against idle, one line per measurement."""
    count = loaded["processes"]
    lines = ["", f"full loop beside {count} CPU-bound process{'es' if count != 1 else ''}, against idle:"]
    for r in loaded["against_idle"]:
        name = "/".join(str(part) for part in (r["bonus"], r["idm_input"], r["precision"]) if part)
        lines.append(
            f"{name}: CPU-s per 1,000 steps {r['idle_cpu_s_per_1k']:.2f} idle, {r['loaded_cpu_s_per_1k']:.2f} loaded"
            f" ({r['cpu_ratio']:.2f}x); steps/s {r['idle_sps']:.0f} idle, {r['loaded_sps']:.0f} loaded"
            f" ({r['sps_ratio']:.2f}x)"
        )
    return lines
