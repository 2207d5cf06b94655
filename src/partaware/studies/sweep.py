"""``partaware sweep``: a grid of ordinary ``partaware train`` runs, executed on Ray (issue 13).

A sweep is a list of trials; each trial is one resolved :class:`~partaware.config.TrainConfig` and one run
directory ``OUT/<name>``, trained by a child process ``python -m partaware.cli train ...``. Ray only decides
*where and when* a child runs (one Ray Core task per attempt, with the trial's CPUs and GPUs as its
resources); *what* is done is read from the run directories, which are the single source of truth:

* a run directory that reached its budget is skipped (a second invocation of a finished sweep runs nothing),
* one that holds a ``config.json`` is continued with ``train --resume`` (from its newest good checkpoint),
* a missing or empty one is started.

The decision is taken again at the start of every attempt, so a trial whose process was killed (SIGKILL,
a lost node) is retried by the driver and resumes from its own last checkpoint, never from scratch.

Everything is checked before the first trial starts (every trial's config through ``config.validate``, every
existing run directory against the config it must have, the cluster's address and resources); bad input is
a :class:`~partaware.errors.ConfigError`, one line.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import shlex
import signal
import socket
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, TextIO

from ..checks import flag
from ..config import RESUME_OVERRIDES, TrainConfig, load_json, resolve, validate
from ..errors import ConfigError, UsageError
from ..fileio import write_text_atomic
from ..games import check_game, short_name
from ..metrics import read_jsonl

INSTALL_HINT = 'the sweep engine needs Ray: pip install -e ".[sweep]" (or pip install "ray[tune]==2.60.0")'
SWEEP_FILE = "sweep.json"
LOG_DIR = "logs"
_TAIL_LINES = 25
#: the fields a grid may not set: the engine chooses them for every trial
_ENGINE_FIELDS = ("run_dir", "progress")
_FIELDS = {f.name: f for f in dataclasses.fields(TrainConfig)}

#: ``--set`` / sweep-file values that mean "no value" for an optional field
_NONE_WORDS = ("none", "null")
_TRUE_WORDS = ("true", "yes", "on", "1")
_FALSE_WORDS = ("false", "no", "off", "0")

TINY = {
    "num_envs": 4,
    "num_steps": 16,
    "num_minibatches": 2,
    "update_epochs": 1,
    "obs_norm_init_iters": 1,
    "torch_threads": 1,
}

#: The paper's experiments. Budgets: the paper states one budget, 200M steps (Table I, Seaquest, and the
#: curves of Fig. 12 "total environment steps"); we use it for every game of Table II, as agent steps summed
#: over envs (our unit). The ablations of Section VI-A give no budget; they use 50M (Table I's first column;
#: pass --total-steps 200000000 for its last one). Seeds: Table II says exactly three; we use 1, 2, 3 for all.
SWEEP_PRESETS: dict[str, dict[str, Any]] = {
    "paper-table2": {
        "games": ["Seaquest", "Qbert", "Zaxxon", "Hero", "Solaris", "MontezumaRevenge"],
        "variants": [{"bonus": "rnd"}, {"bonus": "part-rnd"}],
        "seeds": [1, 2, 3],
        "fixed": {"total_steps": 200_000_000},
    },
    "ablations": {
        "games": ["Seaquest"],
        "variants": [
            {"bonus": "rnd"},  # the baseline of every figure
            {"bonus": "soft-rnd"},  # Fig. 7d: alpha instead of z
            {"bonus": "feature-rnd"},  # Fig. 8: the learnable features f
            *({"bonus": "part-rnd", "code_n": n} for n in (1, 3, 5, 20)),  # Fig. 9
            *({"bonus": "part-rnd", "idm_lr": lr} for lr in (1e-4, 2e-4, 1e-3, 3e-3)),  # Fig. 10
            *({"bonus": "part-rnd", "idm_input": i} for i in ("gray84", "rgb160")),  # Fig. 11, Table I
        ],
        "seeds": [1, 2, 3],
        "fixed": {"total_steps": 50_000_000},
    },
    "smoke": {
        "games": ["SpriteMaze"],
        "variants": [{"bonus": "none"}, {"bonus": "rnd"}],
        "seeds": [1],
        "fixed": {**TINY, "total_steps": 320},
    },
}


@dataclasses.dataclass
class Trial:
    """One run of a sweep: its name (the run directory's), resolved config, and what the grid set."""

    name: str
    cfg: TrainConfig
    overrides: dict[str, Any]
    state: str = "start"  # start | resume | done, from the run directory (see run_state)

    @property
    def run_dir(self) -> Path:
        return Path(self.cfg.run_dir)


# ---------------------------------------------------------------------------------------------
# the grid
def parse_value(name: str, text: Any) -> Any:
    """A value for TrainConfig field ``name`` from ``--set`` text (or a sweep file's value), typed like the
    field. Raises ConfigError naming the field."""
    if name not in _FIELDS:
        raise ConfigError(f"--set {name}: no such train flag (see `partaware train --help`)")
    if name in _ENGINE_FIELDS:
        raise ConfigError(f"--set {name}: the sweep chooses {flag(name)} itself for every trial")
    kind = str(_FIELDS[name].type)
    base = kind.split(" |")[0]
    if not isinstance(text, str):  # a sweep file's typed value: config.from_dict checks it later
        return text
    low = text.strip().lower()
    if "None" in kind and low in _NONE_WORDS:
        return None
    try:
        if base == "bool":
            if low in _TRUE_WORDS:
                return True
            if low in _FALSE_WORDS:
                return False
            raise ValueError
        if base == "int":
            return int(text)
        if base == "float":
            return float(text)
    except ValueError:
        raise ConfigError(f"--set {name}={text}: not a valid {base} for {flag(name)}") from None
    return text


def parse_set(text: str) -> tuple[str, list[Any]]:
    """``--set idm_lr=1e-4,1e-3`` -> ("idm_lr", [0.0001, 0.001]). Dashes and underscores both name a field."""
    key, sep, values = text.partition("=")
    key = key.strip().removeprefix("--").replace("-", "_")
    if not sep or not key or not values.strip():
        raise ConfigError(f"--set {text!r}: write FIELD=VALUE[,VALUE...], e.g. --set idm_lr=1e-4,1e-3")
    items = [v.strip() for v in values.split(",")]
    if any(not v for v in items):
        raise ConfigError(f"--set {text!r}: an empty value in the list")
    return key, [parse_value(key, v) for v in items]


def load_sweep_file(path: Path) -> dict[str, Any]:
    """A sweep file (TOML, or YAML when PyYAML is installed; Ray's extra brings it) with any of the keys
    ``preset``, ``games``, ``bonuses``, ``seeds``, ``set`` (field -> value, or a list of values: a grid axis)
    and ``variants`` (a list of tables of fields, each one trial configuration)."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"--file {path}: {exc.strerror or exc}") from None
    suffix = path.suffix.lower()
    if suffix == ".toml":
        import tomllib

        parse, errors = tomllib.loads, (tomllib.TOMLDecodeError, UnicodeDecodeError)
    elif suffix in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise ConfigError(f"--file {path}: YAML needs PyYAML; {INSTALL_HINT}, or write TOML") from None
        parse, errors = yaml.safe_load, (yaml.YAMLError, UnicodeDecodeError)
    else:
        raise ConfigError(f"--file {path}: write a .toml (or .yaml) sweep file")
    try:
        data = parse(text.decode())
    except errors as exc:
        raise ConfigError(f"--file {path}: not a readable sweep file: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"--file {path}: a sweep file is a table of settings")
    allowed = {"preset", "games", "bonuses", "seeds", "set", "variants"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"--file {path}: unknown keys {unknown}; use {', '.join(sorted(allowed))}")
    for key in ("games", "bonuses", "seeds", "variants"):
        if key in data and not isinstance(data[key], list):
            raise ConfigError(f"--file {path}: {key} must be a list")
    if "set" in data and not isinstance(data["set"], dict):
        raise ConfigError(f"--file {path}: set must be a table of field = value(s)")
    for v in data.get("variants", []):
        if not isinstance(v, dict):
            raise ConfigError(f"--file {path}: every entry of variants must be a table of fields")
        for k in v:
            parse_value(k, v[k])
    for k, v in data.get("set", {}).items():
        for item in v if isinstance(v, list) else [v]:
            parse_value(k, item)
    return data


def make_spec(
    preset: str | None = None,
    file_data: dict[str, Any] | None = None,
    games: Sequence[str] | None = None,
    bonuses: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    sets: Sequence[tuple[str, list[Any]]] = (),
) -> dict[str, Any]:
    """Merge a preset, a sweep file and the command line's axes (in that order, later wins) into one spec:
    ``games``, ``variants`` (list of field dicts), ``seeds``, ``fixed`` (one value each), ``axes`` (field ->
    values, a product)."""
    file_data = file_data or {}
    preset = preset or file_data.get("preset")
    if preset is not None and preset not in SWEEP_PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose from {', '.join(SWEEP_PRESETS)}")
    base = json.loads(json.dumps(SWEEP_PRESETS[preset])) if preset else {}
    spec: dict[str, Any] = {
        "games": base.get("games", ["SpriteMaze"]),
        "variants": base.get("variants", [{}]),
        "seeds": base.get("seeds", [1]),
        "fixed": base.get("fixed", {}),
        "axes": {},
    }
    layers: list[tuple[Any, Any, Any, list[tuple[str, list[Any]]]]] = [
        (
            file_data.get("games"),
            file_data.get("bonuses"),
            file_data.get("seeds"),
            [(k, v if isinstance(v, list) else [v]) for k, v in file_data.get("set", {}).items()],
        ),
        (games, bonuses, seeds, list(sets)),
    ]
    if file_data.get("variants"):
        spec["variants"] = [dict(v) for v in file_data["variants"]]
    for g, b, s, axes in layers:
        if g:
            spec["games"] = list(g)
        if s:
            spec["seeds"] = list(s)
        if b:  # bonuses replace the variants' bonus; the variants' other fields stay
            spec["variants"] = _dedupe_dicts(
                [{**{k: v for k, v in var.items() if k != "bonus"}, "bonus": x} for var in spec["variants"] for x in b]
            )
        for key, values in axes:
            if key in ("game", "seed", "bonus"):
                raise ConfigError(f"--set {key}: use --{'seeds' if key == 'seed' else key + 's'} for this axis")
            spec["fixed"].pop(key, None)
            spec["axes"].pop(key, None)
            for var in spec["variants"]:
                var.pop(key, None)
            if len(values) == 1:
                spec["fixed"][key] = values[0]
            else:
                spec["axes"][key] = list(values)
    for name, values in (("games", spec["games"]), ("seeds", spec["seeds"]), *spec["axes"].items()):
        dups = sorted({str(v) for v in values if values.count(v) > 1})
        if dups:
            raise ConfigError(f"{name} lists {', '.join(dups)} more than once")
    return spec


def _dedupe_dicts(items: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for d in items:
        if d not in out:
            out.append(d)
    return out


def _fmt_value(v: Any) -> str:
    return format(v, "g") if isinstance(v, float) else str(v)


def trial_name(game: str, bonus: str, seed: int, extra: dict[str, Any]) -> str:
    """``<game>-<bonus>[-<field>=<value>...]-s<seed>``: readable, and unique within a sweep."""
    parts = [short_name(game), bonus, *(f"{k}={_fmt_value(v)}" for k, v in extra.items()), f"s{seed}"]
    return "-".join(parts).replace("/", "_").replace(" ", "_")


def build_trials(spec: dict[str, Any], out: Path, defaults: dict[str, Any] | None = None) -> list[Trial]:
    """Every trial of the spec, each config resolved and validated (nothing is created). Identical configs
    (an ablation's default that two figures share) become one trial. ``defaults`` are engine choices (e.g.
    thread counts) that a grid value overrides."""
    trials: list[Trial] = []
    seen: dict[str, str] = {}
    out = Path(out).absolute()  # the children run in the Ray worker's directory, not ours
    axes = spec["axes"]
    combos = [dict(zip(axes, values)) for values in itertools.product(*axes.values())] if axes else [{}]
    for game in spec["games"]:
        check_game(game)
        for variant in spec["variants"]:
            for combo in combos:
                for seed in spec["seeds"]:
                    values = {**(defaults or {}), **spec["fixed"], **variant, **combo, "game": game, "seed": seed}
                    extra = {k: v for k, v in {**variant, **combo}.items() if k != "bonus"}
                    bonus = values.get("bonus", _FIELDS["bonus"].default)
                    name = trial_name(game, bonus, seed, extra)
                    try:
                        cfg = TrainConfig.from_dict({**values, "run_dir": str(out / name), "progress": False})
                        cfg = resolve(cfg)
                        validate(cfg)
                    except ConfigError as exc:
                        raise ConfigError(f"trial {name}: {exc}") from None
                    key = json.dumps({k: v for k, v in cfg.to_dict().items() if k != "run_dir"}, sort_keys=True)
                    if key in seen:
                        continue
                    seen[key] = name
                    if any(t.name == name for t in trials):
                        raise ConfigError(f"two different trials would share the run directory {out / name}")
                    trials.append(Trial(name, cfg, extra))
    return trials


# ---------------------------------------------------------------------------------------------
# run directories: the source of truth
def last_step(run_dir: Path) -> int | None:
    rows = read_jsonl(Path(run_dir) / "metrics.jsonl")
    steps = [r["global_step"] for r in rows if isinstance(r.get("global_step"), (int, float))]
    return int(max(steps)) if steps else None


def run_state(run_dir: Path, want: TrainConfig, asked: str = "this sweep") -> str:
    """'done', 'resume' or 'start' for a run directory; refuses one that belongs to another configuration
    (every setting but those a resume may change must match) or that is no run directory."""
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"{run_dir} exists and is not a directory")
    if not run_dir.is_dir() or not any(run_dir.iterdir()):
        return "start"
    if not (run_dir / "config.json").is_file():
        raise ConfigError(f"{run_dir} exists but has no config.json (not a partaware run); move it away")
    try:
        have = load_json(run_dir / "config.json")
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{run_dir}/config.json is unreadable: {exc}") from None
    for f in dataclasses.fields(TrainConfig):
        if f.name in RESUME_OVERRIDES or f.name == "run_dir":
            continue
        if getattr(have, f.name) != getattr(want, f.name):
            raise ConfigError(
                f"{run_dir} was trained with {flag(f.name)} {getattr(have, f.name)!r} but {asked} asks for "
                f"{getattr(want, f.name)!r}; use another --out or remove {run_dir}"
            )
    last = last_step(run_dir)
    return "done" if last is not None and last >= want.total_steps else "resume"


def plan_states(trials: list[Trial], asked: str = "this sweep") -> None:
    for t in trials:
        t.state = run_state(t.run_dir, t.cfg, asked)


# ---------------------------------------------------------------------------------------------
# the children's command lines
def _as_flag(name: str, value: Any) -> list[str]:
    if isinstance(value, bool):
        return [flag(name) if value else "--no-" + name.replace("_", "-")]
    return [flag(name), repr(value) if isinstance(value, float) else str(value)]


def train_flags(cfg: TrainConfig) -> list[str]:
    """``partaware train`` flags that rebuild ``cfg`` exactly: every field that differs from its default."""
    out: list[str] = []
    for f in dataclasses.fields(TrainConfig):
        value = getattr(cfg, f.name)
        if value is None or value == f.default:
            continue
        out += _as_flag(f.name, value)
    return out


def child_args(trial: Trial, resume: bool) -> list[str]:
    """The arguments after ``python`` of a trial's child: a fresh ``train`` or ``train --resume`` (with every
    setting a resume may change, so a retry on another machine keeps the sweep's budget and threads)."""
    cfg = trial.cfg
    if resume:
        keep = [tok for k in RESUME_OVERRIDES if k != "progress" for tok in _as_flag(k, getattr(cfg, k))]
        return ["-m", "partaware.cli", "train", "--resume", str(trial.run_dir), *keep, "--no-progress"]
    return ["-m", "partaware.cli", "train", *train_flags(dataclasses.replace(cfg, progress=True)), "--no-progress"]


def _src_dir() -> str:
    return str(Path(__file__).resolve().parents[2])  # src/: children import this very copy of partaware


def _child_env(src: str) -> dict[str, str]:
    env = dict(os.environ)
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p and p != src]
    env["PYTHONPATH"] = os.pathsep.join([src, *paths])
    return env


