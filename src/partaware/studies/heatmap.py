"""``partaware heatmap``: where the agents go: the paper's Fig. 14 and Fig. 13a.

- Fig. 14 (Seaquest "activity areas" of the RND agent and of the paper's agent): for each run, its visit
  counts (``metrics.VisitCounts``: how often the agent was in each 2x2-pixel bin of the 84x84 observation,
  per room; one bin per cell for SpriteMaze) drawn as a translucent, log-scaled heat map over a frame of
  the game, runs side by side. ``--source train`` reads the counts the trainer kept over the whole run
  (``visits.json``, which the PPO and the Rainbow trainer both write); ``--source eval`` plays episodes of
  the trained agent (``partaware.playback``: a PPO policy, or a Rainbow network epsilon-greedy at its
  ``epsilon_eval``) and counts those, or reads the visits of a JSON file written by ``partaware eval --json``.
- Fig. 13a (Montezuma's Revenge: the paths of the two agents in the first room): ``--trajectories K``
  plays K episodes of each run and draws the agent's path in one room as lines over that room's frame,
  in a second row.

Positions exist only where the env reports them: SpriteMaze, and ALE games trained with
``--env-backend ram`` (Seaquest, Qbert, Zaxxon, Hero, MontezumaRevenge: see envs/ram_positions.py). The default ALE
backend hides the RAM, so its runs have no ``visits.json``.

Coordinates: ALE positions are (y, x) in the pixels of the 84x84 observation, the same full screen that
the 160x160 RGB frame shows, so the heat map is laid over the frame on 84x84 axes. SpriteMaze positions
are maze cells, placed on the cells' pixels (``margin_px + cell * cell_px``) of the same picture.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from ..config import TrainConfig, load_json
from ..envs import geometry_of, has_rooms, make_env, reports_positions
from ..envs.ram_positions import RAM_LAYOUTS, positions_supported
from ..errors import ConfigError, UsageError
from ..fileio import save_figure_atomic
from ..games import kind, short_name
from ..loaders import VisitsFile, dataclass_model, read_json
from ..metrics import VISITS_FILE, VisitCounts
from ..playback import Episode, load_agent, play

OBS = 84.0


def no_positions(cfg: TrainConfig) -> str:
    """Why a run of ``cfg`` has no positions, and the advice that holds for its game: ``--env-backend ram``
    only where the RAM backend knows the game's position bytes (``envs.ram_positions``)."""
    if reports_positions(cfg):  # positions, but no counts written yet
        return f"the trainer writes {VISITS_FILE} with each checkpoint, and this run has not written one yet"
    if kind(cfg.game) != "ale":
        return f"its environment ({cfg.game}) reports no agent positions"
    ram_games = ", ".join(sorted(short_name(rom) for rom in RAM_LAYOUTS))
    if positions_supported(cfg.game):
        return (
            "its environment reports no agent positions (the default ALE backend hides the RAM); train with "
            "--env-backend ram to get visit counts"
        )
    return (
        f"{short_name(cfg.game)} reports no agent positions: the default ALE backend hides the RAM, and no RAM "
        f"address of the agent's position is known for it (--env-backend ram knows {ram_games}; SpriteMaze "
        "reports positions too)"
    )


class EvalFile(BaseModel):
    """What heatmap uses of a file written by ``partaware eval --json``."""

    config: dataclass_model(TrainConfig)  # type: ignore[valid-type]
    visits: VisitsFile | None
    global_step: int | None = None


EVAL_FILE = "a file of `partaware eval --json`"


@dataclasses.dataclass
class Geometry:
    """How a game's positions map onto the 84x84 picture: ``offset + (p + centre) * span / extent``."""

    offset: float = 0.0
    span: float = OBS
    extent: float = OBS
    centre: float = 0.0
    #: pixels between the drawn paths of successive episodes: paths on a grid of cells would hide each other
    spread: float = 0.0

    @classmethod
    def of(cls, env: Any) -> Geometry:
        geo = geometry_of(env)
        if geo.cells:  # cells (SpriteMaze's, of cell_px pixels, the maze centred with margin_px of wall)
            return cls(geo.offset, geo.span, geo.extent, 0.5, 0.12 * geo.cell_px)
        return cls(geo.offset, geo.span, geo.extent)

    def to_pixels(self, positions: np.ndarray) -> np.ndarray:
        return self.offset + (np.asarray(positions, np.float64) + self.centre) * self.span / self.extent

    def grid_extent(self, side: int, bin_size: float) -> tuple[float, float]:
        """Where a (side x side) grid of ``bin_size`` position units starts and ends, in picture pixels."""
        return self.offset, self.offset + side * bin_size * self.span / self.extent


