"""Full episodes of a trained agent under the run's own protocol, and what they record.

The protocol is the training one (docs/protocol.md, Environment protocol): the env is built by
``envs.make_env`` from the run's config, so the sticky actions (``sticky_action_prob``, ALE's
per-frame ``repeat_action_probability``), the frame skip and the episode cap (``max_episode_steps``
agent steps: the run's ``protocol``, ``rnd`` or ``dopamine``) are those the agent was trained under, and
rewards are the raw game scores (the learner clipped them; nothing here does). The agent acts by its
family's rule (:meth:`.agent.Agent.act`): PPO samples its policy, as in training, or takes the argmax
(``greedy``); Rainbow is epsilon-greedy at ``epsilon_eval`` (0.001), as Dopamine evaluates, or at epsilon 0
(``greedy``).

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
from typing import Any

import numpy as np
import torch

from ..bonus.registry import needs_rgb
from ..checks import check_seed
from ..config import TrainConfig
from ..envs import ReportsPositions, VecEnv, env_kind, geometry_of, make_env
from ..errors import CheckpointError, ConfigError
from ..metrics import VisitCounts
from .agent import Agent
from .sample import Reservoir

#: the IDM views a transition can be recorded in (bonus/idm_input.py ``IDMInputs``)
VIEWS = ("gray84", "rgb160")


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


def _positions(env: VecEnv) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The agent's position (and room, for games with rooms) right after a reset, where the env reports
    positions (``envs.ReportsPositions``; step infos report the rest)."""
    if not isinstance(env, ReportsPositions):
        return None, None
    pos, room = env.positions()
    return np.asarray(pos, np.float64), (np.asarray(room, np.int64) if geometry_of(env).has_rooms else None)


def action_rule(cfg: TrainConfig, greedy: bool) -> tuple[str, float | None]:
    """How the agent of ``cfg`` acts, in words, and its epsilon (None for PPO, which samples its policy)."""
    if cfg.agent == "rainbow":
        epsilon = 0.0 if greedy else float(cfg.epsilon_eval)
        if greedy:
            return "greedy (argmax of the Q-values, epsilon 0)", epsilon
        return f"epsilon-greedy in the Q-values, epsilon {epsilon:g} (epsilon_eval, as Dopamine evaluates)", epsilon
    return ("greedy (argmax of the policy)" if greedy else "sampled from the policy (as in training)"), None


def protocol_of(cfg: TrainConfig, env: VecEnv, greedy: bool, seed: int, quota: list[int]) -> dict[str, Any]:
    """The settings an evaluation ran under, for its report."""
    kind = env_kind(cfg)
    ale = kind.uses_ale_settings  # SpriteMaze's moves are deterministic: it has no sticky actions
    actions, epsilon = action_rule(cfg, greedy)
    return {
        "game": cfg.game,
        "agent": cfg.agent,
        "protocol": cfg.protocol,
        "env_backend": cfg.env_backend if ale else kind.name,
        "sticky_action_prob": cfg.sticky_action_prob if ale else None,
        "frame_skip": cfg.frame_skip if ale else None,
        "max_episode_steps": cfg.max_episode_steps,
        "rewards": "raw game score (unclipped)",
        "actions": actions,
        "epsilon": epsilon,
        "greedy": greedy,
        "seed": seed,
        "num_envs": len(quota),
        "episodes_per_env": quota,
        "episode_rule": "each env plays a fixed quota of its first episodes after a seeded reset; "
        "episodes past the quota are not counted (no bias toward short episodes)",
        "env": env.settings(),
    }


@dataclass(frozen=True)
class PlayOptions:
    """What :func:`play` records besides the returns (see its docstring)."""

    greedy: bool = False
    seed: int = 0
    record_video: bool = False
    video_attention: bool = False
    transitions: int = 0
    transition_views: tuple[str, ...] = ()
    transition_seed: int = 0
    room_frames: bool = False
    record_actions: bool = False