def pid_file(log_dir: Path, name: str) -> Path:
    return Path(log_dir) / f"{name}.pid"


def _stop_stale_child(path: Path) -> None:
    """A child of an earlier attempt that outlived its Ray worker (on this host) must not write into the run
    directory beside the retry: ask it to checkpoint and stop, and wait for it."""
    try:
        pid_text, host = path.read_text().split()[:2]
        pid = int(pid_text)
    except (OSError, ValueError):
        return
    if host != socket.gethostname():
        return
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return
    if b"partaware.cli" not in cmdline:
        return
    try:
        os.kill(pid, signal.SIGTERM)
        for _ in range(600):
            os.kill(pid, 0)
            time.sleep(0.1)
    except ProcessLookupError:
        return


def trial_task(name: str, run_dir: str, start: list[str], resume: list[str], log_dir: str, src: str, attempt: int):
    """One attempt of a trial, on whichever Ray worker runs it: start or resume (decided now, from the run
    directory), wait for the child, return its exit status. A cancel from the driver (Ctrl-C, SIGTERM) reaches
    the child as SIGTERM, so it checkpoints and stops."""
    logs = Path(log_dir)
    pid = pid_file(logs, name)
    _stop_stale_child(pid)
    resumed = (Path(run_dir) / "config.json").is_file()
    args = resume if resumed else start
    shown = args[2:] if args[:2] == ["-m", "partaware.cli"] else args
    stamp = (
        f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} attempt {attempt} on {socket.gethostname()}, "
        f"{'resume' if resumed else 'start'}: partaware {shlex.join(shown)}\n"
    )
    import subprocess

    with open(logs / f"{name}.out", "a") as out_fh, open(logs / f"{name}.err", "a") as err_fh:
        for fh in (out_fh, err_fh):
            fh.write(stamp)
            fh.flush()
        proc = subprocess.Popen(
            [sys.executable, *args], stdout=out_fh, stderr=err_fh, stdin=subprocess.DEVNULL, env=_child_env(src)
        )
        write_text_atomic(pid, f"{proc.pid} {socket.gethostname()}\n")
        try:
            # polled, not a blocking wait: ray.cancel raises KeyboardInterrupt only between bytecodes
            while (rc := proc.poll()) is None:
                time.sleep(0.2)
        except KeyboardInterrupt:  # ray.cancel: let the child write its checkpoint
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait()
        finally:
            try:
                pid.unlink()
            except OSError:
                pass
    return {"rc": rc, "resumed": resumed, "host": socket.gethostname()}


