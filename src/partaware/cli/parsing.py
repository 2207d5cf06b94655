"""What every command's parser shares: the parser that reports a bad flag in one line, argparse types that
check a value while parsing (before any work), and the ``train`` flags generated from
:class:`~partaware.config.TrainConfig`'s fields."""

from __future__ import annotations

import argparse
import dataclasses
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .. import checks
from ..checks import flag
from ..config import AGENT_DEFAULTS, AGENTS, PRESETS, PROTOCOL_DEFAULTS, TrainConfig
from ..errors import ConfigError, UsageError

#: an argparse ``type``: text in, a checked value out, ArgumentTypeError for a bad one
ArgType = Callable[[str], Any]


#: a help text that already says its default in its own words ("(default: the run's)", "off by default")
_SAYS_ITS_DEFAULT = re.compile(r"\(default\b|\bdefault:|\bby default\b", re.IGNORECASE)


def default_words(default: Any) -> str | None:
    """How ``--help`` says a default: ``on``/``off`` for a switch, a list's items, nothing for "not set"."""
    if default is None or default is argparse.SUPPRESS or default == []:
        return None
    if isinstance(default, bool):
        return "on" if default else "off"
    if isinstance(default, (list, tuple)):
        return " ".join(map(str, default))
    return str(default)


def with_default(help_text: str, default: Any) -> str:
    """``help_text`` with ``(default: ...)`` added once, unless the text already says its default."""
    words = default_words(default)
    if words is None or _SAYS_ITS_DEFAULT.search(help_text):
        return help_text
    return f"{help_text} (default: {words})"


