"""A bonus of one's own: one module outside the package plus its registration, trained through the Python
API and through the CLI (and resumed); the registry's refusals, each in one line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from conftest import tiny_flags
from partaware.bonus import registry
from partaware.bonus.base import REGISTRY, Bonus
from partaware.checkpoint import load_latest
from partaware.config import TrainConfig, load_json
from partaware.errors import ConfigError
from partaware.metrics import read_jsonl

#: the whole of a user's count-based bonus (a pseudo-count on a hash of the 7x7-downsampled frame):
#: b_t = 1 / sqrt(N(h(s_{t+1}))), N counted over every state the bonus scored, this one included
COUNT_PLUGIN = '''
"""A count-based exploration bonus, registered from outside partaware."""

import hashlib

import torch
import torch.nn.functional as F

from partaware.bonus.base import Bonus
from partaware.bonus.registry import register


def cell_hashes(frames):
    """(B, 1, 84, 84) uint8 -> one int64 per frame: the frame averaged over 12x12 blocks, cut to 8 levels."""
    small = (F.avg_pool2d(frames.float(), 12) // 32).to(torch.uint8).flatten(1).cpu().numpy()
    return [int.from_bytes(hashlib.blake2b(row.tobytes(), digest_size=8).digest(), "little", signed=True)
            for row in small]


@register("count")
class CountBonus(Bonus):
    needs_input_stats = False  # counts need no random-agent phase

    def __init__(self, cfg, num_actions, device):
        super().__init__(cfg, num_actions, device)
        self.counts = {}

    def score(self, rollout):
        out = []
        for key in cell_hashes(rollout.next_frames.flatten(0, 1)):
            self.counts[key] = self.counts.get(key, 0) + 1
            out.append(self.counts[key] ** -0.5)
        return torch.tensor(out, device=self.device).view(rollout.num_steps, rollout.num_envs)

    def state_dict(self):
        keys = sorted(self.counts)
        return {"keys": torch.tensor(keys, dtype=torch.int64),
                "counts": torch.tensor([self.counts[k] for k in keys], dtype=torch.int64)}

    def load_state_dict(self, state):
        self.counts = dict(zip(state["keys"].tolist(), state["counts"].tolist()))
'''

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def clean_registry():
    """The registry and the imported modules as they were: each test's plugins are gone after it."""
    names, modules = dict(REGISTRY), set(sys.modules)
    yield
    REGISTRY.clear()
    REGISTRY.update(names)
    for name in set(sys.modules) - modules:
        if name.startswith("partaware_plugin_"):
            del sys.modules[name]


def write_plugin(folder: Path, text: str = COUNT_PLUGIN, name: str = "count_bonus.py") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text)
    return path


def _counted(state: dict) -> int:
    return int(state["bonus"]["counts"].sum())


def test_a_plugin_bonus_trains_through_the_python_api(tmp_path, tiny_cfg, clean_registry):
    from partaware.agents.ppo.trainer import Trainer

    plugin = write_plugin(tmp_path / "elsewhere")
    assert registry.load_plugins([str(plugin)]) == ["count"]
    assert "count" in registry.available()
    cfg = tiny_cfg(game="SpriteMaze", bonus="count", plugins=[str(plugin)])
    trainer = Trainer(cfg)
    row = trainer.train()
    assert trainer.global_step == cfg.total_steps
    # every s_{t+1} of every rollout was counted once, and a first visit scores 1
    assert sum(trainer.bonus.counts.values()) == cfg.total_steps
    rows = read_jsonl(Path(cfg.run_dir) / "metrics.jsonl")
    assert rows[-1]["global_step"] == row["global_step"] and rows[0]["bonus/raw_max"] == 1.0  # a first visit: 1
    assert all(0 < r["bonus/raw_mean"] <= r["bonus/raw_max"] <= 1.0 for r in rows)
    assert rows[-1]["bonus/raw_mean"] < rows[0]["bonus/raw_mean"]  # the states come back: their counts grow
    assert load_json(Path(cfg.run_dir) / "config.json").plugins == [str(plugin)]
    state, _ = load_latest(Path(cfg.run_dir))
    assert _counted(state) == cfg.total_steps


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "partaware.cli", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


def test_a_plugin_bonus_trains_and_resumes_through_the_cli(tmp_path):
    plugin = write_plugin(tmp_path / "elsewhere")
    run_dir = tmp_path / "run"
    rollout = 4 * 16  # TINY_RUN: 4 envs x 16 steps
    first = _cli(
        "train", "--plugin", str(plugin), "--bonus", "count", "--game", "SpriteMaze", "--run-dir", str(run_dir),
        "--checkpoint-every", "1", *tiny_flags(total_steps=2 * rollout), cwd=tmp_path,
    )  # fmt: skip
    assert first.returncode == 0, first.stderr[-2000:]
    assert load_json(run_dir / "config.json").plugins == [str(plugin)]
    state, _ = load_latest(run_dir)
    assert _counted(state) == 2 * rollout
    # the resume names no plugin: config.json's are imported again
    again = _cli("train", "--resume", str(run_dir), "--total-steps", str(3 * rollout), cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-2000:]
    state, _ = load_latest(run_dir)
    assert _counted(state) == 3 * rollout  # the counts came back from the checkpoint and went on
    steps = [row["global_step"] for row in read_jsonl(run_dir / "metrics.jsonl")]
    assert steps == [rollout, 2 * rollout, 3 * rollout]


