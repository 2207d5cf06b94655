"""The training loop, top to bottom in the order of Algorithm 1 of the paper.

    for each rollout:                                                 (Trainer.iterate)
        for each step: a_t ~ pi(s_t); s_{t+1}, r_t ~ env            (1. collect_rollout)
        z_{t+1} from the IDM, b_t = bonus(s_{t+1}, z_{t+1})           (2. score_bonus)
        advantages: episodic extrinsic GAE, non-episodic intrinsic    (3. compute_batch)
        for each epoch and minibatch: PPO step, then bonus step       (4. optimise)
        log, checkpoint                                               (5. _record; train saves)

``Trainer.train`` runs the random-agent phase that initialises the observation statistics (Section
V-E), then ``iterate`` until the budget is spent. What is not PPO's (the run directory, provenance,
the stop request, the RNG state) lives in :mod:`partaware.run`, shared with every agent family.

Algorithm 1 scores b_t inside the step loop. The policy, IDM, predictor and normalisers are all
frozen during a rollout, so scoring the whole rollout in one batch right after it gives the same
numbers for less time; ``Bonus.score`` does that, and stores z_{t+1} as the bonus saw it.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ...bonus.registry import make_bonus, needs_rgb
from ...checkpoint import CKPT_DIR, pack_numpy, save_checkpoint, unpack_numpy
from ...config import TrainConfig
from ...envs import HasGeometry, ReportsPositions, SavesState, VecEnv, geometry_of, make_env
from ...errors import ConfigError, NonFiniteError
from ...fileio import writing
from ...metrics import Coverage, EpisodeTracker, VisitCounts
from ...nets.layers import use_channels_last
from ...nets.normalize import IntrinsicRewardScaler
from ...nets.precision import resolve_precision, use_precision
from ...run import prepare_config
from ...run.device import resolve_device
from ...run.lifecycle import RunLifecycle
from ...run.rng import rng_state, seed_everything, set_rng_state
from ...run.signals import StopRequest
from ...run.threads import configure_threads
from .advantages import gae
from .learner import act, ppo_step
from .policy import PolicyNet
from .storage import Batch, Rollout, minibatches

#: 2: reference RND's policy network; checkpoints of format 1 do not fit it
CHECKPOINT_FORMAT = 2


class Trainer(RunLifecycle):
    """PPO (+ bonus) on a vector env. All learner state is an attribute, and :meth:`state_dict`
    gathers every piece of it for checkpoints.

    ``cfg`` goes through :func:`partaware.run.prepare_config` (presets, validation, the bonus's checks), as on
    every entry path. A new run refuses a run directory that exists and is not empty, unless ``overwrite``
    (which replaces a run directory, and nothing else, once the new run is completely set up: any failure
    before that puts the old run back) or ``resume`` (which continues the run from its newest good checkpoint,
    or starts it afresh when it has none yet).

    SIGTERM/SIGINT are handled from the start of setup: through ``stop``, the caller's
    :class:`~partaware.run.signals.StopRequest` (the CLI installs it before anything else), or else one of
    the Trainer's own during setup and another in :meth:`train`. A signal during setup undoes what the setup
    wrote and raises :class:`~partaware.run.signals.StoppedDuringSetup`; without ``stop``, the signal is
    first raised again for the handlers the caller had (by default SIGTERM then ends the process).
    """

    def __init__(
        self,
        cfg: TrainConfig,
        env: VecEnv | None = None,
        resume: bool = False,
        overwrite: bool = False,
        stop: StopRequest | None = None,
    ):
        cfg = prepare_config(cfg, new_run=not resume)
        self.device = resolve_device(cfg.device)
        # auto becomes what it picked here, so config.json (and a resumed run) say which precision ran
        cfg = dataclasses.replace(cfg, precision=resolve_precision(cfg.precision, self.device))
        self.cfg = cfg
        self.run_dir = Path(cfg.run_dir)
        self._check_run_dir(resume, overwrite)  # refused before anything is built
        #: the torch and env thread counts that run (config.json keeps 0 for "the default")
        self.threads = configure_threads(cfg.torch_threads, cfg.env_threads)
        seed_everything(cfg.seed)
        self.iteration = 0
        self.global_step = 0
        self.stats_initialised = False
        self.obs: torch.Tensor | None = None
        #: the signal that stopped :meth:`train` early (the run is resumable), or None
        self.stopped_by: int | None = None
        self._set_up(env, resume, overwrite, stop)

    def _build(self, env: VecEnv | None) -> None:
        """The environment, the policy and its optimiser, the bonus, and the buffers and trackers of the loop,
        in this order (the seeded torch generator draws the policy's weights, then the bonus's)."""
        cfg = self.cfg
        self.with_rgb = needs_rgb(cfg)
        if env is None:
            env = make_env(dataclasses.replace(cfg, env_threads=self.threads[1]), with_rgb=self.with_rgb)
        self.env = env
        if self.with_rgb and not self.env.provides_rgb:
            raise ValueError(f"bonus {cfg.bonus} needs RGB frames but the environment provides none")
        self.num_actions = int(self.env.num_actions)  # a numpy integer (gymnasium's Discrete.n) would not load back

        self.policy = use_channels_last(PolicyNet(self.num_actions).to(self.device), cfg.channels_last)
        use_precision(self.policy, cfg.precision)
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps)
        self.bonus = make_bonus(cfg, self.num_actions, self.device)
        self.int_scaler = IntrinsicRewardScaler(cfg.int_gamma, cfg.num_envs, self.device)
        self.episodes = EpisodeTracker(cfg.num_envs)
        geometry = geometry_of(self.env)
        declared = isinstance(self.env, HasGeometry)  # else Coverage learns from the infos whether rooms exist
        self.coverage = Coverage(geometry.coverage_cell, geometry.has_rooms) if declared else Coverage()
        self.visits = VisitCounts(geometry.visit_bin, geometry.extent)
        # The oracle control reads where the agent truly is; only SpriteMaze and the RAM backend know.
        if self.bonus.uses_positions and not isinstance(self.env, ReportsPositions):
            raise ConfigError(
                f"--bonus {cfg.bonus} reads the agent's position, which this environment does not report: "
                "train on SpriteMaze, or an ALE game with --env-backend ram"
            )
        self.rollout = Rollout.allocate(
            cfg.num_steps, cfg.num_envs, self.with_rgb, self.device, with_positions=self.bonus.uses_positions
        )

    # ------------------------------------------------------------------------------------------
    def _first_observation(self, obs: np.ndarray) -> None:
        self.obs = self._to_device(obs)

    def _to_device(self, array: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array)).to(self.device, non_blocking=True)

    def _rgb(self) -> torch.Tensor:
        return self._to_device(self.env.rgb())

    checkpoint_format = CHECKPOINT_FORMAT

    def identity(self) -> dict[str, Any]:
        """What a checkpoint must agree with to be resumed here."""
        return {
            "game": self.cfg.game,
            "bonus": self.cfg.bonus,
            "num_actions": self.num_actions,
            "num_envs": self.cfg.num_envs,
        }

    # -- 0. observation statistics from a random agent (Section V-E) ----------------------------
    def init_observation_stats(self, stop: StopRequest | None = None) -> None:
        """Step a uniform random agent for ``obs_norm_init_iters`` rollouts' worth of steps and fold its
        s_{t+1} into the bonus's input statistics, a block of frames at a time (exact merges, so the
        block size only bounds memory).

        Then, by default (``reset_after_obs_init``), every env is reset, so the learner's episodes start at
        the game's start as in reference RND, whose first rollout step resets every env
        (ppo_agent.py:418-420); episodes that ended during this phase are not the learner's and are not
        logged. With ``reset_after_obs_init=False`` the learner continues the very episodes the random agent
        was playing (no reset: resetting 128 ALE envs alone costs as long as ~30,000 random steps), and an
        episode that began under the random agent is logged with its whole raw score when it ends.
        """
        cfg = self.cfg
        steps = cfg.obs_norm_init_iters * cfg.num_steps
        if not self.bonus.needs_input_stats or steps == 0:
            self.stats_initialised = True
            return
        rng = np.random.default_rng(cfg.seed + 7919)
        # ~4,096 frames per merge, ~1,024 with RGB frames (79 MB of them instead of 315 MB).
        block = max(1, (1024 if self.with_rgb else 4096) // cfg.num_envs)
        frames = torch.empty((block, cfg.num_envs, 1, 84, 84), dtype=torch.uint8, device=self.device)
        rgb = (
            torch.empty((block, cfg.num_envs, 3, 160, 160), dtype=torch.uint8, device=self.device)
            if self.with_rgb
            else None
        )
        positions = torch.empty((block, cfg.num_envs, 2), device=self.device) if self.bonus.uses_positions else None
        filled = 0
        obs = None
        for step in self._progress(range(steps), "obs-norm init (random agent)", unit="step", unit_scale=cfg.num_envs):
            obs, reward, terminated, truncated, info = self.env.step(rng.integers(0, self.num_actions, cfg.num_envs))
            self.episodes.step(reward, np.logical_or(terminated, truncated))
            frames[filled] = self._to_device(obs[:, -1:])
            if rgb is not None:
                rgb[filled] = self._rgb()
            if positions is not None:
                positions[filled] = self._to_device(self.env.frame_positions(info["position"]))
            filled += 1
            if stop is not None and stop.signal is not None:
                return  # a signal: the phase is abandoned; a resumed run repeats it from the start
            if filled == block or step == steps - 1:
                self.bonus.init_stats(
                    frames[:filled].flatten(0, 1),
                    None if rgb is None else rgb[:filled].flatten(0, 1),
                    positions=None if positions is None else positions[:filled].flatten(0, 1),
                )
                filled = 0
        self.episodes.forget_finished()
        if cfg.reset_after_obs_init:
            self.episodes = EpisodeTracker(cfg.num_envs)
            obs = self.env.reset(seed=cfg.seed)
        self.obs = self._to_device(obs)
        self.stats_initialised = True

    def _progress(self, iterable, desc: str, **kw: Any):
        if not self.cfg.progress:
            return iterable
        from tqdm import tqdm

        return tqdm(iterable, desc=desc, leave=False, dynamic_ncols=True, **kw)

    # -- 1. rollout ---------------------------------------------------------------------------
    @torch.no_grad()
    def collect_rollout(self) -> list[dict[str, Any]]:
        """Act and step for num_steps; returns the episodes that ended."""
        cfg, ro = self.cfg, self.rollout
        finished = []
        for t in range(cfg.num_steps):
            ro.obs[t] = self.obs
            if ro.rgb is not None:
                ro.rgb[t] = self._rgb()
            try:
                action, logprob, v_ext, v_int = act(self.policy, self.obs)
            except NonFiniteError as exc:
                raise NonFiniteError(f"{exc} at step {self.global_step} (update {self.iteration})") from None
            next_obs, reward, terminated, truncated, info = self.env.step(action.cpu().numpy())
            done = np.logical_or(terminated, truncated)
            if ro.positions is not None:  # of s_{t+1}: after an episode end, the next episode's first state
                ro.positions[t] = self._to_device(self.env.frame_positions(info["position"]))
            self.coverage.update(info)
            self.visits.update(info, done)
            ro.actions[t], ro.logprobs[t] = action, logprob
            ro.ext_values[t], ro.int_values[t] = v_ext, v_int
            ro.ext_rewards[t] = self._to_device(np.clip(reward, -1.0, 1.0))  # the learner clips
            ro.dones[t] = self._to_device(done.astype(np.float32))
            self.global_step += cfg.num_envs
            for env_id, ret, length in self.episodes.step(reward, done):
                finished.append({"global_step": self.global_step, "env": env_id, "return": ret, "length": length})
            self.obs = self._to_device(next_obs)
        ro.obs[cfg.num_steps] = self.obs
        if ro.rgb is not None:
            ro.rgb[cfg.num_steps] = self._rgb()
        return finished

    # -- 2. bonus ----------------------------------------------------------------------------
    def score_bonus(self) -> torch.Tensor:
        """b_t from (s_{t+1}, z_{t+1}) for the whole rollout, scaled once here for every bonus variant into
        ``rollout.int_rewards``; returns the raw bonus."""
        raw_bonus = self.bonus.score(self.rollout)
        if not torch.isfinite(raw_bonus).all():
            raise NonFiniteError(f"bonus is non-finite at step {self.global_step}")
        self.rollout.int_rewards[:] = self.int_scaler(raw_bonus)
        return raw_bonus

    # -- 3. advantages ------------------------------------------------------------------------
    @torch.no_grad()
    def compute_batch(self) -> Batch:
        cfg, ro = self.cfg, self.rollout
        _, next_v_ext, next_v_int = self.policy(self.obs)
        ext_adv, ext_ret = gae(ro.ext_rewards, ro.ext_values, next_v_ext, ro.dones, cfg.gamma, cfg.gae_lambda)
        # Intrinsic returns are non-episodic: novelty does not end with a game over (reference RND).
        int_adv, int_ret = gae(ro.int_rewards, ro.int_values, next_v_int, None, cfg.int_gamma, cfg.gae_lambda)
        advantages = cfg.ext_coef * ext_adv + cfg.int_coef * int_adv
        T, N = ro.num_steps, ro.num_envs
        return Batch(
            obs=ro.obs[:-1].flatten(0, 1),
            actions=ro.actions.flatten(),
            logprobs=ro.logprobs.flatten(),
            advantages=advantages.flatten(),
            ext_returns=ext_ret.flatten(),
            int_returns=int_ret.flatten(),
            ext_values=ro.ext_values.flatten(),
            int_values=ro.int_values.flatten(),
            index=torch.arange(T * N, device=self.device),
        )

    # -- 4. optimise --------------------------------------------------------------------------
    def optimise(self, batch: Batch) -> dict[str, float]:
        cfg = self.cfg
        if cfg.anneal_lr:
            frac = 1.0 - self.iteration / cfg.num_iterations
            self.optimizer.param_groups[0]["lr"] = frac * cfg.learning_rate
        sums: dict[str, float] = {}
        counts: dict[str, int] = {}
        for _epoch in range(cfg.update_epochs):
            approx_kl = 0.0
            for mb_index in minibatches(
                cfg.batch_size, cfg.num_minibatches, self.device, order=cfg.minibatch_order, num_envs=cfg.num_envs
            ):
                mb = batch[mb_index]
                try:  # each step checks its loss and gradients before it is applied (nets.optim)
                    terms = ppo_step(self.policy, self.optimizer, mb, cfg)
                    terms.update(self.bonus.update(self.rollout, mb.index))  # same minibatch (Algorithm 1)
                except NonFiniteError as exc:
                    raise NonFiniteError(f"{exc} at step {self.global_step} (update {self.iteration})") from None
                for key, value in terms.items():
                    value = float(value)
                    if not np.isfinite(value):
                        raise NonFiniteError(f"{key} is {value} at step {self.global_step} (update {self.iteration})")
                    sums[key] = sums.get(key, 0.0) + value
                    counts[key] = counts.get(key, 0) + 1
                approx_kl = float(terms["approx_kl"])
            if cfg.target_kl is not None and approx_kl > cfg.target_kl:
                break
        return {f"loss/{k}": sums[k] / counts[k] for k in sums}

    # -- one iteration, and the loop -----------------------------------------------------------
    def iterate(self) -> dict[str, Any]:
        """One iteration of Algorithm 1: rollout, bonus, advantages, optimise, record. Returns the metrics row
        it logged (a line of metrics.jsonl) and, under ``seconds``, not logged, the wall time of each phase
        (``rollout``, ``bonus``, ``advantages``, ``optimise``, ``record``; on a GPU a phase's time includes
        whatever earlier work it waited for)."""
        start = time.perf_counter()
        finished = self.collect_rollout()  # 1. a_t ~ pi(s_t); s_{t+1}, r_t ~ env
        rollout_end = time.perf_counter()
        raw_bonus = self.score_bonus()  # 2. b_t from (s_{t+1}, z_{t+1})
        bonus_end = time.perf_counter()
        batch = self.compute_batch()  # 3. A = ext_coef * A_ext + int_coef * A_int
        advantages_end = time.perf_counter()
        losses = self.optimise(batch)  # 4. per epoch and minibatch: PPO, then the bonus on the same samples
        self.iteration += 1
        optimise_end = time.perf_counter()
        row = self._record(finished, raw_bonus, losses, optimise_end - start, rollout_end - start)  # 5.
        seconds = {
            "rollout": rollout_end - start,
            "bonus": bonus_end - rollout_end,
            "advantages": advantages_end - bonus_end,
            "optimise": optimise_end - advantages_end,
            "record": time.perf_counter() - optimise_end,
        }
        return {**row, "seconds": seconds}

    def train(self) -> dict[str, Any]:
        """Run to total_steps, or until SIGTERM/SIGINT (then :attr:`stopped_by` holds the signal and the run
        is resumable): the random-agent phase once, then :meth:`iterate` with a checkpoint every
        ``checkpoint_every`` iterations and at the end. Returns what the last :meth:`iterate` returned."""
        cfg = self.cfg
        row: dict[str, Any] = {}
        with self._closing_run(), self._stop_request() as stop:
            if not self.stats_initialised:
                self.init_observation_stats(stop)
                if stop.signal is not None:  # nothing learned yet: a resume starts the run afresh
                    self.stopped_by = stop.signal
                    return row
            total, desc = cfg.num_iterations * cfg.batch_size, f"{cfg.game} {cfg.bonus}"
            with self._progress_bar(total, desc) as bar:
                while self.iteration < cfg.num_iterations:
                    row = self.iterate()
                    if bar is not None:
                        bar.update(cfg.batch_size)
                        bar.set_postfix(sps=f"{row['sps']:.0f}", ret100=f"{self.episodes.mean_recent:.1f}")
                    if self.iteration % cfg.checkpoint_every == 0 or self.iteration == cfg.num_iterations:
                        self.save()
                    if stop.signal is not None:
                        self.save()
                        self.stopped_by = stop.signal
                        break
        return row

    def _record(
        self,
        finished: list[dict[str, Any]],
        raw_bonus: torch.Tensor,
        losses: dict[str, float],
        elapsed: float,
        rollout_time: float,
    ) -> dict[str, Any]:
        for episode in finished:
            self.logger.log_episode(episode)
        scaled = self.rollout.int_rewards
        row: dict[str, Any] = {
            "global_step": self.global_step,
            "iteration": self.iteration,
            "sps": self.cfg.batch_size / elapsed,
            "rollout_sps": self.cfg.batch_size / rollout_time,
            "episodes": len(finished),
            "episode_return_mean": float(np.mean([e["return"] for e in finished])) if finished else None,
            "episode_length_mean": float(np.mean([e["length"] for e in finished])) if finished else None,
            "return_mean_100": self.episodes.mean_recent if self.episodes.recent else None,
            "bonus/raw_mean": raw_bonus.mean().item(),
            "bonus/raw_std": raw_bonus.std().item(),
            "bonus/raw_max": raw_bonus.max().item(),
            "bonus/scaled_mean": scaled.mean().item(),
            "bonus/scaled_max": scaled.max().item(),
            "ext_reward_mean": self.rollout.ext_rewards.mean().item(),
            **self.coverage.metrics(),
            **losses,
            **self.bonus.diagnostics(self.rollout),
        }
        self.logger.log_update(row)
        return row

    # -- checkpoints --------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        env_state = pack_numpy(self.env.get_state()) if isinstance(self.env, SavesState) else None
        self.logger.flush()
        return {
            "format": CHECKPOINT_FORMAT,
            "identity": self.identity(),
            "config": self.cfg.to_dict(),
            "iteration": self.iteration,
            "global_step": self.global_step,
            "stats_initialised": self.stats_initialised,
            "policy": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "bonus": self.bonus.state_dict(),
            "int_scaler": self.int_scaler.state_dict(),
            "coverage": self.coverage.state_dict(),
            "visits": self.visits.state_dict(),
            "episodes": self.episodes.state_dict(include_running=env_state is not None),
            "rng": rng_state(),
            "logger": self.logger.state(),
            "env_state": env_state,
            "obs": self.obs if env_state is not None else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.iteration, self.global_step = state["iteration"], state["global_step"]
        self.stats_initialised = state["stats_initialised"]
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.bonus.load_state_dict(state["bonus"])
        self.int_scaler.load_state_dict(state["int_scaler"])
        self.coverage.load_state_dict(state["coverage"])
        if "visits" in state:  # checkpoints written before visit counts existed have none
            self.visits.load_state_dict(state["visits"])
        self.episodes.load_state_dict(state["episodes"])
        if state["env_state"] is not None and isinstance(self.env, SavesState):
            self.env.set_state(unpack_numpy(state["env_state"]))
            self.obs = state["obs"].to(self.device)
        else:
            # ALE's vector env cannot save its state: the learner is exact, episodes restart.
            self.obs = self._to_device(self.env.reset(seed=self.cfg.seed + self.iteration))
        set_rng_state(state["rng"])

    def save(self, debug: bool = False) -> Path:
        state = self.state_dict()
        with writing(self.run_dir / CKPT_DIR):  # a failure that save_checkpoint does not name a file for
            path = save_checkpoint(self.run_dir, self.iteration, state, self.cfg.keep_checkpoints, debug=debug)
        if not debug:
            self._write_visits()
        return path