class _Player:
    """One :func:`play`: the env, the per-env episode state, and what is being recorded."""

    def __init__(self, agent: Agent, episodes: int, num_envs: int, opts: PlayOptions) -> None:
        self.agent, self.opts, self.num_envs = agent, opts, num_envs
        idm = agent.idm
        if opts.video_attention and idm is None:
            raise CheckpointError(f"{agent.checkpoint}: bonus {agent.cfg.bonus!r} has no attention IDM to draw")
        self.rgb_each_step = (
            opts.record_video
            or opts.room_frames
            or "rgb160" in opts.transition_views
            or (opts.video_attention and idm.input_kind == "rgb160")
        )
        # The env as in training; RGB frames also where the training env had none (the gray frames are then
        # made from RGB with OpenCV, on average within one gray level of ALE's own: envs/atari.py).
        cfg = agent.cfg
        with_rgb = needs_rgb(cfg) or self.rgb_each_step
        self.env = make_env(dataclasses.replace(cfg, num_envs=num_envs), with_rgb=with_rgb)
        self.quota = episode_quota(episodes, num_envs)
        self.generator = torch.Generator(device=agent.device)
        self.generator.manual_seed(opts.seed)
        self.reservoir = (
            Reservoir(opts.transitions, tuple(opts.transition_views), opts.transition_seed)
            if opts.transitions
            else None
        )
        self.finished: list[Episode] = []
        self.frames: list[np.ndarray] = []
        self.attention: list[np.ndarray] = []
        self.seen_rooms: dict[int, np.ndarray] = {}
        self.on_episode: Any = None

    def reset(self) -> None:
        """The seeded reset, and each env's first state s_0."""
        n = self.num_envs
        self.obs = self.env.reset(seed=self.opts.seed)
        self.rgb = self.env.rgb().copy() if self.rgb_each_step else None
        pos0, room0 = _positions(self.env)
        self.has_positions: bool | None = None if pos0 is None else True
        self.track_rooms = room0 is not None  # games with rooms (envs that report them and say they have them)
        geometry = geometry_of(self.env)
        self.visits = VisitCounts(geometry.visit_bin, geometry.extent)
        self.played = np.zeros(n, dtype=np.int64)
        self.ep_return = np.zeros(n, dtype=np.float64)
        self.ep_length = np.zeros(n, dtype=np.int64)
        self.trajectories: list[list[np.ndarray]] = [[] if pos0 is None else [pos0[i]] for i in range(n)]
        self.trajectory_rooms: list[list[int]] = [[] if room0 is None else [int(room0[i])] for i in range(n)]
        self.actions_taken: list[list[int]] = [[] for _ in range(n)]
        if self.opts.room_frames and room0 is not None:
            self.seen_rooms[int(room0[0])] = self.rgb[0].transpose(1, 2, 0).copy()
        elif self.opts.room_frames and self.rgb is not None:
            self.seen_rooms[0] = self.rgb[0].transpose(1, 2, 0).copy()

    def done(self) -> bool:
        return not (self.played < self.quota).any()

    def step(self) -> None:
        """One step of every env; what it recorded goes to the counted episodes only."""
        opts, agent = self.opts, self.agent
        counted = self.played < self.quota
        if opts.record_video and self.played[0] == 0:
            self._record_frame()
        action = agent.act(torch.from_numpy(self.obs).to(agent.device), opts.greedy, self.generator).cpu().numpy()
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        done = np.logical_or(terminated, truncated)
        next_rgb = self.env.rgb().copy() if self.rgb_each_step else None
        self.ep_return += reward
        self.ep_length += 1
        if opts.record_actions:
            for i in np.flatnonzero(counted):
                self.actions_taken[i].append(int(action[i]))
        if self.reservoir is not None:
            self._sample(action, next_obs, next_rgb, counted & ~done)
        if self.has_positions is None:
            self.has_positions = "position" in info
        if self.has_positions:
            self._record_positions(info, next_rgb)
        for i in np.flatnonzero(done):
            self._end_episode(int(i), bool(counted[i]), info)
        self.obs, self.rgb = next_obs, next_rgb

    def _record_frame(self) -> None:
        """Env 0's RGB frame of s_t (and the IDM's attention logits m of it, Eq. 10, from its own view)."""
        self.frames.append(self.rgb[0].transpose(1, 2, 0).copy())
        if self.opts.video_attention:
            idm = self.agent.idm
            view = self.rgb[:1] if idm.input_kind == "rgb160" else self.obs[:1, -1:]
            self.attention.append(
                idm.attention_map(torch.from_numpy(view).to(self.agent.device))[0].float().cpu().numpy()
            )

    def _sample(self, action: np.ndarray, next_obs: np.ndarray, next_rgb: np.ndarray | None, rows: np.ndarray) -> None:
        """Offer the transitions of ``rows`` (counted, within an episode) to the sample, in each IDM view."""
        views = self.reservoir.views
        for i in np.flatnonzero(rows):
            views_t, views_next = {}, {}
            if "gray84" in views:
                views_t["gray84"], views_next["gray84"] = self.obs[i, -1:], next_obs[i, -1:]
            if "rgb160" in views:
                views_t["rgb160"], views_next["rgb160"] = self.rgb[i], next_rgb[i]
            self.reservoir.add(views_t, int(action[i]), views_next)

    def _record_positions(self, info: dict[str, Any], next_rgb: np.ndarray | None) -> None:
        """The state each env reached (the last one of an episode that ended), and the first frame of a room."""
        reached = np.asarray(info.get("final_position", info["position"]), np.float64)
        reached_room = info.get("final_room", info.get("room")) if self.track_rooms else None
        for i in range(self.num_envs):
            self.trajectories[i].append(reached[i])
            if reached_room is not None:
                self.trajectory_rooms[i].append(int(reached_room[i]))
        if self.opts.room_frames and self.track_rooms:
            for i, room in enumerate(np.asarray(info["room"]).tolist()):
                if room not in self.seen_rooms:
                    self.seen_rooms[room] = next_rgb[i].transpose(1, 2, 0).copy()

    def _end_episode(self, i: int, counted: bool, info: dict[str, Any]) -> None:
        """Env ``i``'s episode ended: keep it if it counts, and start the next one's record from its s_0."""
        if counted:
            positions = np.asarray(self.trajectories[i], np.float64) if self.has_positions else None
            rooms = np.asarray(self.trajectory_rooms[i], np.int64) if self.trajectory_rooms[i] else None
            actions = np.asarray(self.actions_taken[i], np.int64) if self.opts.record_actions else None
            episode = Episode(i, int(self.played[i]), float(self.ep_return[i]), int(self.ep_length[i]),
                              positions=positions, rooms=rooms, actions=actions)  # fmt: skip
            self.finished.append(episode)
            if positions is not None:
                self.visits.update(
                    {"position": positions, **({"room": rooms} if rooms is not None else {})},
                    np.zeros(len(positions), dtype=bool),
                )
            self.played[i] += 1
            if self.on_episode is not None:
                self.on_episode()
        self.ep_return[i], self.ep_length[i] = 0.0, 0
        self.actions_taken[i] = []
        # the new episode's first state, s_0 (same-step autoreset)
        self.trajectories[i] = [np.asarray(info["position"][i], np.float64)] if self.has_positions else []
        self.trajectory_rooms[i] = [int(info["room"][i])] if self.has_positions and self.track_rooms else []

    def result(self, protocol: dict[str, Any]) -> Playback:
        self.finished.sort(key=lambda e: (e.env, e.index))
        out = Playback(episodes=self.finished, protocol=protocol, visits=self.visits if self.has_positions else None)
        if self.opts.record_video:
            out.frames = np.stack(self.frames)
            out.attention = np.stack(self.attention) if self.opts.video_attention else None
        if self.reservoir is not None:
            out.transitions = self.reservoir.result()
            out.transitions_seen = self.reservoir.seen
        out.room_frames = self.seen_rooms
        return out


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
    if episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    num_envs = min(episodes, num_envs or 8)
    check_seed("seed", seed, num_envs)
    for view in transition_views:
        if view not in VIEWS:
            raise ValueError(f"unknown IDM view {view!r}; expected one of {VIEWS}")
    opts = PlayOptions(greedy, seed, record_video, video_attention, transitions, tuple(transition_views),
                       transition_seed, room_frames, record_actions)  # fmt: skip
    player = _Player(agent, episodes, num_envs, opts)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=desc, unit="episode", dynamic_ncols=True, leave=False)
        player.on_episode = lambda: bar.update(1)
    try:
        player.reset()
        while not player.done():
            player.step()
        protocol = protocol_of(agent.cfg, player.env, greedy, seed, player.quota)
    finally:
        if bar is not None:
            bar.close()
        player.env.close()
    out = player.result(protocol)
    if player.reservoir is not None and player.reservoir.seen < transitions:
        print(
            f"partaware: warning: {episodes} episodes gave only {player.reservoir.seen} transitions, "
            f"fewer than the {transitions} asked for; all of them are used",
            file=sys.stderr,
        )
    return out