# -- the registry -----------------------------------------------------------------------------------
class _Constant(Bonus):
    needs_input_stats = False

    def score(self, rollout):
        return torch.ones(rollout.actions.shape)


def test_register_refuses_a_taken_name_unless_replace(clean_registry):
    registry.register("test-const")(_Constant)
    registry.register("test-const")(_Constant)  # the same class again: nothing changes

    class Redefined(_Constant):  # a notebook cell run twice defines the class anew
        pass

    with pytest.raises(ValueError, match=r"'test-const' registered twice.*replace=True"):
        registry.register("test-const")(Redefined)
    assert registry.bonus_class("test-const") is _Constant
    registry.register("test-const", replace=True)(Redefined)
    assert registry.bonus_class("test-const") is Redefined and Redefined.name == "test-const"
    with pytest.raises(ValueError, match="replace=True"):
        registry.register("rnd")(Redefined)  # a built-in is no exception
    with pytest.raises(ValueError, match="run directories"):
        registry.register("a/b")
    with pytest.raises(TypeError, match="subclass"):
        registry.register("test-not-a-bonus")(object)


def test_an_unknown_bonus_is_one_line_that_names_the_registered_ones(tiny_cfg):
    with pytest.raises(ConfigError) as err:
        registry.check_config(tiny_cfg(bonus="countt"))
    message = str(err.value)
    assert "\n" not in message and "unknown bonus 'countt'" in message
    assert "part-rnd" in message and "--plugin" in message


@pytest.mark.parametrize(
    "spec,text,match",
    [
        ("no_such_partaware_plugin", None, "no module named 'no_such_partaware_plugin'"),
        ("missing/file.py", None, "no such file"),
        ("broken.py", "def (:\n", "importing it failed: SyntaxError"),
        ("raises.py", "raise RuntimeError('no GPU here')\n", "importing it failed: RuntimeError: no GPU here"),
        ("quiet.py", "import torch\n", "registers no bonus"),
        ("needs.py", "import not_installed_lib_xyz\n", "No module named 'not_installed_lib_xyz'"),
    ],
)
def test_a_plugin_that_cannot_be_imported_is_one_line(tmp_path, clean_registry, spec, text, match):
    if text is not None:
        spec = str(write_plugin(tmp_path, text, spec))
    with pytest.raises(ConfigError, match=match) as err:
        registry.load_plugins([spec])
    assert "\n" not in str(err.value) and str(err.value).startswith(f"--plugin {spec}")


def test_a_plugin_that_fails_halfway_leaves_nothing_registered(tmp_path, clean_registry):
    text = COUNT_PLUGIN + "\nraise RuntimeError('after registering')\n"
    with pytest.raises(ConfigError, match="after registering"):
        registry.load_plugins([str(write_plugin(tmp_path, text))])
    assert "count" not in registry.available()


def test_a_plugin_loads_once_and_check_config_imports_it(tmp_path, tiny_cfg, clean_registry):
    plugin = str(write_plugin(tmp_path))
    cfg = tiny_cfg(bonus="count", plugins=[plugin])
    registry.check_config(cfg)  # imports the plugin, then finds the bonus
    assert registry.load_plugins([plugin]) == ["count"]  # again: the same module, not a second registration


def test_a_relative_plugin_path_is_recorded_absolute(tmp_path, tiny_cfg, clean_registry, monkeypatch):
    from partaware.run import prepare_config

    write_plugin(tmp_path, name="rel_count.py")
    monkeypatch.chdir(tmp_path)
    cfg = prepare_config(tiny_cfg(bonus="count", plugins=["rel_count.py"]))
    # a resume or an eval started in another folder finds the file
    assert cfg.plugins == [str(tmp_path / "rel_count.py")]


def test_plugins_in_a_config_json_are_a_list_of_str():
    assert TrainConfig.from_dict({"plugins": ["a.b", "x/y.py"]}).plugins == ["a.b", "x/y.py"]
    for bad in ("a.b", [1], None, [["a"]]):
        with pytest.raises(ConfigError, match=r"plugins is .* it must be list\[str\]"):
            TrainConfig.from_dict({"plugins": bad})


def test_a_bonus_names_the_agent_families_it_supports(tiny_cfg, clean_registry):
    @registry.register("test-replay-only")
    class ReplayOnly(_Constant):
        agents = frozenset({"rainbow"})

    with pytest.raises(ConfigError, match="works with --agent rainbow, not with --agent ppo"):
        registry.check_config(tiny_cfg(bonus="test-replay-only"))
