"""Sweep files and sweep trials, as a user meets them: a wrong sweep file (a number where a name belongs, wrong
types anywhere, unknown keys, random bytes, invalid UTF-8) and a trial that ``train`` would refuse (the env
backend for the game) are one line naming the file and the field, or the trial, exit 2, before Ray or any
trial starts, with the workspace unchanged; and the loader, fed random and mutated files, either refuses in
one line or returns a sweep file that makes a spec."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from partaware.cli import main as cli_main
from partaware.errors import ConfigError
from partaware.loaders import FileFormatError
from partaware.studies import sweep

SRC = str(Path(sweep.__file__).resolve().parents[3])


def _snapshot(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() else "dir"
        for p in sorted(root.rglob("*"))
    }


def _sweep(cwd: Path, *args: str) -> tuple[int, str, str]:
    env = {**os.environ, "PYTHONPATH": SRC, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "partaware.cli", "sweep", *args, "--out", "out"]
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    return done.returncode, done.stdout, done.stderr


def _in_process(cwd: Path, capsys, *args: str) -> tuple[int, str, str]:
    """The same command through the CLI's main in this process (a subprocess costs seconds of imports)."""
    old = Path.cwd()
    os.chdir(cwd)
    try:
        code = cli_main(["sweep", *args, "--out", "out"])
    finally:
        os.chdir(old)
    out, err = capsys.readouterr()
    return code, out, err


def _refused(cwd: Path, *args: str, capsys=None) -> str:
    """Run the sweep (in a subprocess, or in process with ``capsys``); assert one error line, exit 2 and
    nothing created or changed; return the line."""
    before = _snapshot(cwd)
    code, out, err = _in_process(cwd, capsys, *args) if capsys else _sweep(cwd, *args)
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("partaware: error:"), err
    assert "Traceback" not in err and "sweep:" not in out  # no trial was started
    assert _snapshot(cwd) == before
    return lines[0]


BAD_FILES = [
    ("name is a number", b"games = [7]\n", "field 'games[0]': expected a string, got 7"),
    ("bonus is a number", b"bonuses = [1]\n", "field 'bonuses[0]': expected a string, got 1"),
    ("seed is text", b'seeds = ["1"]\n', "field 'seeds[0]': expected an integer"),
    ("unknown key", b"trials = 3\n", "field 'trials' is not a known field"),
    ("unknown train field", b"[set]\nidm_learning_rate = 1e-3\n", "field 'set.idm_learning_rate'"),
    ("wrong type in set", b"[set]\nnum_envs = 1.5\n", "field 'set.num_envs': expected int | None for --num-envs"),
    ("bad text in set", b'[set]\nnum_envs = "four"\n', "field 'set.num_envs': not a valid int"),
    ("empty axis", b"[set]\ncode_n = []\n", "field 'set.code_n': an empty list"),
    ("wrong type in a variant", b"[[variants]]\nbonus = 3\n", "field 'variants[0].bonus': expected str"),
    ("engine field in a variant", b'[[variants]]\nrun_dir = "x"\n', "chooses --run-dir itself"),
    ("unknown preset", b'preset = "table9"\n', "field 'preset': unknown preset"),
    ("not TOML", b"games = [\n", "not a readable sweep file"),
    ("random bytes", bytes(range(256)), "not a readable sweep file"),
    ("invalid UTF-8", b'games = ["Pong\xff"]\n', "not UTF-8 text"),
]


#: the cases run as a user runs them, in a subprocess; the others through the CLI's main in process
IN_A_SUBPROCESS = {"name is a number", "random bytes", "invalid UTF-8"}