# ---------------------------------------------------------------------------------------------
# Ray
def require_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise UsageError(INSTALL_HINT) from None
    return ray


def check_address(address: str | None) -> str | None:
    """The cluster to join (``--address``, else ``RAY_ADDRESS``), checked to answer before Ray tries (Ray would
    wait a long time for an address that does not); None means an embedded local Ray."""
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is None or address in ("auto", "local"):
        return address
    hostport = address.removeprefix("ray://")
    host, sep, port_text = hostport.rpartition(":")
    if not sep or not host or not port_text.isdigit():
        raise ConfigError(f"--address {address}: write HOST:PORT (as `ray start --head` prints it), or auto")
    try:
        with socket.create_connection((host.strip("[]"), int(port_text)), timeout=3):
            pass
    except OSError as exc:
        raise ConfigError(
            f"--address {address}: no Ray cluster answers there ({exc.strerror or exc}); start one with "
            "`ray start --head`, or leave --address out for a local Ray"
        ) from None
    return address


def connect(ray: Any, address: str | None) -> bool:
    """Join the cluster or start an embedded local Ray (quiet: no dashboard, no worker logs on the terminal).
    Returns whether this call started Ray (and so must shut it down)."""
    import logging

    if ray.is_initialized():
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    quiet = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.ERROR}
    try:
        if address in (None, "local"):
            # The local workers import this very copy of partaware (they inherit the driver's environment).
            os.environ["PYTHONPATH"] = _child_env(_src_dir())["PYTHONPATH"]
            # nothing big travels through Ray's object store here: keep it at Ray's minimum-ish
            ray.init(object_store_memory=100 * 2**20, **quiet)
        else:
            ray.init(address=address, **quiet)
    except ConnectionError as exc:
        raise ConfigError(f"--address {address}: cannot join the Ray cluster: {str(exc).splitlines()[0]}") from None
    return True


