"""What a sweep is made of: the paper's presets, sweep files (TOML, or YAML), ``--set FIELD=V[,V...]`` typed
like the TrainConfig field it names, and the merge of all three into one spec of axes."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from ...checks import flag
from ...config import TrainConfig
from ...errors import ConfigError

INSTALL_HINT = 'the sweep engine needs Ray: pip install -e ".[sweep]" (or pip install "ray[tune]==2.60.0")'
#: the fields a grid may not set because the engine chooses them for every trial: the run directory
#: (OUT/<trial>) and the progress bar (a child's output goes to a log, not a terminal). Not
#: config.EXECUTION_FIELDS: a grid may well set the device, the precision or the thread counts of its trials.
ENGINE_FIELDS = frozenset({"run_dir", "progress"})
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


def parse_value(name: str, text: Any) -> Any:
    """A value for TrainConfig field ``name`` from ``--set`` text (or a sweep file's value), typed like the
    field. Raises ConfigError naming the field."""
    if name not in _FIELDS:
        raise ConfigError(f"--set {name}: no such train flag (see `partaware train --help`)")
    if name in ENGINE_FIELDS:
        raise ConfigError(f"--set {name}: the sweep chooses {flag(name)} itself for every trial")
    kind = str(_FIELDS[name].type)
    base = kind.split(" |")[0]
    if base.startswith("list"):  # a list of values is an axis here; one list value has its own flag
        raise ConfigError(f"--set {name}: give each value with {flag(name.removesuffix('s'))} instead")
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