@dataclasses.dataclass
class Panel:
    label: str
    cfg: TrainConfig
    visits: VisitCounts
    global_step: int | None
    episodes: list[Episode] = dataclasses.field(default_factory=list)
    room_frames: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)


def _read_eval(path: Path) -> tuple[EvalFile, TrainConfig]:
    """An eval JSON checked field by field, and its config built (ranges checked) from the values given."""
    data = read_json(path, EvalFile, what=EVAL_FILE)
    try:
        return data, TrainConfig.from_dict(data.config.model_dump(exclude_unset=True))
    except ConfigError as exc:
        raise ConfigError(f"{path}: field 'config': {exc}") from None


def _read_visits(run: Path) -> VisitsFile:
    return read_json(run / VISITS_FILE, VisitsFile, what="the run's visit counts")


def _label(cfg: TrainConfig) -> str:
    """The panel's name: game, method and seed; the method is the bonus for PPO, the family and bonus for another."""
    method = cfg.bonus if cfg.agent == "ppo" else f"{cfg.agent} {cfg.bonus}"
    return f"{short_name(cfg.game)} {method} s{cfg.seed}"


def check_inputs(runs: list[Path], source: str, trajectories: int, room: int | None = None) -> None:
    """Refuse, before anything is played, what cannot give a figure (one line each)."""
    for run in map(Path, runs):
        if run.suffix == ".json" and run.is_file():
            if source != "eval":
                raise UsageError(
                    f"{run}: an eval JSON is read with --source eval; --source train reads run directories"
                )
            if trajectories:
                raise UsageError(f"{run}: --trajectories plays the agent; give its run directory, not an eval JSON")
            data, cfg = _read_eval(run)
            if data.visits is None:
                raise ConfigError(f"{run}: no visit counts: {no_positions(cfg)}")
        elif source == "train":
            if not (run / "config.json").is_file():
                raise ConfigError(f"{run}: not a run directory (no config.json); --source train reads run directories")
            cfg = load_json(run / "config.json")
            if not (run / VISITS_FILE).exists():
                raise ConfigError(f"{run}: no visit counts ({VISITS_FILE}): {no_positions(cfg)}")
            _read_visits(run)  # checked here, before anything is played or written
        else:
            cfg = load_agent(run).cfg
        if trajectories and not reports_positions(cfg):
            raise ConfigError(f"{run}: no positions to draw: {no_positions(cfg)}")
        if source == "eval" and not reports_positions(cfg):
            raise ConfigError(f"{run}: no visit counts: {no_positions(cfg)}")
        if room and not has_rooms(cfg):
            raise UsageError(f"--room {room}: {cfg.game} has no rooms ({run})")