def check_resources(ray: Any, cpus: float, gpus: float) -> dict[str, float]:
    have = ray.cluster_resources()
    for what, need, key in (("CPUs", cpus, "CPU"), ("GPUs", gpus, "GPU")):
        total = float(have.get(key, 0.0))
        if need > total:
            raise ConfigError(
                f"--{what[:-1].lower()}s-per-trial {need:g}: the Ray cluster has {total:g} {what} in all, "
                "so no trial could ever start"
            )
    return {k: float(have.get(k, 0.0)) for k in ("CPU", "GPU")}


# ---------------------------------------------------------------------------------------------
# the driver
class _Progress:
    """One line per trial state change, each with the live count."""

    def __init__(self, total: int, done: int, stream: TextIO) -> None:
        self.counts = {"queued": 0, "running": 0, "done": done, "failed": 0}
        self.total = total
        self.stream = stream

    def line(self, name: str, text: str) -> None:
        c = self.counts
        print(
            f"sweep: {name}: {text}  [running {c['running']}, done {c['done']}, failed {c['failed']}, "
            f"queued {c['queued']}; {self.total} trials]",
            file=self.stream,
            flush=True,
        )


def execute(
    trials: list[Trial],
    out: Path,
    *,
    address: str | None = None,
    cpus_per_trial: float = 1.0,
    gpus_per_trial: float = 0.0,
    max_retries: int = 2,
    max_concurrent: int | None = None,
    record: dict[str, Any] | None = None,
    stream: TextIO | None = None,
) -> list[str]:
    """Run every trial not yet done on Ray; returns the names of those that failed every attempt.

    ``record`` is written to ``OUT/sweep.json`` (with the trials) once the cluster is up, just before the
    first trial starts."""
    stream = stream or sys.stdout
    todo = [t for t in trials if t.state != "done"]
    if not todo:
        print(f"sweep: nothing to run: all {len(trials)} trials in {out} are finished", file=stream, flush=True)
        return []
    ray = require_ray()
    owned = connect(ray, address)
    try:
        have = check_resources(ray, cpus_per_trial, gpus_per_trial)
        log_dir = out / LOG_DIR
        log_dir.mkdir(parents=True, exist_ok=True)
        _write_record(out, trials, record)
        where = f"Ray cluster at {address}" if address else "local Ray"
        print(
            f"sweep: {len(todo)} of {len(trials)} trials to run ({len(trials) - len(todo)} finished) on {where} "
            f"({have['CPU']:g} CPUs, {have['GPU']:g} GPUs; {cpus_per_trial:g} CPUs, {gpus_per_trial:g} GPUs "
            f"per trial); logs in {log_dir}",
            file=stream,
            flush=True,
        )
        resources = (cpus_per_trial, gpus_per_trial)
        return _drive(ray, todo, len(trials), log_dir, resources, max_retries, max_concurrent, stream)
    finally:
        if owned:
            ray.shutdown()


