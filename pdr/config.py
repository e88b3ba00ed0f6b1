"""YAML configs mapped one-to-one onto frozen dataclasses; an unknown key is an error."""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pdr.errors import ConfigError

C = TypeVar("C")


def from_dict(cls: type[C], data: dict[str, Any], where: str = "config") -> C:
    """Build the frozen dataclass ``cls`` from ``data``; nested dataclasses recurse.

    Raises:
        ConfigError: on an unknown key (naming it and the known ones) or a non-mapping section.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(unknown)}; known keys: {', '.join(fields)}"
        )
    kwargs = {}
    for name, value in data.items():
        tp = hints[name]
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            value = from_dict(tp, value, f"{where}.{name}")
        elif typing.get_origin(tp) is tuple or tp is tuple:
            value = tuple(value)
        elif tp is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        elif typing.get_origin(tp) in (typing.Union, types.UnionType) and value is not None:
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if float in args and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e}") from None


def to_dict(cfg: Any) -> dict[str, Any]:
    """The plain-dict (YAML-ready) form of a config dataclass."""
    return dataclasses.asdict(cfg)


def load_config(cls: type[C], path: str | Path | None) -> C:
    """Load ``cls`` from a YAML file; None gives the dataclass defaults."""
    if path is None:
        return cls()
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    return from_dict(cls, data, str(path))
