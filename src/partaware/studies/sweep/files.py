"""Sweep files (TOML, or YAML when PyYAML is installed): read and checked whole before any of it is used.

A sweep file may hold ``preset``, ``games``, ``bonuses``, ``agents``, ``seeds``, ``set`` (train field -> one
value, or a list of values: a grid axis) and ``variants`` (a list of tables of train fields, each one trial
configuration). :class:`SweepFile` is its schema: every key, every type and every setting against the train
flag it names, so a mistake anywhere in the file is one :class:`~partaware.loaders.FileFormatError` line
that names the file and the field, never a traceback later in the grid's construction.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pydantic
from pydantic_core import PydanticCustomError

from ...config import AGENTS, TrainConfig
from ...errors import ConfigError
from ...loaders import FileFormatError, validate
from .spec import INSTALL_HINT, SWEEP_PRESETS, setting_value

SUFFIXES = (".toml", ".yaml", ".yml")


def _refusal(reason: str) -> PydanticCustomError:
    """A check's reason as the message itself (a plain ValueError would read "Value error, ...")."""
    return PydanticCustomError("sweep_file", reason)


def _checked(name: str, value: Any) -> Any:
    try:
        return setting_value(name, value)
    except ValueError as exc:
        raise _refusal(str(exc)) from None


def _one_setting(cls: type, value: Any, info: pydantic.ValidationInfo) -> Any:
    return _checked(info.field_name, value)


def _one_or_an_axis(cls: type, value: Any, info: pydantic.ValidationInfo) -> Any:
    if not isinstance(value, list):
        return _checked(info.field_name, value)
    if not value:
        raise _refusal("an empty list of values (an axis needs at least one)")
    return [_checked(info.field_name, item) for item in value]


def _settings_model(name: str, check: Any) -> type[pydantic.BaseModel]:
    """A table of train fields: any TrainConfig field as a key (nothing else), each value checked by
    ``check`` (:func:`~.spec.setting_value`: typed like the field, or text converted as ``--set`` would)."""
    fields: dict[str, Any] = {f.name: (Any, None) for f in dataclasses.fields(TrainConfig)}
    return pydantic.create_model(
        name,
        __config__=pydantic.ConfigDict(extra="forbid", protected_namespaces=()),
        __validators__={"check": pydantic.field_validator("*")(check)},
        **fields,
    )


#: a ``variants`` entry: one value per field
Variant = _settings_model("Variant", _one_setting)
#: the ``set`` table: one value per field, or a list of values (an axis of the grid)
Settings = _settings_model("Settings", _one_or_an_axis)


class SweepFile(pydantic.BaseModel):
    """The schema of a sweep file; :meth:`given` is what it sets, as :func:`~.spec.make_spec` takes it."""

    model_config = pydantic.ConfigDict(extra="forbid", strict=True, populate_by_name=True)

    preset: str | None = None
    games: list[str] | None = pydantic.Field(None, min_length=1)
    bonuses: list[str] | None = pydantic.Field(None, min_length=1)
    agents: list[str] | None = pydantic.Field(None, min_length=1)
    seeds: list[int] | None = pydantic.Field(None, min_length=1)
    settings: Settings | None = pydantic.Field(None, alias="set")  # type: ignore[valid-type]
    variants: list[Variant] | None = pydantic.Field(None, min_length=1)  # type: ignore[valid-type]

    @pydantic.field_validator("agents")
    @classmethod
    def _known_agents(cls, value: list[str] | None) -> list[str] | None:
        unknown = [a for a in value or [] if a not in AGENTS]
        if unknown:
            raise _refusal(f"unknown agent {unknown[0]!r}; choose from {', '.join(AGENTS)}")
        return value

    @pydantic.field_validator("preset")
    @classmethod
    def _known_preset(cls, value: str | None) -> str | None:
        if value is not None and value not in SWEEP_PRESETS:
            raise _refusal(f"unknown preset; choose from {', '.join(SWEEP_PRESETS)}")
        return value

    def given(self) -> dict[str, Any]:
        """The keys the file gives (``set`` under its own name), with their checked values."""
        return self.model_dump(by_alias=True, exclude_unset=True)


def _parse(path: Path, text: str) -> Any:
    """The TOML or YAML document of ``text``; a syntax error is one line naming the file."""
    if path.suffix.lower() == ".toml":
        import tomllib

        parse, errors = tomllib.loads, (tomllib.TOMLDecodeError,)
    else:
        try:
            import yaml
        except ImportError:
            raise ConfigError(f"--file {path}: YAML needs PyYAML; {INSTALL_HINT}, or write TOML") from None
        parse, errors = yaml.safe_load, (yaml.YAMLError,)
    try:
        return parse(text)
    except (*errors, RecursionError, ValueError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FileFormatError(f"{path}: not a readable sweep file: {reason}") from None


def read_sweep_file(path: Path) -> SweepFile:
    """A sweep file, read and checked whole. Raises one :class:`~partaware.loaders.FileFormatError` line
    naming the file (and the field) for anything that does not read as a sweep file."""
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ConfigError(f"--file {path}: write a .toml (or .yaml) sweep file")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{path}: not a readable sweep file: not UTF-8 text (byte {exc.start})") from None
    return validate(_parse(path, text), SweepFile, source=str(path))


def load_sweep_file(path: Path) -> dict[str, Any]:
    """What a sweep file sets (see :func:`read_sweep_file`), as :func:`~.spec.make_spec` takes it."""
    return read_sweep_file(path).given()
