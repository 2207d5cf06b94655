"""The training loop, top to bottom in the order of Algorithm 1 of the paper.

    for each rollout:
        for each step: a_t ~ pi(s_t); s_{t+1}, r_t ~ env            (1. rollout)
        z_{t+1} from the IDM, b_t = bonus(s_{t+1}, z_{t+1})           (2. bonus)
        advantages: episodic extrinsic GAE, non-episodic intrinsic    (3. advantages)
        for each epoch and minibatch: PPO step, then bonus step       (4. optimise)
        log, checkpoint                                               (5. record)

Algorithm 1 scores b_t inside the step loop. The policy, IDM, predictor and normalisers are all
frozen during a rollout, so scoring the whole rollout in one batch right after it gives the same
numbers for less time; ``Bonus.score`` does that, and stores z_{t+1} as the bonus saw it.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import random
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ... import __version__
from ...bonus.registry import make_bonus, needs_rgb
from ...checkpoint import checkpoint_paths, load_latest, pack_numpy, save_checkpoint, unpack_numpy
from ...config import RESUME_OVERRIDES, TrainConfig, save_json
from ...envs import VecEnv, make_env
from ...errors import CheckpointError, ConfigError, NonFiniteError
from ...fileio import write_text_atomic
from ...metrics import VISITS_FILE, Coverage, EpisodeTracker, RunLogger, VisitCounts
from ...nets.layers import use_channels_last
from ...nets.normalize import IntrinsicRewardScaler
from ...nets.precision import resolve_precision, use_precision
from .advantages import gae
from .learner import act, ppo_step
from .policy import PolicyNet
from .storage import Batch, Rollout, minibatches

#: 2: reference RND's policy network (issue 11); checkpoints of format 1 do not fit it
CHECKPOINT_FORMAT = 2


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def library_versions() -> dict[str, Any]:
    import ale_py
    import gymnasium

    return {
        "partaware": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "ale_py": ale_py.__version__,
        "platform": platform.platform(),
        **provenance(),
    }


def provenance() -> dict[str, Any]:
    """What else made a run (issue 13): the git commit of the code and whether its tree was dirty (None
    without git or outside a checkout), the command line, the GPU, CUDA and cuDNN (None without them), and
    every installed package as name==version."""
    import subprocess
    from importlib import metadata

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", *args], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=10, check=True
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no") if commit else None
    cuda = torch.cuda.is_available()
    packages = {(d.metadata["Name"] or "?", d.version) for d in metadata.distributions()}
    return {
        "git_commit": commit.strip() if commit else None,
        "git_dirty": None if status is None else bool(status.strip()),
        "command": list(sys.argv),
        "gpu": torch.cuda.get_device_name(0) if cuda else None,
        "cuda": torch.version.cuda if cuda else None,
        "cudnn": torch.backends.cudnn.version() if cuda and torch.backends.cudnn.is_available() else None,
        "packages": sorted(f"{name}=={version}" for name, version in packages),
    }


def rng_state() -> dict[str, Any]:
    name, key, pos, has_gauss, cached = np.random.get_state()
    # NumPy's key array is stored as a tensor so the checkpoint loads with weights_only=True.
    state = {
        "python": random.getstate(),
        "torch": torch.get_rng_state(),
        "numpy": {
            "name": name,
            "key": torch.from_numpy(key.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    npy = state["numpy"]
    np.random.set_state(
        (npy["name"], npy["key"].numpy().astype(np.uint32), npy["pos"], npy["has_gauss"], npy["cached_gaussian"])
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class _StopRequest:
    """SIGTERM/SIGINT set a flag; the loop checkpoints at the end of the update and exits cleanly."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _StopRequest:
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: leave signals alone
                pass
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signal is not None:  # a second signal: stop now
            raise KeyboardInterrupt
        self.signal = signum

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


