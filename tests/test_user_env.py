"""A user's own environment: a gymnasium env written here trains from the CLI, resumes and plays in eval;
what the adapter cannot take is refused in one line; every ALE spelling of a game is the same game."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import gymnasium
import numpy as np
import pytest

from conftest import FakeVecEnv, tiny_flags
from partaware import games
from partaware.config import TrainConfig
from partaware.envs import (
    KINDS,
    HasGeometry,
    Positions,
    ReportsPositions,
    SavesState,
    check_env,
    env_kind,
    geometry_of,
    make_env,
    reports_positions,
)
from partaware.envs.maze import SpriteMazeVecEnv
from partaware.errors import ConfigError

#: The user's module: a bright block walking over a dark floor; the right edge pays 1 and ends the episode.
USER_MODULE = textwrap.dedent(
    '''
    import gymnasium
    import numpy as np


    class Walk(gymnasium.Env):
        """A 30x40 RGB picture; actions 0 stay, 1 left, 2 right. Discrete's n is a numpy integer, as always."""

        def __init__(self, obs="uint8", actions="discrete"):
            self.obs = obs
            self.action_space = (
                gymnasium.spaces.Discrete(np.int64(3))
                if actions == "discrete"
                else gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
            )
            high = {"uint8": 255, "float01": 1.0, "float-unbounded": np.inf, "lying": 255}[obs]
            dtype = np.uint8 if obs in ("uint8", "lying") else np.float32
            self.observation_space = gymnasium.spaces.Box(0, high, (30, 40, 3), dtype)
            self.x = 0

        def frame(self):
            img = np.full((30, 40, 3), 20, dtype=np.uint8)
            img[10:20, self.x : self.x + 4] = (250, 200, 90)
            return img if self.obs == "uint8" else img.astype(np.float32) / 255.0  # "lying": floats, space uint8

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.x = int(self.np_random.integers(0, 20))
            return self.frame(), {}

        def step(self, action):
            self.x = int(np.clip(self.x + (0, -2, 2)[int(action)], 0, 36))
            done = self.x >= 36
            return self.frame(), float(done), done, False, {}


    def make():
        return Walk()


    def make_float01():
        return Walk(obs="float01")


    def make_float_unbounded():
        return Walk(obs="float-unbounded")


    def make_lying():
        return Walk(obs="lying")


    def make_box_actions():
        return Walk(actions="box")


    def make_vector(num_envs):
        return gymnasium.vector.SyncVectorEnv(
            [make] * num_envs, autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP
        )


    def make_vector_next_step():
        return gymnasium.vector.SyncVectorEnv([make, make])


    if "userwalk/Walk-v0" not in gymnasium.registry:
        gymnasium.register(id="userwalk/Walk-v0", entry_point=make)
    '''
)


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """``userwalk`` importable in this process (sys.path) and in child processes (PYTHONPATH)."""
    folder = tmp_path / "usermods"
    folder.mkdir()
    (folder / "userwalk.py").write_text(USER_MODULE)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(folder), os.environ.get("PYTHONPATH", "")]))
    yield folder
    sys.modules.pop("userwalk", None)


def _cfg(game: str, **changes) -> TrainConfig:
    return TrainConfig(game=game, num_envs=2, max_episode_steps=50, **changes)


def _one_line_error(game: str, match: str) -> str:
    with pytest.raises(ConfigError, match=match) as info:
        make_env(_cfg(game)).close()
    assert "\n" not in str(info.value)
    return str(info.value)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "partaware.cli", *args], capture_output=True, text=True, timeout=600, env=os.environ
    )


# -- the adapter ------------------------------------------------------------------------------------------
def test_user_env_follows_the_vec_env_protocol(user_module):
    env = make_env(_cfg("userwalk:make"), with_rgb=True)
    assert type(env.num_actions) is int and env.num_actions == 3  # np.int64 in gymnasium's Discrete
    obs = env.reset(seed=4)
    assert obs.shape == (2, 4, 84, 84) and obs.dtype == np.uint8
    assert (obs[:, :3] == 0).all() and obs[:, -1].max() > 150  # a reset clears the older frames; the block shows
    assert env.rgb().shape == (2, 3, 160, 160) and env.rgb().dtype == np.uint8
    again = make_env(_cfg("userwalk:make"))
    assert np.array_equal(again.reset(seed=4), obs)  # env i is reset with seed + i
    ended = False
    for _ in range(30):  # walking right ends every episode within 18 steps
        obs, reward, terminated, truncated, info = env.step(np.array([2, 2]))
        assert reward.dtype == np.float32 and obs.dtype == np.uint8
        if terminated.any():
            ended = True
            i = int(np.flatnonzero(terminated)[0])
            assert reward[i] == 1.0
            assert (obs[i, :3] == 0).all() and not (info["final_obs"][i, :3] == 0).all()  # same-step autoreset
    assert ended
    settings = env.settings()
    json.dumps(settings)
    assert settings["backend"] == "gymnasium" and settings["num_actions"] == 3
    env.close()
    again.close()


def test_float_images_in_0_1_are_scaled_not_blanked(user_module):
    as_uint8, as_float = make_env(_cfg("userwalk:make")), make_env(_cfg("userwalk:make_float01"))
    # the same picture given as uint8 and as float in [0, 1]: the same frames (a cast would be all zeros)
    assert np.array_equal(as_uint8.reset(seed=1), as_float.reset(seed=1))
    assert as_float.settings()["observation_to_uint8"].startswith("float [0, 1]")


def test_what_the_adapter_cannot_take_is_refused_in_one_line(user_module):
    _one_line_error("userwalk:make_float_unbounded", r"float image must declare its range")
    with pytest.raises(ConfigError, match="dtype float32, not the declared uint8"):
        make_env(_cfg("userwalk:make_lying")).reset(seed=0)
    _one_line_error("userwalk:make_box_actions", r"action space Box.* is not Discrete")
    _one_line_error("CartPole-v1", r"observation shape \(4,\) is not an image")
    _one_line_error("userwalk:no_such_factory", r"has no callable 'no_such_factory'")
    _one_line_error("no_such_module_xyz:make", r"cannot import 'no_such_module_xyz'")
    _one_line_error("userwalk:make_vector_next_step", r"SAME_STEP")


def test_a_vector_env_factory_and_a_registered_id_are_taken(user_module):
    vec = make_env(_cfg("userwalk:make_vector"))  # a factory with num_envs gets the config's
    assert vec.reset(seed=0).shape == (2, 4, 84, 84) and vec.settings()["vector_env"]
    for _ in range(25):
        obs, _, terminated, _, info = vec.step(np.array([2, 2]))
        if terminated.any():
            i = int(np.flatnonzero(terminated)[0])
            assert (obs[i, :3] == 0).all() and info["final_obs"][i, -1].max() > 150
    vec.close()
    # gymnasium's own "module:Id" form imports the module that registers the id
    check_env(_cfg("userwalk:userwalk/Walk-v0"))
    registered = make_env(_cfg("userwalk:userwalk/Walk-v0"))
    assert registered.num_actions == 3 and registered.reset(seed=0).shape == (2, 4, 84, 84)
    with pytest.raises(ConfigError, match="no gymnasium env 'nobody/Nothing-v0' is registered"):
        check_env(_cfg("nobody/Nothing-v0"))


def test_ram_backend_is_refused_for_a_user_env(user_module):
    with pytest.raises(ConfigError, match="--env-backend ram reads ALE's RAM"):
        check_env(_cfg("userwalk:make", env_backend="ram"))


# -- from the CLI -------------------------------------------------------------------------------------------
def test_user_env_trains_resumes_and_plays_from_the_cli(user_module, tmp_path):
    run = tmp_path / "run"
    flags = [*tiny_flags(total_steps=64, checkpoint_every=1), "--bonus", "rnd", "--run-dir", str(run)]
    first = _cli("train", "--game", "userwalk:make", *flags)
    assert first.returncode == 0, first.stderr
    config = json.loads((run / "config.json").read_text())
    assert config["game"] == "userwalk:make"
    resumed = _cli("train", "--resume", str(run), "--total-steps", "128", "--no-progress")
    assert resumed.returncode == 0, resumed.stderr
    import torch

    from partaware.checkpoint import load_latest

    state, _ = load_latest(run, map_location=torch.device("cpu"))  # loads only plain data: no numpy objects
    assert state["global_step"] == 128 and type(state["identity"]["num_actions"]) is int
    played = _cli(
        "eval", str(run), "--episodes", "2", "--num-envs", "2", "--no-progress", "--json", str(tmp_path / "e.json")
    )
    assert played.returncode == 0, played.stderr
    report = json.loads((tmp_path / "e.json").read_text())
    assert len(report["returns"]) == 2
    assert report["protocol"]["env_backend"] == "gymnasium" and report["protocol"]["sticky_action_prob"] is None


@pytest.mark.parametrize(
    "game,message",
    [
        ("userwalk:make_box_actions", "is not Discrete"),
        ("userwalk:make_float_unbounded", "must declare its range"),
        ("CartPole-v1", "is not an image"),
    ],
)
def test_the_cli_refuses_what_the_adapter_cannot_take_before_a_run_exists(user_module, tmp_path, capsys, game, message):
    from partaware.cli import main

    run = tmp_path / "refused"
    assert main(["train", "--game", game, *tiny_flags(total_steps=64), "--run-dir", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not run.exists()


# -- declared capabilities ------------------------------------------------------------------------------------
def test_envs_declare_what_they_offer():
    maze = SpriteMazeVecEnv(2, maze_size=7)
    assert isinstance(maze, ReportsPositions) and isinstance(maze, SavesState) and isinstance(maze, HasGeometry)
    maze.reset(0)
    got = maze.positions()
    assert isinstance(got, Positions) and got.position.shape == (2, 2) and got.room.tolist() == [0, 0]
    geo = maze.geometry()
    assert geo.cells and geo.extent == 7.0 and geo.cell_px == float(maze.cell_px) and not geo.has_rooms
    fake = FakeVecEnv(2)
    assert isinstance(fake, SavesState) and not isinstance(fake, ReportsPositions)
    assert geometry_of(fake).extent == 84.0 and not geometry_of(fake).cells


@pytest.mark.ale
def test_ram_env_positions_have_the_mazes_type():
    from partaware.envs.atari_ram import RamAtariVecEnv

    env = RamAtariVecEnv("MontezumaRevenge", 2)
    env.reset(0)
    got = env.positions()
    assert isinstance(got, Positions) and got.position.shape == (2, 2) and got.room.dtype == np.int64
    assert isinstance(env, ReportsPositions) and not isinstance(env, SavesState)
    assert env.geometry().has_rooms and env.geometry().coverage_cell == pytest.approx(8.4)
    env.close()


@pytest.mark.parametrize(
    "game,kind,positions",
    [
        ("SpriteMaze", "SpriteMaze", True),
        ("spritemaze", "SpriteMaze", True),
        ("partaware/SpriteMaze-v0", "SpriteMaze", True),
        ("Seaquest", "ale", False),
        ("mspacman", "ale", False),
        ("userwalk:make", "gymnasium", False),
    ],
)
def test_the_registry_says_which_env_a_config_gets(game, kind, positions):
    cfg = _cfg(game)
    assert env_kind(cfg).name == kind and reports_positions(cfg) is positions
    assert reports_positions(_cfg(game, env_backend="ram")) is (kind != "gymnasium")


def test_every_synthetic_game_has_a_registry_entry():
    assert set(games.SYNTHETIC_GAMES) <= set(KINDS)
    assert set(games.SYNTHETIC_GYM_IDS.values()) <= set(games.SYNTHETIC_GAMES)


def test_the_mazes_gymnasium_id_is_registered():
    import partaware.envs.maze  # noqa: F401  (registers the id)

    env = gymnasium.make("partaware/SpriteMaze-v0")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 84, 84)
    env.close()


# -- game names -----------------------------------------------------------------------------------------------
SPELLINGS = {
    "ms_pacman": ["mspacman", "MsPacman", "ms_pacman", "ms-pacman", "ALE/MsPacman-v5", "MSPACMAN"],
    "montezuma_revenge": ["montezuma_revenge", "MontezumaRevenge", "ALE/MontezumaRevenge-v5", "montezumarevenge"],
    "pong": ["pong", "Pong", "ALE/Pong-v5"],
    "seaquest": ["Seaquest", "seaquest", "ALE/Seaquest-v5"],
    "SpriteMaze": ["SpriteMaze", "spritemaze", "sprite_maze", "partaware/SpriteMaze-v0"],
}


@pytest.mark.parametrize("name", sorted(SPELLINGS))
def test_every_spelling_is_one_game(name):
    for spelling in SPELLINGS[name]:
        assert games.canonical(spelling) == name, spelling
        assert games.canonical(games.canonical(spelling)) == name  # the canonical name round-trips
        assert games.short_name(spelling) == games.short_name(name)
        assert games.is_sparse(spelling) is (name == "montezuma_revenge")
        games.check_game(spelling)


def test_short_names_of_ale_and_user_games():
    assert games.short_name("ms_pacman") == "MsPacman" and games.short_name("ALE/MontezumaRevenge-v5") == (
        "MontezumaRevenge"
    )
    assert games.short_name("userwalk:make") == "userwalk-make" and games.short_name("ns/Walk-v0") == "Walk"
    assert games.canonical("userwalk:make") == "userwalk:make" and games.kind("CartPole-v1") == "user"


def test_an_unknown_name_is_refused_with_the_nearest_roms():
    with pytest.raises(ConfigError, match=r"did you mean ms_pacman"):
        games.canonical("mspacmann")
    with pytest.raises(ConfigError, match="is not an ALE game"):
        games.resolve_game("SpriteMaze")