def collect(
    run: Path,
    source: str,
    episodes: int,
    trajectories: int,
    greedy: bool,
    seed: int,
    device: str,
    progress: bool,
) -> Panel:
    """One run's counts (and, with ``trajectories``, its played episodes)."""
    run = Path(run)
    if run.suffix == ".json" and run.is_file():
        data, cfg = _read_eval(run)
        if data.visits is None:
            raise ConfigError(f"{run}: no visit counts: {no_positions(cfg)}")
        return Panel(_label(cfg) + " (eval)", cfg, VisitCounts.from_state(data.visits.model_dump()), data.global_step)
    if source == "train":
        cfg = load_json(run / "config.json")
        visits = _read_visits(run)
        panel = Panel(_label(cfg), cfg, VisitCounts.from_state(visits.model_dump()), visits.global_step)
        if trajectories:
            agent = load_agent(run, device)
            pb = play(agent, trajectories, greedy=greedy, seed=seed, room_frames=True, progress=progress)
            panel.episodes, panel.room_frames = pb.episodes, pb.room_frames
        return panel
    agent = load_agent(run, device)
    pb = play(agent, max(episodes, trajectories), greedy=greedy, seed=seed, room_frames=True, progress=progress)
    if pb.visits is None:
        raise ConfigError(f"{run}: no visit counts: {no_positions(agent.cfg)}")
    visits = VisitCounts(pb.visits.bin_size, pb.visits.extent)
    for episode in pb.episodes[:episodes]:
        visits.update(
            {"position": episode.positions, **({"room": episode.rooms} if episode.rooms is not None else {})},
            np.zeros(len(episode.positions), dtype=bool),
        )
    return Panel(
        _label(agent.cfg) + f" ({episodes} eval episodes)",
        agent.cfg,
        visits,
        agent.global_step,
        pb.episodes[:trajectories],
        pb.room_frames,
    )


def background(cfg: TrainConfig, seed: int) -> tuple[np.ndarray, int, Geometry, bool]:
    """The game's frame after a seeded reset (160x160x3), its room, the position geometry, and whether the
    game has rooms."""
    env = make_env(dataclasses.replace(cfg, num_envs=1), with_rgb=True)
    try:
        env.reset(seed=seed)
        frame = env.rgb()[0].transpose(1, 2, 0).copy()
        room = 0
        with_rooms = geometry_of(env).has_rooms
        if with_rooms:
            room = int(env.positions().room[0])
        return frame, room, Geometry.of(env), with_rooms
    finally:
        env.close()


#: a move longer than this (84x84 pixels) within an episode is a respawn after a lost life, not a path
JUMP_PX = 16.0


def _segments(points: np.ndarray, keep: np.ndarray) -> list[np.ndarray]:
    """The runs of consecutive points where ``keep`` holds, cut where the agent jumps (a respawn)."""
    if len(points) > 1:
        jump = np.linalg.norm(np.diff(points, axis=0), axis=1) > JUMP_PX
        keep = keep.copy()
        cut = np.flatnonzero(jump) + 1  # a lone point at each cut ends the run before it
        points = np.insert(points, cut, np.nan, axis=0)
        keep = np.insert(keep, cut, False)
    out, start = [], None
    for i, k in enumerate([*keep.tolist(), False]):
        if k and start is None:
            start = i
        elif not k and start is not None:
            out.append(points[start:i])
            start = None
    return out