@pytest.mark.parametrize("name,content,message", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_a_bad_sweep_file_is_one_line_naming_the_file_and_the_field(tmp_path, capsys, name, content, message):
    (tmp_path / "grid.toml").write_bytes(content)
    line = _refused(tmp_path, "--file", "grid.toml", capsys=None if name in IN_A_SUBPROCESS else capsys)
    assert "grid.toml" in line and message in line, line


def test_a_trial_train_would_refuse_is_refused_before_any_trial_starts(tmp_path):
    line = _refused(tmp_path, "--game", "Pong", "--set", "env_backend=ram")
    assert "trial Pong-rnd-s1 (--game Pong --bonus rnd --seed 1 --env-backend ram)" in line, line
    assert "--env-backend ram: no RAM address of the agent's position is known for Pong" in line, line


def test_the_first_refused_trial_of_a_grid_is_named_with_its_settings(tmp_path, capsys):
    (tmp_path / "grid.toml").write_text('games = ["SpriteMaze"]\nbonuses = ["none"]\n[set]\nnum_minibatches = [2, 3]\n')
    line = _refused(tmp_path, "--file", "grid.toml", "--set", "num_envs=4", "--set", "num_steps=16", capsys=capsys)
    assert "trial SpriteMaze-none-num_minibatches=3-s1 (" in line and "--num-minibatches 3" in line, line
    assert "does not divide into 3 minibatches" in line, line


# -- property tests of the loader --------------------------------------------------------------------------
#: every refusal is a one-line ConfigError (FileFormatError is one); anything else is a bug
_SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _load_or_refuse(path: Path) -> dict | None:
    """The loaded file (and the spec it makes), or None after a one-line refusal."""
    try:
        data = sweep.load_sweep_file(path)
        spec = sweep.make_spec(file_data=data)
    except FileFormatError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(f"{path}: "), exc
        return None
    except ConfigError as exc:  # the merge's own checks (a value listed twice)
        assert "\n" not in str(exc), exc
        return None
    assert set(data) <= {"preset", "games", "bonuses", "seeds", "set", "variants"}
    assert spec["games"] and spec["seeds"] and spec["variants"]
    return data


def _toml_value(value) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(value)  # a JSON string, int, float or bool is TOML too


_scalars = st.one_of(
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=12),
    st.sampled_from(["Seaquest", "SpriteMaze", "rnd", "part-rnd", "none", "1e-4", "gray84", "smoke"]),
)
_values = st.one_of(_scalars, st.lists(_scalars, max_size=3))
_keys = st.one_of(
    st.sampled_from(["preset", "games", "bonuses", "seeds", "trials", "set"]),
    st.from_regex(r"[a-z_]{1,10}", fullmatch=True),
)
_set_keys = st.one_of(
    st.sampled_from(["num_envs", "idm_lr", "code_n", "target_kl", "run_dir", "plugins", "anneal_lr", "game"]),
    st.from_regex(r"[a-z_]{1,12}", fullmatch=True),
)


@st.composite
def _sweep_documents(draw) -> str:
    top = draw(st.dictionaries(_keys.filter(lambda k: k != "set"), _values, max_size=4))
    lines = [f"{k} = {_toml_value(v)}" for k, v in top.items()]
    table = draw(st.dictionaries(_set_keys, _values, max_size=4))
    if table:
        lines += ["[set]", *(f"{k} = {_toml_value(v)}" for k, v in table.items())]
    for variant in draw(st.lists(st.dictionaries(_set_keys, _scalars, max_size=3), max_size=2)):
        lines += ["[[variants]]", *(f"{k} = {_toml_value(v)}" for k, v in variant.items())]
    return "\n".join(lines) + "\n"


@_SETTINGS
@given(document=_sweep_documents())
def test_any_sweep_document_loads_or_is_refused_in_one_line(tmp_path, document):
    path = tmp_path / "grid.toml"
    path.write_text(document)
    _load_or_refuse(path)


@_SETTINGS
@given(
    base=st.sampled_from(
        [
            'preset = "smoke"\nbonuses = ["rnd"]\nseeds = [1, 2]\n[set]\nidm_lr = [1e-4, 1e-3]\nnum_steps = 32\n',
            'games = ["SpriteMaze"]\n[[variants]]\nbonus = "part-rnd"\ncode_n = 3\n',
        ]
    ),
    cut=st.integers(0, 200),
    flips=st.lists(st.tuples(st.integers(0, 200), st.integers(0, 255)), max_size=3),
)
def test_a_mutated_sweep_file_loads_or_is_refused_in_one_line(tmp_path, base, cut, flips):
    raw = bytearray(base.encode()[: max(cut, 1)])
    for where, byte in flips:
        raw[where % len(raw)] = byte
    path = tmp_path / "grid.toml"
    path.write_bytes(bytes(raw))
    _load_or_refuse(path)


@_SETTINGS
@given(raw=st.binary(max_size=300))
def test_random_bytes_as_a_sweep_file_are_refused_in_one_line_or_read(tmp_path, raw):
    path = tmp_path / "grid.toml"
    path.write_bytes(raw)
    _load_or_refuse(path)


def test_a_refusal_is_a_file_format_error_naming_the_file(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text("games = [7]\n")
    with pytest.raises(FileFormatError, match=r"grid\.toml: field 'games\[0\]'"):
        sweep.load_sweep_file(path)
