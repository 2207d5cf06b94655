"""One seed of ``partaware stability``'s drifting setting: the stream, the probe, the IDM that keeps
learning, every variant's bonus, and the evaluations along the way (steps 2-4 of the package's docstring)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from ...config import TrainConfig
from ...stats import roc_auc
from ..common.data import Split, Transitions, code_cell
from ..common.idm import IDMLearner, near_agent, new_idm, train_idm
from ..common.variants import Variant, variant_bonus
from .measures import (
    bonus_change,
    drift_of,
    extra_input,
    frontier,
    idm_views,
    input_drift,
    mean_dicts,
    rank_correlation,
)
from .setup import CODE_NS, MIN_SIDE, STATS_INIT, VARIANTS, Settings, drift_key


class _Stream:
    """The states an exploring agent would see, sorted by the agent's x (the stream at training fraction u
    is a prefix of them), and the fixed probe set (the split's held-out familiar and novel states)."""

    def __init__(self, split: Split, probe_size: int, gen: torch.Generator) -> None:
        if len(split.novel_rest) == 0:
            raise ValueError(
                "no novel states left for the stream after holding out the probe: collect more transitions"
            )
        pool = Transitions.cat([split.train, split.novel_rest])
        self.pool = pool[torch.argsort(pool.position[:, 1], stable=True)]
        self.xs = self.pool.position[:, 1].contiguous()
        self.x_max = float(self.xs.max())
        self.split_x = split.split_x
        self.probe = Transitions.cat([split.familiar, split.novel])
        self.is_novel = np.r_[np.zeros(len(split.familiar), bool), np.ones(len(split.novel), bool)]
        self.probe_x = self.probe.position[:, 1].numpy()
        #: the probe states whose inputs are compared after every IDM step
        self.step_probe = self.probe[torch.randperm(len(self.probe), generator=gen)[:probe_size]]

    def frontier(self, u: float) -> float:
        return frontier(u, self.split_x, self.x_max)

    def region(self, u: float) -> int:
        """The stream's states at training fraction u are ``pool[:region(u)]``."""
        return int(torch.searchsorted(self.xs, torch.tensor(self.frontier(u)), right=True))


class _SeedRun:
    """The state of one seed's run, stepped by :func:`run_seed`."""

    def __init__(
        self,
        split: Split,
        num_actions: int,
        cfg: TrainConfig,
        settings: Settings,
        seed: int,
        variants: tuple[Variant, ...],
    ) -> None:
        self.settings, self.variants, self.seed = settings, variants, seed
        self.code_ns = tuple(sorted({v.code_n for v in variants if v.view == "z"} | set(CODE_NS)))
        self.gen = torch.Generator().manual_seed(seed + 7)
        self.stream = _Stream(split, settings.step_probe, self.gen)
        idm = new_idm(num_actions, cfg.idm_input, cfg.precision, seed, cfg.channels_last)
        self.learner = IDMLearner(idm, cfg.idm_lr)
        self.idm_log: list[tuple[float, float]] = []
        self.first = self.stream.region(0.0)
        self.pretrain_log = self._pretrain_idm()
        self.bonuses = self._initial_bonuses(cfg, num_actions)
        self.scores: dict[str, list[np.ndarray]] = {v.name: [] for v in variants}
        self.losses: dict[str, list[float]] = {v.name: [] for v in variants}
        self.evals: list[dict[str, Any]] = []
        self.step_drift: list[dict[str, float]] = []
        self.last_views: dict[str, torch.Tensor] = {}

    @property
    def idm(self) -> Any:
        return self.learner.idm

    def _pretrain_idm(self) -> list[dict[str, float]]:
        """The IDM's brief pre-training on the familiar region (``idm_pretrain_steps``; 0: none)."""
        pool, first, batch = self.stream.pool, self.first, self.settings.idm_batch

        def minibatch() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            b = pool[torch.randint(first, (batch,), generator=self.gen)]
            return b.idm_prev, b.idm_next, b.actions

        curve = train_idm(self.learner, minibatch, self.settings.idm_pretrain_steps)
        self.idm.eval()
        return curve

    def _initial_bonuses(self, cfg: TrainConfig, num_actions: int) -> dict[str, Any]:
        """Every variant's fresh bonus, its input statistics initialised on states of the first region (the
        trainer's random-agent phase)."""
        init = self.stream.pool[torch.randperm(self.first, generator=self.gen)[:STATS_INIT]]
        init_views = idm_views(self.idm, init.idm_next, self.code_ns)
        bonuses = {}
        for variant in self.variants:
            bonus = variant_bonus(variant, cfg, num_actions, self.seed)
            bonus.observe_frames(init.frames, extra_input(variant, init_views, init))
            bonuses[variant.name] = bonus
        return bonuses

    # -- evaluation ------------------------------------------------------------------------------------------
    def evaluate(self, step: int) -> None:
        """One evaluation point on the probe set: the IDM's drift since the last one, and per variant its
        bonus, the bonus's change and AUCs (appended to ``evals``)."""
        stream, probe = self.stream, self.stream.probe
        u = step / self.settings.steps
        views = idm_views(self.idm, probe.idm_next, self.code_ns)
        edge = stream.frontier(u)
        hits = near_agent(views["cell"], code_cell(probe.position)).numpy()
        log = self.idm_log
        record: dict[str, Any] = {
            "step": step,
            "u": u,
            "frontier": edge,
            "stream_states": stream.region(u),
            "idm_loss": float(np.mean([a for a, _ in log])) if log else None,
            "idm_acc": float(np.mean([b for _, b in log])) if log else None,
            "attention_hit_familiar": float(hits[~stream.is_novel].mean()),
            "attention_hit_novel": float(hits[stream.is_novel].mean()),
            "drift": input_drift(self.last_views, views) if self.last_views else None,
            "drift_per_step": mean_dicts(self.step_drift) if self.step_drift else None,
            "variants": {},
        }
        seen = stream.probe_x <= edge
        for variant in self.variants:
            record["variants"][variant.name] = self._variant_record(variant, views, seen)
        self.evals.append(record)
        self.last_views, self.idm_log, self.step_drift = views, [], []

    def _variant_record(self, variant: Variant, views: dict[str, torch.Tensor], seen: np.ndarray) -> dict[str, Any]:
        probe, is_novel, last_views = self.stream.probe, self.stream.is_novel, self.last_views
        bonus = self.bonuses[variant.name]
        b = bonus.score_frames(
            probe.frames, extra_input(variant, views, probe), prev_frames=probe.prev_frames, actions=probe.actions
        )
        b = b.cpu().numpy().astype(np.float64)
        scores = self.scores[variant.name]
        prev = scores[-1] if scores else None
        scores.append(b)
        whitened = None
        if variant.view in ("z", "alpha", "f") and last_views:
            norm = bonus.code_norm.normalize  # the statistics as they are now, for both
            old, new = extra_input(variant, last_views, probe), extra_input(variant, views, probe)
            whitened = float((norm(new) - norm(old)).abs().mean())
        elif variant.view == "oracle" and last_views:
            whitened = 0.0
        both_sides = min(seen.sum(), (~seen).sum()) >= MIN_SIDE
        losses = self.losses[variant.name]
        self.losses[variant.name] = []
        return {
            "auc": roc_auc(b[is_novel], b[~is_novel]),
            "auc_frontier": roc_auc(b[~seen], b[seen]) if both_sides else float("nan"),
            "bonus_change": None if prev is None else bonus_change(prev, b),
            "drift_whitened": whitened,
            "bonus_mean": float(b.mean()),
            "loss": float(np.mean(losses)) if losses else None,
        }

    # -- training --------------------------------------------------------------------------------------------
    def train_step(self, step: int, probe_views: dict[str, torch.Tensor], freeze_idm: bool,
                   freeze_predictors: bool) -> dict[str, torch.Tensor]:  # fmt: skip
        """One minibatch of the widening stream: one IDM step (its drift on the step probe recorded), then
        one step of every predictor with the extra input of the IDM as it is now. Returns the step probe's
        IDM views after the step."""
        settings, stream = self.settings, self.stream
        width = max(settings.idm_batch, settings.predictor_batch)
        batch = stream.pool[torch.randint(stream.region(step / settings.steps), (width,), generator=self.gen)]
        if not freeze_idm:
            mini = batch[torch.arange(settings.idm_batch)]
            self.idm_log.append(self.learner.step(mini.idm_prev, mini.idm_next, mini.actions))
            now = idm_views(self.idm, stream.step_probe.idm_next, self.code_ns)
            self.step_drift.append(input_drift(probe_views, now))
            probe_views = now
        else:
            self.step_drift.append(input_drift(probe_views, probe_views))
        if not freeze_predictors:
            mini = batch[torch.arange(settings.predictor_batch)]
            views = idm_views(self.idm, mini.idm_next, self.code_ns)  # the IDM as it is now (after its step)
            for variant in self.variants:
                bonus, extra = self.bonuses[variant.name], extra_input(variant, views, mini)
                bonus.observe_frames(mini.frames, extra)
                out = bonus.train_frames(mini.frames, extra, prev_frames=mini.prev_frames, actions=mini.actions)
                self.losses[variant.name].append(out["loss"])
        return probe_views

    # -- results ---------------------------------------------------------------------------------------------
    def rows(self) -> list[dict[str, Any]]:
        """One record per variant: per evaluation its bonus's change, rank correlation with the final bonus,
        drift and AUCs."""
        rows = []
        for variant in self.variants:
            final = self.scores[variant.name][-1]
            key = drift_key(variant)
            curve = []
            for k, record in enumerate(self.evals):
                entry = {"step": record["step"], **record["variants"][variant.name]}
                entry["rank_corr"] = rank_correlation(self.scores[variant.name][k], final)
                entry["drift"] = drift_of(variant, key, record["drift"])
                entry["drift_per_step"] = drift_of(variant, key, record["drift_per_step"])
                curve.append(entry)
            rows.append({"variant": variant.name, "seed": self.seed, "curve": curve})
        return rows

    def info(self, seconds: float) -> dict[str, Any]:
        """The seed's record: the stream, the IDM's pre-training and the per-evaluation drift."""
        last = self.pretrain_log[-1] if self.pretrain_log else None
        return {
            "seed": self.seed,
            "split_x": self.stream.split_x,
            "x_max": self.stream.x_max,
            "stream": len(self.stream.pool),
            "stream_start": self.first,
            "familiar": int((~self.stream.is_novel).sum()),
            "novel": int(self.stream.is_novel.sum()),
            "idm_pretrain": None if last is None else {"loss": last["loss"], "acc": last["acc"]},
            "evals": [{k: v for k, v in record.items() if k != "variants"} for record in self.evals],
            "loop_seconds": seconds,
        }


def run_seed(
    split: Split,
    num_actions: int,
    cfg: TrainConfig,
    settings: Settings,
    seed: int,
    variants: tuple[Variant, ...] = VARIANTS,
    freeze_idm: bool = False,
    freeze_predictors: bool = False,
    on_step: Callable[[], None] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """One seed of the drifting setting on ``split`` (``common.data.split_by_position``: its held-out
    familiar and novel states are the probe, all its other states the stream). Returns the seed's record
    (stream, IDM, per-evaluation drift) and one record per variant (per-evaluation bonus change, rank
    correlation with the final bonus, AUCs).

    ``freeze_idm`` keeps the IDM as it starts (pre-trained or not): the drift is then exactly zero.
    ``freeze_predictors`` trains no predictor and keeps the input statistics as initialised: a variant
    whose input does not drift then has exactly the same bonus at every evaluation (both are controls
    that the measurements can be checked against)."""
    run = _SeedRun(split, num_actions, cfg, settings, seed, variants)
    eval_at = {round(k * settings.steps / settings.evals) for k in range(1, settings.evals + 1)}
    started = time.perf_counter()
    run.evaluate(0)
    probe_views = idm_views(run.idm, run.stream.step_probe.idm_next, run.code_ns)
    for step in range(1, settings.steps + 1):
        probe_views = run.train_step(step, probe_views, freeze_idm, freeze_predictors)
        if step in eval_at:
            run.evaluate(step)
        if on_step is not None:
            on_step()
    seconds = time.perf_counter() - started
    return run.info(seconds), run.rows()