def heatmap_figure(
    runs: list[Path],
    out: Path,
    source: str = "train",
    room: int | None = None,
    episodes: int = 5,
    trajectories: int = 0,
    greedy: bool = False,
    seed: int = 0,
    device: str = "cpu",
    progress: bool = True,
) -> dict[str, Any]:
    """Draw the figure; returns what was drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not runs:
        raise UsageError("name at least one run")
    check_inputs(runs, source, trajectories, room)
    panels = [collect(run, source, episodes, trajectories, greedy, seed, device, progress) for run in runs]
    rows = 2 if trajectories else 1
    fig, axes = plt.subplots(rows, len(panels), figsize=(4.2 * len(panels), 4.4 * rows), squeeze=False)
    drawn = []
    for j, panel in enumerate(panels):
        frame, start_room, geo, with_rooms = background(panel.cfg, seed)
        shown = start_room if room is None else room
        frame, note = _room_frame(panel, frame, start_room, shown)
        entry = _draw_visits(fig, axes[0, j], panel, frame, shown, geo, with_rooms, note)
        if trajectories:
            entry["trajectories"] = _draw_trajectories(axes[1, j], panel, frame, shown, geo, with_rooms)
        drawn.append(entry)
    fig.suptitle(
        "activity areas: visit counts, log scale (Fig. 14)"
        + ("\nand trajectories (Fig. 13a)" if trajectories else "")
        + f"\nsource: {'the training run' if source == 'train' else 'evaluation episodes'}",
        fontsize=10,
    )
    fig.tight_layout()
    save_figure_atomic(fig, Path(out))
    plt.close(fig)
    return {"out": str(out), "source": source, "panels": drawn}


def _room_frame(panel: Panel, frame: np.ndarray, start_room: int, shown: int) -> tuple[np.ndarray, str]:
    """The background of room ``shown``: the reset frame for the start room, else the first frame seen in it
    (a plain one, said in the title, where none was seen)."""
    if shown == start_room:
        return frame, ""
    if shown in panel.room_frames:
        return panel.room_frames[shown], ""
    return np.full_like(frame, 90), f" (no frame of room {shown} seen: plain background)"


def _draw_visits(
    fig: Any, ax: Any, panel: Panel, frame: np.ndarray, shown: int, geo: Geometry, with_rooms: bool, note: str
) -> dict[str, Any]:
    """The visit counts of room ``shown`` as a log-scaled heat map over its frame; returns the panel's entry."""
    from matplotlib.colors import LogNorm

    grid = panel.visits.grid(shown) if with_rooms else panel.visits.grid(0)
    x0, x1 = geo.grid_extent(grid.shape[0], panel.visits.bin_size)
    ax.imshow(frame, extent=(0, OBS, OBS, 0), interpolation="nearest")
    total = int(grid.sum())
    if total:
        im = ax.imshow(
            np.ma.masked_equal(grid, 0),
            extent=(x0, x1, x1, x0),
            cmap="autumn",  # red to yellow: seen on Seaquest's blue water and Montezuma's black rooms alike
            alpha=0.75,
            norm=LogNorm(vmin=1, vmax=max(2, int(grid.max()))),
            interpolation="nearest",
        )
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="visits (log scale)")
    else:
        note += " (no visits in this room)"
    _frame_axes(ax)
    step = "" if panel.global_step is None else f", step {panel.global_step:,}"
    where = f", room {shown}" if with_rooms else ""
    ax.set_title(f"{panel.label}\n{total:,} visits{where}{step}{note}", fontsize=9)
    return {
        "label": panel.label,
        "game": panel.cfg.game,
        "agent": panel.cfg.agent,
        "bonus": panel.cfg.bonus,
        "room": shown,
        "visits": total,
    }


def _draw_trajectories(ax: Any, panel: Panel, frame: np.ndarray, shown: int, geo: Geometry, with_rooms: bool) -> int:
    """The played episodes' paths through room ``shown`` over its frame (Fig. 13a); returns how many."""
    import matplotlib.pyplot as plt

    ax.imshow(frame, extent=(0, OBS, OBS, 0), interpolation="nearest")
    colours = plt.get_cmap("tab10")
    for k, episode in enumerate(panel.episodes):
        pts = geo.to_pixels(episode.positions) + (k - (len(panel.episodes) - 1) / 2) * geo.spread
        keep = np.ones(len(pts), bool) if episode.rooms is None else episode.rooms == shown
        for n, seg in enumerate(_segments(pts, keep)):
            label = f"episode {k + 1}: return {episode.ret:g}" if n == 0 else None
            ax.plot(seg[:, 1], seg[:, 0], "-", color=colours(k % 10), lw=1.4, alpha=0.85, label=label)
            ax.plot(seg[0, 1], seg[0, 0], "o", color=colours(k % 10), ms=4)
            if len(seg) > 1:  # an arrowhead where the path leaves the picture or the episode ends
                ax.annotate(
                    "",
                    xy=(seg[-1, 1], seg[-1, 0]),
                    xytext=(seg[-2, 1], seg[-2, 0]),
                    arrowprops=dict(arrowstyle="-|>", color=colours(k % 10), lw=1.4),
                )
    _frame_axes(ax)
    where = f", room {shown}" if with_rooms else ""
    ax.set_title(f"{panel.label}: {len(panel.episodes)} trajectories{where}", fontsize=9)
    if panel.episodes:
        ax.legend(fontsize=7, loc="lower right", framealpha=0.7)
    return len(panel.episodes)


def _frame_axes(ax: Any) -> None:
    """Axes on the 84x84 picture, y down, without ticks."""
    ax.set_xlim(0, OBS)
    ax.set_ylim(OBS, 0)
    ax.set_xticks([])
    ax.set_yticks([])