def _drive(ray, todo, total, log_dir, resources, max_retries, max_concurrent, stream) -> list[str]:
    cpus, gpus = resources
    task = ray.remote(trial_task).options(num_cpus=cpus, num_gpus=gpus, max_retries=0)
    src = _src_dir()
    progress = _Progress(total, total - len(todo), stream)
    queue = list(todo)
    attempts = {t.name: 0 for t in todo}
    running: dict[Any, tuple[Trial, float]] = {}
    seen_running: set[str] = set()
    failed: list[str] = []
    limit = max_concurrent or len(todo)

    def submit(t: Trial) -> None:
        attempts[t.name] += 1
        ref = task.remote(
            t.name, str(t.run_dir), child_args(t, False), child_args(t, True), str(log_dir), src, attempts[t.name]
        )
        running[ref] = (t, time.perf_counter())

    progress.counts["queued"] = len(queue)
    previous = _sigterm_as_interrupt()
    try:
        while queue or running:
            while queue and len(running) < limit:
                submit(queue.pop(0))
            ready, _ = ray.wait(list(running), num_returns=1, timeout=0.25)
            for t, _ in list(running.values()):  # started: the attempt's pid file appeared
                if t.name not in seen_running and pid_file(log_dir, t.name).exists():
                    seen_running.add(t.name)
                    progress.counts["queued"] -= 1
                    progress.counts["running"] += 1
                    progress.line(t.name, f"running (attempt {attempts[t.name]})")
            for ref in ready:
                t, started = running.pop(ref)
                try:
                    result = ray.get(ref)
                    rc, why = result["rc"], f"exit status {result['rc']}"
                except Exception as exc:  # a lost worker or node: RayError and its kin
                    rc, why = None, f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc) else ''}"
                if t.name in seen_running:
                    seen_running.discard(t.name)
                    progress.counts["running"] -= 1
                else:
                    progress.counts["queued"] -= 1
                if rc == 0:
                    progress.counts["done"] += 1
                    progress.line(t.name, f"done in {time.perf_counter() - started:.1f} s")
                elif attempts[t.name] <= max_retries:
                    progress.counts["queued"] += 1
                    progress.line(
                        t.name,
                        f"failed ({why}); retrying from its last checkpoint "
                        f"(attempt {attempts[t.name] + 1} of {max_retries + 1})",
                    )
                    submit(t)
                else:
                    progress.counts["failed"] += 1
                    failed.append(t.name)
                    tail = _tail(log_dir / f"{t.name}.err", _TAIL_LINES)
                    print("".join(f"  {t.name}| {line}\n" for line in tail), file=sys.stderr, end="", flush=True)
                    print(
                        f"partaware: error: trial {t.name} failed with {why} after {attempts[t.name]} attempt(s) "
                        f"(log: {log_dir / (t.name + '.err')}); continuing with the others",
                        file=sys.stderr,
                        flush=True,
                    )
                    progress.line(t.name, "failed")
    except KeyboardInterrupt:
        print(
            f"partaware: interrupted; asking {len(running)} running trial(s) to checkpoint and stop "
            "(run the same command again to continue)",
            file=sys.stderr,
            flush=True,
        )
        for ref, (t, _) in running.items():
            _signal_child(pid_file(log_dir, t.name))  # a child on this host: at once
            ray.cancel(ref)  # a running task gets KeyboardInterrupt and passes SIGTERM to its child
        try:
            ray.wait(list(running), num_returns=len(running), timeout=120)
        except KeyboardInterrupt:
            pass
        raise
    finally:
        _restore_sigterm(previous)
    return failed