class HelpFormatter(argparse.HelpFormatter):
    """Every option's default, said once and so that it reads right: nothing for a flag that only switches
    something on or off (``--overwrite``, ``--no-progress``: the flag says what it changes), ``on``/``off`` for a
    ``--x/--no-x`` pair, nothing where the help text says its default itself or there is none (``None``)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        help_text = action.help or ""
        if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            return help_text
        words = default_words(action.default)
        return with_default(help_text, words.replace("%", "%%") if words else None)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (a :class:`UsageError`), not a usage dump and an exit, and
    whose ``--help`` says each default once (:class:`HelpFormatter`)."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        if kw.get("formatter_class") in (None, argparse.HelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
            kw["formatter_class"] = HelpFormatter
        super().__init__(*args, **kw)
        # Let "-1e-4" be read as a (bad) value, not as an unknown option, so validation can say why.
        self._negative_number_matcher = re.compile(r"^-\d+$|^-\d*\.?\d+(e[-+]?\d+)?$")

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


# -- argparse types: every option of every command is checked while parsing, before any work -------------
def checked(check: Any, name: str, *args: Any, convert: Any = str, type_name: str = "value") -> ArgType:
    """An argparse type that converts the text, then runs a :mod:`partaware.checks` function on it."""

    def parse(text: str) -> Any:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {type_name} value: {text!r}") from None
        try:
            return check(name, value, *args)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix(flag(name) + " ")) from None

    parse.__name__ = type_name
    return parse


def int_arg(name: str, low: int, high: int | None = None) -> ArgType:
    return checked(checks.check_int, name, low, high, convert=int, type_name="int")


def float_arg(name: str, low: float | None = None, high: float | None = None, low_open: bool = False) -> ArgType:
    return checked(checks.check_float, name, low, high, low_open, convert=float, type_name="float")


def seed_arg(name: str = "seed") -> ArgType:
    return checked(checks.check_seed, name, convert=int, type_name="int")


def device_arg(name: str = "device") -> ArgType:
    return checked(checks.check_device, name)


def out_file_arg(name: str, *suffixes: str) -> ArgType:
    return checked(checks.check_output_file, name, suffixes)


def out_dir_arg(name: str) -> ArgType:
    return checked(checks.check_output_dir, name)


def input_file_arg(name: str) -> ArgType:
    return checked(checks.check_input_file, name)


def game_arg(text: str) -> str:
    from ..games import check_game

    try:
        check_game(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def existing_path(text: str) -> str:
    if not Path(text).exists():
        raise argparse.ArgumentTypeError(f"{text}: no such run directory or checkpoint file")
    return text


def add_progress_flag(p: argparse.ArgumentParser, what: str = "the progress bar") -> None:
    p.add_argument("--no-progress", dest="progress", action="store_false", help=f"hide {what}")


# -- the flags of `train`, one per TrainConfig field ---------------------------------------------------
#: the ``--help`` sections of train's config flags, by the family a field belongs to (its ``agent`` metadata)
FLAG_GROUPS: dict[str | None, tuple[str, str]] = {
    None: ("settings of every agent", "the game, the bonus, the environment protocol, the budget and the system"),
    "ppo": ("PPO (--agent ppo only)", "refused with --agent rainbow unless left at their defaults"),
    "rainbow": (
        "Rainbow (--agent rainbow only)",
        "their defaults are Dopamine's rainbow.gin as Taiga et al. ran it (docs/usage/rainbow.md gives each one's "
        "source); refused with --agent ppo unless left at their defaults",
    ),
}


def _number(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _family_default(name: str) -> str | None:
    """How ``--help`` says the default of a field that :func:`partaware.config.resolve` fills per agent family
    (for PPO, per preset) or per protocol, read from those tables: ``ppo 128, rainbow 1``; None for another."""
    if name == "protocol":
        return ", ".join(f"{agent} {protocol}" for agent, protocol in AGENTS.items())
    if all(name in values for values in PROTOCOL_DEFAULTS.values()):
        per = ", ".join(f"{protocol} {_number(values[name])}" for protocol, values in PROTOCOL_DEFAULTS.items())
        return f"per --protocol: {per}"
    presets = None
    if all(name in values for values in PRESETS.values()):
        presets = "per --preset: " + ", ".join(f"{preset} {_number(v[name])}" for preset, v in PRESETS.items())
    parts = []
    for agent, values in AGENT_DEFAULTS.items():
        if name in values:
            parts.append(f"{agent} {_number(values[name])}")
        elif agent == "ppo" and presets is not None:
            parts.append(f"ppo {presets}")
    if not parts:
        return None
    if parts == [f"ppo {presets}"]:  # a PPO-only field (its section says so)
        return presets
    return ("; " if presets else ", ").join(parts)


def _field_help(f: dataclasses.Field[Any]) -> str:
    """A field's ``--help``: its help text and its one default (the flags carry ``SUPPRESS``, so the formatter
    adds none); a field whose default depends on the agent, its preset or the protocol shows each one's."""
    help_text = f.metadata.get("help", "").replace("%", "%%")
    if f.metadata.get("agent") == "rainbow":  # under the Rainbow heading, "Rainbow: " says it twice
        help_text = help_text.removeprefix("Rainbow: ")
    if f.name == "bonus":  # the registry is the one list of bonuses, a plugin's among them
        from ..bonus.registry import available

        help_text += f": {', '.join(available())}, or one a --plugin registers"
    if f.default is dataclasses.MISSING:  # a list, empty by default: one flag per item
        return help_text + " (repeatable)"
    if f.default is None:
        by_family = _family_default(f.name)
        if by_family is not None:
            return f"{help_text} (default: {by_family})"
    return with_default(help_text, f.default)


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per TrainConfig field, in a ``--help`` section per agent family (:data:`FLAG_GROUPS`). Nothing
    is filled in for a flag not given (``SUPPRESS``), so the handler can tell what the user set
    (:func:`given_fields`). ``--plugin`` is repeatable and fills the list field ``plugins``."""
    groups = {family: parser.add_argument_group(title, about) for family, (title, about) in FLAG_GROUPS.items()}
    for f in dataclasses.fields(TrainConfig):
        group = groups[f.metadata.get("agent")]
        type_name = str(f.type).split(" |")[0]
        kw: dict[str, Any] = {"default": argparse.SUPPRESS, "dest": f.name, "help": _field_help(f)}
        if type_name == "bool":
            kw["action"] = argparse.BooleanOptionalAction
        elif type_name.startswith(("list", "tuple")):
            group.add_argument(flag(f.name.removesuffix("s")), action="append", metavar="SPEC", **kw)
            continue
        else:
            kw["type"] = {"int": int, "float": float}.get(type_name, str)
            kw["metavar"] = type_name.upper()
            if "choices" in f.metadata:
                kw["choices"] = f.metadata["choices"]
                kw["metavar"] = "{" + ",".join(f.metadata["choices"]) + "}"
        group.add_argument(flag(f.name), **kw)


def given_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The TrainConfig fields the command line set (every other one was left out of ``args``)."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig) if hasattr(args, f.name)}
