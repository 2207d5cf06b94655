"""Playing a trained agent after training: the shared layer of ``eval``, ``idm-accuracy`` and ``heatmap``.

:func:`load_agent` rebuilds what a training checkpoint holds (the config, the policy and, where asked,
the bonus's attention IDM); :func:`play` runs full episodes of it under the run's own protocol and
records what the commands above need.

Only the networks that are played are rebuilt, the policy and the IDM (``AttentionIDM(num_actions,
cfg.idm_input)``, as every IDM bonus builds it), and they are built on torch's ``meta`` device and then
take the checkpoint's tensors as they are (``load_state_dict(assign=True)``): the orthogonal
initialisation that training starts from costs seconds of QR decompositions per network on a busy CPU,
all of it thrown away by the load. The RND nets and optimisers of the bonus are not needed to play.

The protocol is the training one (protocol.md, Environment protocol): the env is built by
``envs.make_env`` from the run's config, so the sticky actions (``sticky_action_prob``, ALE's
per-frame ``repeat_action_probability``), the frame skip and the episode cap (``max_episode_steps``
agent steps) are those the agent was trained under, and rewards are the raw game scores (the learner
clipped them; nothing here does). Actions are sampled from the policy, as in training, or taken by
argmax (``greedy``).

Which episodes count. Several envs run side by side, and taking "the first N episodes to end" would
favour short ones: while a long episode is still running on one env, the others finish several short
ones. Here every env is given a fixed quota before anything is played (env ``i`` plays
``N // E + (i < N % E)`` episodes, its first ones after the seeded reset), so whether an episode counts
never depends on its length; an env that has played its quota keeps stepping (a vector env steps all
of its envs) and its later episodes are dropped. Episodes are listed env by env, in the order each env
played them.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .agents.ppo.policy import PolicyNet
from .bonus.attention import AttentionIDM
from .bonus.registry import needs_rgb
from .checkpoint import CKPT_DIR, first_line, load_any, load_file, load_weights
from .checks import check_seed
from .config import TrainConfig
from .envs import VecEnv, make_env
from .errors import CheckpointError, ConfigError
from .metrics import VisitCounts
from .nets.layers import use_channels_last
from .nets.precision import resolve_precision, use_precision

#: the IDM views a transition can be recorded in (bonus/part_rnd.py ``IDMInputs``)
VIEWS = ("gray84", "rgb160")


@dataclass
class Agent:
    """A trained agent as its checkpoint holds it."""

    cfg: TrainConfig
    policy: PolicyNet
    num_actions: int
    checkpoint: Path
    global_step: int
    iteration: int
    device: torch.device
    #: the bonus's trained attention IDM (bonus/attention.py), when :func:`load_agent` was asked for it
    idm: AttentionIDM | None = None

    @property
    def run_dir(self) -> Path | None:
        """The run directory the checkpoint belongs to (None for a file outside one)."""
        return run_dir_of(self.checkpoint)


def run_dir_of(checkpoint: Path) -> Path | None:
    checkpoint = Path(checkpoint)
    return checkpoint.parent.parent if checkpoint.parent.name == CKPT_DIR else None


def _assigned(factory: Any, weights: Any, ckpt: Path, what: str) -> torch.nn.Module:
    """``factory()`` built on the meta device (no initialisation, no memory), then given the checkpoint's
    tensors; a mismatch (another architecture, a tampered file) is one :class:`CheckpointError` line."""
    try:
        with torch.device("meta"):
            module = factory()
    except (RuntimeError, KeyError, TypeError, AttributeError, ValueError) as exc:
        raise CheckpointError(f"{ckpt}: its {what} does not fit: {first_line(exc)}") from None
    load_weights(module, weights, ckpt, what, assign=True)
    if any(t.is_meta for t in (*module.parameters(), *module.buffers())):
        raise CheckpointError(f"{ckpt}: its {what} lacks some weights")
    return module.eval()


def agent_from_state(state: dict[str, Any], ckpt: Path, device: str | torch.device = "cpu", idm: bool = False) -> Agent:
    """An :class:`Agent` from a checkpoint dict loaded onto ``device``; ``idm`` also rebuilds the bonus's
    attention IDM and requires that there is one (part-rnd, soft-rnd, feature-rnd, fixed-feature-rnd)."""
    device = torch.device(device)
    if not isinstance(state.get("policy"), dict) or not isinstance(state.get("config"), dict):
        raise CheckpointError(f"{ckpt}: not a training checkpoint (it holds no policy; a pretrained IDM?)")
    try:
        cfg = TrainConfig.from_dict(state["config"])
    except ConfigError as exc:
        raise CheckpointError(f"{ckpt}: its config does not read: {exc}") from None
    num_actions = state.get("identity", {}).get("num_actions")
    if not isinstance(num_actions, int) or num_actions < 1:
        raise CheckpointError(f"{ckpt}: its identity names no action count")
    policy = _assigned(lambda: PolicyNet(num_actions), state["policy"], ckpt, "policy").to(device)
    # A bf16 run plays in bf16 where this device has it natively, else in fp32 (emulated bf16 would be ~17x
    # slower on an AVX2 CPU, and the float32 weights are the same either way).
    precision = "fp32" if cfg.precision == "fp32" else resolve_precision("auto", device)
    agent = Agent(
        cfg=cfg,
        policy=use_precision(use_channels_last(policy, cfg.channels_last), precision),
        num_actions=num_actions,
        checkpoint=Path(ckpt),
        global_step=int(state.get("global_step", 0)),
        iteration=int(state.get("iteration", 0)),
        device=device,
    )
    if idm:
        bonus = state.get("bonus")
        if not isinstance(bonus, dict) or "idm" not in bonus:
            raise CheckpointError(
                f"{ckpt}: bonus {cfg.bonus!r} has no attention IDM (part-rnd, soft-rnd and feature-rnd runs have one)"
            )
        net = _assigned(lambda: AttentionIDM(num_actions, cfg.idm_input), bonus["idm"], ckpt, "attention IDM")
        agent.idm = use_precision(use_channels_last(net.to(device), cfg.channels_last), precision)
    return agent


def load_agent(path: str | Path, device: str | torch.device = "cpu", idm: bool = False) -> Agent:
    """The agent of a run directory (its newest good checkpoint) or of one checkpoint file."""
    state, ckpt = load_any(Path(path), map_location=torch.device(device))
    return agent_from_state(state, ckpt, device, idm)


def load_checkpoint_agent(path: str | Path, device: str | torch.device = "cpu", idm: bool = False) -> Agent:
    """:func:`load_agent` for one checkpoint file exactly (no fallback to an older one)."""
    return agent_from_state(load_file(Path(path), map_location=torch.device(device)), Path(path), device, idm)


# -- acting ---------------------------------------------------------------------------------------------
def choose_actions(logits: torch.Tensor, greedy: bool, generator: torch.Generator | None = None) -> torch.Tensor:
    """The action rule: argmax of the policy's logits (``greedy``), else a sample from softmax(logits), as
    in training (``agent.ppo.act``), drawn from ``generator`` so a seed fixes it."""
    if not torch.isfinite(logits).all():
        raise CheckpointError("the policy's outputs are not finite (a damaged checkpoint?)")
    if greedy:
        return logits.argmax(dim=1)
    return torch.multinomial(torch.softmax(logits.float(), dim=1), 1, generator=generator).squeeze(1)


def episode_quota(episodes: int, num_envs: int) -> list[int]:
    """Episodes each env plays: ``episodes`` spread over ``num_envs``, the first envs taking one more."""
    return [episodes // num_envs + (i < episodes % num_envs) for i in range(num_envs)]


@dataclass
class Episode:
    env: int
    #: which of its env's episodes this was (0 = the first after the reset)
    index: int
    ret: float
    length: int
    #: (length + 1, 2) float: the agent's position in s_0 .. s_T (None where the env reports none)
    positions: np.ndarray | None = None
    #: (length + 1,) int: the room of each of them (None for games without rooms)
    rooms: np.ndarray | None = None
    #: (length,) int: a_0 .. a_{T-1} (only with ``record_actions``)
    actions: np.ndarray | None = None


@dataclass
class Playback:
    """What :func:`play` recorded."""

    episodes: list[Episode]
    protocol: dict[str, Any]
    #: visit counts of the counted episodes (every state s_0 .. s_T once), None without positions
    visits: VisitCounts | None = None
    #: (T, 160, 160, 3) uint8: the RGB frames s_0 .. s_{T-1} of env 0's first episode (``record_video``)
    frames: np.ndarray | None = None
    #: (T, 7, 7) float: the IDM's attention logits m (Eq. 10) of each of those frames (``video_attention``)
    attention: np.ndarray | None = None
    #: the sampled transitions: ``{"actions": (K,), "gray84": {"obs", "next_obs"}, "rgb160": {...}}``
    transitions: dict[str, Any] | None = None
    #: transitions (within an episode) the sample was drawn from
    transitions_seen: int = 0
    #: room -> the first RGB frame (160, 160, 3) seen in it (``room_frames``)
    room_frames: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def returns(self) -> np.ndarray:
        return np.array([e.ret for e in self.episodes], dtype=np.float64)

    @property
    def lengths(self) -> np.ndarray:
        return np.array([e.length for e in self.episodes], dtype=np.int64)

    @property
    def has_positions(self) -> bool:
        return self.visits is not None


class _Reservoir:
    """A uniform sample of exactly ``size`` items from a stream of unknown length (Vitter's Algorithm R):
    item j (0-based) enters when j < size, else replaces slot r ~ U{0..j} when r < size. Deterministic for
    a given stream and seed, and it holds ``size`` transitions only, never all of them (10 episodes of
    Seaquest in RGB would be ~3 GB)."""

    def __init__(self, size: int, views: tuple[str, ...], seed: int):
        self.size = size
        self.views = views
        self.rng = np.random.default_rng(seed)
        self.seen = 0
        self.actions = np.zeros(size, dtype=np.int64)
        self.obs: dict[str, np.ndarray] = {}
        self.next_obs: dict[str, np.ndarray] = {}

    def add(self, obs: dict[str, np.ndarray], action: int, next_obs: dict[str, np.ndarray]) -> None:
        j = self.seen
        self.seen += 1
        if j < self.size:
            slot = j
        else:
            slot = int(self.rng.integers(0, j + 1))
            if slot >= self.size:
                return
        for view in self.views:
            if view not in self.obs:
                self.obs[view] = np.zeros((self.size, *obs[view].shape), dtype=np.uint8)
                self.next_obs[view] = np.zeros_like(self.obs[view])
            self.obs[view][slot] = obs[view]
            self.next_obs[view][slot] = next_obs[view]
        self.actions[slot] = action

    def result(self) -> dict[str, Any]:
        kept = min(self.seen, self.size)
        out: dict[str, Any] = {"actions": torch.from_numpy(self.actions[:kept].copy())}
        for view in self.views:
            if view in self.obs:
                out[view] = {
                    "obs": torch.from_numpy(self.obs[view][:kept].copy()),
                    "next_obs": torch.from_numpy(self.next_obs[view][:kept].copy()),
                }
        return out


def _positions(env: VecEnv) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The agent's position (and room) right after a reset, where the env can say it (SpriteMaze and the RAM
    backend have ``positions()``; step infos report the rest)."""
    if not hasattr(env, "positions"):
        return None, None
    got = env.positions()
    if isinstance(got, tuple):
        pos, room = got
        return np.asarray(pos, np.float64), (np.asarray(room, np.int64) if getattr(env, "has_rooms", False) else None)
    return np.asarray(got, np.float64), None


def protocol_of(cfg: TrainConfig, env: VecEnv, greedy: bool, seed: int, quota: list[int]) -> dict[str, Any]:
    """The settings an evaluation ran under, for its report."""
    maze = cfg.game == "SpriteMaze"
    return {
        "game": cfg.game,
        "env_backend": "SpriteMaze" if maze else cfg.env_backend,
        # SpriteMaze's moves are deterministic: it has no sticky actions
        "sticky_action_prob": None if maze else cfg.sticky_action_prob,
        "frame_skip": None if maze else cfg.frame_skip,
        "max_episode_steps": cfg.max_episode_steps,
        "rewards": "raw game score (unclipped)",
        "actions": "greedy (argmax of the policy)" if greedy else "sampled from the policy (as in training)",
        "greedy": greedy,
        "seed": seed,
        "num_envs": len(quota),
        "episodes_per_env": quota,
        "episode_rule": "each env plays a fixed quota of its first episodes after a seeded reset; "
        "episodes past the quota are not counted (no bias toward short episodes)",
        "env": env.settings(),
    }


@torch.no_grad()
def play(
    agent: Agent,
    episodes: int,
    *,
    greedy: bool = False,
    seed: int = 0,
    num_envs: int | None = None,
    record_video: bool = False,
    video_attention: bool = False,
    transitions: int = 0,
    transition_views: tuple[str, ...] = (),
    transition_seed: int = 0,
    room_frames: bool = False,
    record_actions: bool = False,
    progress: bool = True,
    desc: str = "episodes",
) -> Playback:
    """Play ``episodes`` full episodes of ``agent`` under its training protocol (see the module docstring).

    ``num_envs`` envs run side by side (default: up to 8). Each step, for the counted episodes only:

    - ``record_video``: env 0's RGB frame of s_t, for its first episode (and, ``video_attention``, the
      IDM's attention logits m of s_t, Eq. 10, from the IDM's own view of it);
    - ``transitions`` > 0: the triples (o_t, a_t, o_{t+1}) of steps that did not end an episode (the next
      observation of one that did is the reset frame, which a_t did not cause), in each IDM view of
      ``transition_views`` (``gray84``: the newest 84x84 gray frame; ``rgb160``: ``env.rgb()``), of which
      a uniform sample of ``transitions`` is kept, drawn with ``transition_seed``;
    - positions and rooms from the step info, where the env reports them (SpriteMaze, ``--env-backend
      ram``), into each episode and into the visit counts;
    - ``room_frames``: the first RGB frame seen in each room.
    """
    cfg = agent.cfg
    if episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    num_envs = min(episodes, num_envs or 8)
    check_seed("seed", seed, num_envs)
    for view in transition_views:
        if view not in VIEWS:
            raise ValueError(f"unknown IDM view {view!r}; expected one of {VIEWS}")
    idm = agent.idm
    if video_attention and idm is None:
        raise CheckpointError(f"{agent.checkpoint}: bonus {cfg.bonus!r} has no attention IDM to draw")
    rgb_each_step = (
        record_video or room_frames or "rgb160" in transition_views or (video_attention and idm.input_kind == "rgb160")
    )
    # The env as in training; RGB frames also where the training env had none (the gray frames are then made
    # from RGB with OpenCV, on average within one gray level of ALE's own: envs/atari.py).
    env = make_env(dataclasses.replace(cfg, num_envs=num_envs), with_rgb=needs_rgb(cfg) or rgb_each_step)
    quota = episode_quota(episodes, num_envs)
    device = agent.device
    generator = torch.Generator(device=device)
    generator.manual_seed(seed)
    reservoir = _Reservoir(transitions, tuple(transition_views), transition_seed) if transitions else None

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=desc, unit="episode", dynamic_ncols=True, leave=False)
    try:
        obs = env.reset(seed=seed)
        rgb = env.rgb().copy() if rgb_each_step else None
        pos0, room0 = _positions(env)
        has_positions: bool | None = None if pos0 is None else True
        track_rooms = room0 is not None  # games with rooms (envs that report them and say they have them)
        visits = VisitCounts.for_env(env)
        played = np.zeros(num_envs, dtype=np.int64)
        ep_return = np.zeros(num_envs, dtype=np.float64)
        ep_length = np.zeros(num_envs, dtype=np.int64)
        trajectories: list[list[np.ndarray]] = [[] if pos0 is None else [pos0[i]] for i in range(num_envs)]
        trajectory_rooms: list[list[int]] = [[] if room0 is None else [int(room0[i])] for i in range(num_envs)]
        actions_taken: list[list[int]] = [[] for _ in range(num_envs)]
        finished: list[Episode] = []
        frames: list[np.ndarray] = []
        attention: list[np.ndarray] = []
        seen_rooms: dict[int, np.ndarray] = {}
        if room_frames and room0 is not None:
            seen_rooms[int(room0[0])] = rgb[0].transpose(1, 2, 0).copy()
        elif room_frames and rgb is not None:
            seen_rooms[0] = rgb[0].transpose(1, 2, 0).copy()

        while (played < quota).any():
            counted = played < quota
            if record_video and played[0] == 0:
                frames.append(rgb[0].transpose(1, 2, 0).copy())
                if video_attention:
                    view = torch.from_numpy(rgb[:1] if idm.input_kind == "rgb160" else obs[:1, -1:]).to(device)
                    attention.append(idm.attention_map(view)[0].float().cpu().numpy())
            logits, _, _ = agent.policy(torch.from_numpy(obs).to(device))
            action = choose_actions(logits, greedy, generator).cpu().numpy()
            next_obs, reward, terminated, truncated, info = env.step(action)
            done = np.logical_or(terminated, truncated)
            next_rgb = env.rgb().copy() if rgb_each_step else None
            ep_return += reward
            ep_length += 1
            if record_actions:
                for i in np.flatnonzero(counted):
                    actions_taken[i].append(int(action[i]))

            if reservoir is not None:
                for i in np.flatnonzero(counted & ~done):
                    views_t, views_next = {}, {}
                    if "gray84" in reservoir.views:
                        views_t["gray84"], views_next["gray84"] = obs[i, -1:], next_obs[i, -1:]
                    if "rgb160" in reservoir.views:
                        views_t["rgb160"], views_next["rgb160"] = rgb[i], next_rgb[i]
                    reservoir.add(views_t, int(action[i]), views_next)

            if has_positions is None:
                has_positions = "position" in info
            if has_positions:
                reached = np.asarray(info.get("final_position", info["position"]), np.float64)
                reached_room = info.get("final_room", info.get("room")) if track_rooms else None
                for i in range(num_envs):
                    trajectories[i].append(reached[i])
                    if reached_room is not None:
                        trajectory_rooms[i].append(int(reached_room[i]))
                if room_frames and track_rooms:
                    for i, room in enumerate(np.asarray(info["room"]).tolist()):
                        if room not in seen_rooms:
                            seen_rooms[room] = next_rgb[i].transpose(1, 2, 0).copy()

            for i in np.flatnonzero(done):
                if counted[i]:
                    positions = np.asarray(trajectories[i], np.float64) if has_positions else None
                    rooms = np.asarray(trajectory_rooms[i], np.int64) if trajectory_rooms[i] else None
                    finished.append(
                        Episode(
                            env=int(i),
                            index=int(played[i]),
                            ret=float(ep_return[i]),
                            length=int(ep_length[i]),
                            positions=positions,
                            rooms=rooms,
                            actions=np.asarray(actions_taken[i], np.int64) if record_actions else None,
                        )
                    )
                    if positions is not None:
                        visits.update(
                            {"position": positions, **({"room": rooms} if rooms is not None else {})},
                            np.zeros(len(positions), dtype=bool),
                        )
                    played[i] += 1
                    if bar is not None:
                        bar.update(1)
                ep_return[i], ep_length[i] = 0.0, 0
                actions_taken[i] = []
                # the new episode's first state, s_0 (same-step autoreset)
                trajectories[i] = [np.asarray(info["position"][i], np.float64)] if has_positions else []
                trajectory_rooms[i] = [int(info["room"][i])] if has_positions and track_rooms else []
            obs, rgb = next_obs, next_rgb
        protocol = protocol_of(cfg, env, greedy, seed, quota)
    finally:
        if bar is not None:
            bar.close()
        env.close()

    finished.sort(key=lambda e: (e.env, e.index))
    out = Playback(episodes=finished, protocol=protocol, visits=visits if has_positions else None)
    if record_video:
        out.frames = np.stack(frames)
        out.attention = np.stack(attention) if video_attention else None
    if reservoir is not None:
        out.transitions = reservoir.result()
        out.transitions_seen = reservoir.seen
        if reservoir.seen < transitions:
            print(
                f"partaware: warning: {episodes} episodes gave only {reservoir.seen} transitions, "
                f"fewer than the {transitions} asked for; all of them are used",
                file=sys.stderr,
            )
    out.room_frames = seen_rooms
    return out