def _signal_child(path: Path) -> None:
    try:
        pid_text, host = path.read_text().split()[:2]
        if host == socket.gethostname():
            os.kill(int(pid_text), signal.SIGTERM)
    except (OSError, ValueError):
        pass


def _sigterm_as_interrupt() -> Any:
    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        return None


def _restore_sigterm(previous: Any) -> None:
    if previous is not None:
        signal.signal(signal.SIGTERM, previous)


def _tail(path: Path, n: int) -> list[str]:
    """The last n lines of the newest attempt in a log (attempts start with a '--- ' header)."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return []
    starts = [i for i, line in enumerate(lines) if line.startswith("--- ")]
    if starts:
        lines = lines[starts[-1] + 1 :]
    return lines[-n:]


def _write_record(out: Path, trials: list[Trial], record: dict[str, Any] | None) -> None:
    data = {
        **(record or {}),
        "trials": [{"name": t.name, "run_dir": str(t.run_dir), "overrides": t.overrides} for t in trials],
    }
    write_text_atomic(out / SWEEP_FILE, json.dumps(data, indent=2, default=str) + "\n")


def results(trials: list[Trial]) -> list[dict[str, Any]]:
    """Per trial, what its run directory says now: steps reached and the final mean return."""
    rows = []
    for t in trials:
        metrics = read_jsonl(t.run_dir / "metrics.jsonl")
        last = metrics[-1] if metrics else {}
        rows.append(
            {
                "name": t.name,
                "run_dir": str(t.run_dir),
                "game": t.cfg.game,
                "bonus": t.cfg.bonus,
                "seed": t.cfg.seed,
                **t.overrides,
                "steps": last.get("global_step"),
                "budget": t.cfg.total_steps,
                "return_mean_100": last.get("return_mean_100"),
            }
        )
    return rows


def results_markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["| trial | steps / budget | final return_mean_100 |", "|---|---|---|"]
    for r in rows:
        ret = r["return_mean_100"]
        steps = "-" if r["steps"] is None else f"{r['steps']:,}"
        lines.append(f"| {r['name']} | {steps} / {r['budget']:,} | {'n/a' if ret is None else f'{ret:.1f}'} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# the command
def run(args: Any) -> int:
    """Execute ``partaware sweep``. Everything is checked (and nothing created) before the first trial."""
    import math

    file_data = load_sweep_file(Path(args.file)) if args.file else None
    sets = list(args.set)
    if args.total_steps is not None:
        sets.append(("total_steps", [args.total_steps]))
    spec = make_spec(args.preset, file_data, args.game, args.bonus, args.seeds, sets)
    name = args.preset or (file_data or {}).get("preset") or (Path(args.file).stem if args.file else "grid")
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{name}"
    threads = max(1, math.ceil(args.cpus_per_trial))
    trials = build_trials(spec, out, defaults={"torch_threads": threads, "env_threads": threads})
    plan_states(trials)
    require_ray()
    address = check_address(args.address)
    record = {"command": sys.argv, "preset": args.preset, "file": args.file, "spec": spec}
    failed = execute(
        trials,
        out,
        address=address,
        cpus_per_trial=args.cpus_per_trial,
        gpus_per_trial=args.gpus_per_trial,
        max_retries=args.max_retries,
        max_concurrent=args.max_concurrent,
        record=record,
    )
    rows = results(trials)
    md = results_markdown(rows)
    write_text_atomic(out / "results.json", json.dumps(rows, indent=2, default=str) + "\n")
    write_text_atomic(out / "results.md", md)
    print(md, end="")
    print(f"wrote {out / 'results.json'}, {out / 'results.md'}; each trial's run directory is {out}/<trial>")
    if failed:
        print(
            f"partaware: error: {len(failed)} of {len(trials)} trials failed: {', '.join(failed)} "
            f"(logs in {out / LOG_DIR}); run the same command again to retry them",
            file=sys.stderr,
        )
        return 1
    return 0