class Trainer:
    """PPO (+ bonus) on a vector env. All learner state is an attribute, and :meth:`state_dict`
    gathers every piece of it for checkpoints."""

    def __init__(self, cfg: TrainConfig, env: VecEnv | None = None, resume: bool = False):
        self.device = resolve_device(cfg.device)
        # auto becomes what it picked here, so config.json (and a resumed run) say which precision ran
        cfg = dataclasses.replace(cfg, precision=resolve_precision(cfg.precision, self.device))
        self.cfg = cfg
        self.run_dir = Path(cfg.run_dir)
        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        seed_everything(cfg.seed)

        self.with_rgb = needs_rgb(cfg)
        self.env = env if env is not None else make_env(cfg, with_rgb=self.with_rgb)
        if self.with_rgb and not self.env.provides_rgb:
            raise ValueError(f"bonus {cfg.bonus} needs RGB frames but the environment provides none")
        self.num_actions = self.env.num_actions

        self.policy = use_channels_last(PolicyNet(self.num_actions).to(self.device), cfg.channels_last)
        use_precision(self.policy, cfg.precision)
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps)
        self.bonus = make_bonus(cfg, self.num_actions, self.device)
        self.int_scaler = IntrinsicRewardScaler(cfg.int_gamma, cfg.num_envs, self.device)
        self.episodes = EpisodeTracker(cfg.num_envs)
        self.coverage = Coverage(getattr(self.env, "position_cell_px", 1.0), getattr(self.env, "has_rooms", None))
        self.visits = VisitCounts.for_env(self.env)
        # The oracle control reads where the agent truly is; only SpriteMaze and the RAM backend know.
        if self.bonus.uses_positions and not hasattr(self.env, "frame_positions"):
            raise ConfigError(
                f"--bonus {cfg.bonus} reads the agent's position, which this environment does not report: "
                "train on SpriteMaze, or an ALE game with --env-backend ram"
            )
        self.rollout = Rollout.allocate(
            cfg.num_steps, cfg.num_envs, self.with_rgb, self.device, with_positions=self.bonus.uses_positions
        )
        self.iteration = 0
        self.global_step = 0
        self.stats_initialised = False
        self.obs: torch.Tensor | None = None
        #: the signal that stopped :meth:`train` early (the run is resumable), or None
        self.stopped_by: int | None = None

        resume_state = None
        if resume and checkpoint_paths(self.run_dir):
            resume_state, path = load_latest(self.run_dir, map_location=self.device)
            self._check_compatible(resume_state, path)
        elif resume:  # killed before its first checkpoint: nothing to keep, start it again
            print(
                f"partaware: warning: no checkpoint in {self.run_dir} yet; starting the run from the beginning",
                file=sys.stderr,
            )
        if resume_state is None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            save_json(cfg, self.run_dir / "config.json")
            write_text_atomic(self.run_dir / "env.json", json.dumps(self.env.settings(), indent=2, default=str) + "\n")
            write_text_atomic(self.run_dir / "versions.json", json.dumps(library_versions(), indent=2) + "\n")
        self.logger = RunLogger(
            self.run_dir,
            resume=None
            if resume_state is None
            else {"rows": resume_state["logger"], "global_step": resume_state["global_step"]},
        )
        if resume_state is not None:
            try:
                self.load_state_dict(resume_state)
            except (RuntimeError, KeyError, ValueError, TypeError) as exc:
                raise CheckpointError(f"{path} does not fit this run: {str(exc).strip().splitlines()[0]}") from None
        else:
            self.obs = self._to_device(self.env.reset(seed=cfg.seed))

    # ------------------------------------------------------------------------------------------
    def _to_device(self, array: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array)).to(self.device, non_blocking=True)

    def _rgb(self) -> torch.Tensor:
        return self._to_device(self.env.rgb())

    def _check_compatible(self, state: dict[str, Any], path: Path) -> None:
        """The checkpoint must come from this very run's settings: its identity, then every setting that
        shapes what is learned (a checkpoint of another --code-fusion would fail deep in load_state_dict)."""
        if state.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(
                f"{path}: checkpoint format {state.get('format')!r}, this version reads {CHECKPOINT_FORMAT}"
            )
        saved = state.get("identity", {})
        for key, value in self.identity().items():
            if saved.get(key) != value:
                raise CheckpointError(f"{path} was written for {key}={saved.get(key)!r}, this run has {key}={value!r}")
        saved_cfg = state.get("config", {})
        for key, value in self.cfg.to_dict().items():
            if key in RESUME_OVERRIDES or key in ("run_dir", "fixed_encoder"):
                continue
            if key in saved_cfg and saved_cfg[key] != value:
                raise CheckpointError(f"{path} was written for {key}={saved_cfg[key]!r}, this run has {key}={value!r}")

    def identity(self) -> dict[str, Any]:
        """What a checkpoint must agree with to be resumed here."""
        return {
            "game": self.cfg.game,
            "bonus": self.cfg.bonus,
            "num_actions": self.num_actions,
            "num_envs": self.cfg.num_envs,
        }

    # -- 0. observation statistics from a random agent (Section V-E) ----------------------------
    def init_observation_stats(self, stop: _StopRequest | None = None) -> None:
        """Step a uniform random agent for ``obs_norm_init_iters`` rollouts' worth of steps and fold its
        s_{t+1} into the bonus's input statistics, a block of frames at a time (exact merges, so the
        block size only bounds memory).

        As in reference RND the learner then continues the very episodes the random agent was playing:
        no reset (resetting 128 ALE envs alone costs as long as ~30,000 random steps). An episode that
        began under the random agent is logged with its whole raw score when it ends; episodes that
        ended during this phase are not the learner's and are not logged.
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
                try:  # each step checks its loss and gradients before it is applied (agent.optim)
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

    # -- the loop -----------------------------------------------------------------------------
    def train(self) -> dict[str, Any]:
        """Run to total_steps, or until SIGTERM/SIGINT (then :attr:`stopped_by` holds the signal and the run
        is resumable). Returns the last metrics row."""
        cfg = self.cfg
        last_row: dict[str, Any] = {}
        bar = None
        finished_cleanly = False
        try:
            with _StopRequest() as stop:
                if not self.stats_initialised:
                    self.init_observation_stats(stop)
                    if stop.signal is not None:  # nothing learned yet: --resume starts the run afresh
                        self.stopped_by = stop.signal
                        finished_cleanly = True
                        return last_row
                if cfg.progress:
                    from tqdm import tqdm

                    bar = tqdm(
                        total=cfg.num_iterations * cfg.batch_size,
                        initial=self.global_step,
                        unit="step",
                        dynamic_ncols=True,
                        desc=f"{cfg.game} {cfg.bonus}",
                    )
                while self.iteration < cfg.num_iterations:
                    start = time.perf_counter()
                    # 1. Rollout: a_t ~ pi(s_t), s_{t+1}, r_t ~ env.
                    finished = self.collect_rollout()
                    rollout_time = time.perf_counter() - start
                    # 2. Bonus b_t from (s_{t+1}, z_{t+1}), scaled once here for every bonus variant.
                    raw_bonus = self.bonus.score(self.rollout)
                    if not torch.isfinite(raw_bonus).all():
                        raise NonFiniteError(f"bonus is non-finite at step {self.global_step}")
                    self.rollout.int_rewards[:] = self.int_scaler(raw_bonus)
                    # 3. Advantages: A = ext_coef * A_ext + int_coef * A_int.
                    batch = self.compute_batch()
                    # 4. Optimise: per epoch and minibatch, PPO then the bonus on the same samples.
                    losses = self.optimise(batch)
                    self.iteration += 1
                    # 5. Record.
                    elapsed = time.perf_counter() - start
                    last_row = self._record(finished, raw_bonus, losses, elapsed, rollout_time)
                    if bar is not None:
                        bar.update(cfg.batch_size)
                        bar.set_postfix(sps=f"{last_row['sps']:.0f}", ret100=f"{self.episodes.mean_recent:.1f}")
                    if self.iteration % cfg.checkpoint_every == 0 or self.iteration == cfg.num_iterations:
                        self.save()
                    if stop.signal is not None:
                        self.save()
                        self.stopped_by = stop.signal
                        break
            finished_cleanly = True
        except NonFiniteError:
            # The failing step was not applied (agent.optim.guarded_step); the state at the failure goes to
            # its own debug-*.pt file, so the last good checkpoint stays the one --resume picks.
            try:
                self.save(debug=True)
            except OSError as exc:
                print(f"partaware: warning: the debug checkpoint could not be written: {exc}", file=sys.stderr)
            raise
        finally:
            if bar is not None:
                bar.close()
            try:
                self.logger.close()
            except OSError:
                if finished_cleanly:  # else the error already on its way out says what went wrong
                    raise
        return last_row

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
        env_state = pack_numpy(self.env.get_state()) if hasattr(self.env, "get_state") else None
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
        if state["env_state"] is not None and hasattr(self.env, "set_state"):
            self.env.set_state(unpack_numpy(state["env_state"]))
            self.obs = state["obs"].to(self.device)
        else:
            # ALE's vector env cannot save its state: the learner is exact, episodes restart.
            self.obs = self._to_device(self.env.reset(seed=self.cfg.seed + self.iteration))
        set_rng_state(state["rng"])

    def save(self, debug: bool = False) -> Path:
        path = save_checkpoint(self.run_dir, self.iteration, self.state_dict(), self.cfg.keep_checkpoints, debug=debug)
        if not debug and self.visits.counts:
            # Beside the checkpoint, readable without torch (partaware heatmap); the same counts as in it.
            visits = {"global_step": self.global_step, "game": self.cfg.game, **self.visits.state_dict()}
            write_text_atomic(self.run_dir / VISITS_FILE, json.dumps(visits) + "\n")
        return path
