"""YAML configs mapped one-to-one onto frozen dataclasses; an unknown key is an error.

Every value is checked against its field's type hint, with no coercion: ``bool`` takes only
``true``/``false``; ``int`` only an integer (not ``2.0``, not ``true``); ``float`` an integer or
a number, finite; ``str`` a string; ``Literal[...]`` one of its choices; ``X | None`` ``null``
or an ``X``; ``tuple[X, ...]`` (and fixed-length tuples) a list of ``X``; a nested dataclass a
mapping. Ranges are each dataclass's own ``__post_init__`` checks. Errors name the file and the
key path (``configs/x.yaml: solver.max_iterations: expected an integer, got 2.5 (float)``).

YAML is read with PyYAML's safe loader, its plain scalars resolved as YAML 1.2 does: only
``true``/``false`` are booleans (``off``, ``no`` and ``yes`` are strings, so ``height: off``
means ``"off"``), and ``1e-8`` is a number (YAML 1.1 wants ``1.0e-8``).
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml

from pdr.errors import ConfigError

C = TypeVar("C")
_BOOL = "tag:yaml.org,2002:bool"


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` (no tag builds an object) with YAML 1.2 booleans and ``1e-8`` floats."""


_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != _BOOL]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(_BOOL, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"),
                              list("tTfF"))  # fmt: skip
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)  # fmt: skip


def _describe(tp: Any) -> str:
    """What a value of type hint ``tp`` must be, in words."""
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    if typing.get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(c) for c in typing.get_args(tp))
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _describe(a) for a in typing.get_args(tp))
    if tp is tuple or typing.get_origin(tp) is tuple:
        return "a list"
    names = {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}
    return names[tp]


def _wrong(key: str, tp: Any, value: Any) -> ConfigError:
    return ConfigError(f"{key}: expected {_describe(tp)}, got {value!r} ({type(value).__name__})")


def _check(tp: Any, value: Any, key: str) -> Any:
    """``value`` as the type hint ``tp`` wants it (an int widened to float, a list to a tuple).

    Raises:
        ConfigError: naming ``key`` (the file is added by :func:`from_dict`).
    """
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _build(tp, value, key)
    if origin is Literal:
        if any(type(value) is type(c) and value == c for c in args):
            return value
        raise _wrong(key, tp, value)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in (a for a in args if a is not type(None)):
            try:
                return _check(arg, value, key)
            except ConfigError:
                pass
        raise _wrong(key, tp, value)
    if tp is tuple or origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _wrong(key, tp, value)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif args and len(args) != len(value):
            raise ConfigError(f"{key}: expected a list of {len(args)}, got {len(value)} items")
        elif not args:
            args = (Any,) * len(value)
        return tuple(
            v if a is Any else _check(a, v, f"{key}[{i}]")
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
        raise _wrong(key, tp, value)
    if tp in (bool, int, str):
        if isinstance(value, tp) and not (tp is int and isinstance(value, bool)):
            return value
        raise _wrong(key, tp, value)
    raise TypeError(f"{key}: config fields of type {tp!r} are not supported")


def _build(cls: type[C], data: Any, prefix: str) -> C:
    """``cls`` from the mapping ``data`` found at key path ``prefix`` ("" at the top)."""
    at = f"{prefix}: " if prefix else ""
    if not isinstance(data, dict):
        raise ConfigError(f"{at}expected a mapping, got {data!r} ({type(data).__name__})")
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(str(k) for k in data if k not in fields)
    if unknown:
        raise ConfigError(
            f"{at}unknown key(s) {', '.join(unknown)}; known keys: {', '.join(fields)}"
        )
    kwargs = {n: _check(hints[n], v, f"{prefix}.{n}" if prefix else n) for n, v in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{at}{e}") from None


def from_dict(cls: type[C], data: dict[str, Any], where: str = "config") -> C:
    """Build the frozen dataclass ``cls`` from ``data``; nested dataclasses recurse.

    ``where`` (a file name) is named first in errors.

    Raises:
        ConfigError: on an unknown key (naming it and the known ones), a value of the wrong type
            (naming the key path, the expected type and the value) or one a dataclass refuses.
    """
    try:
        return _build(cls, data, "")
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None


def from_overrides(cls: type[C], items: list[str], where: str) -> C:
    """``cls``'s defaults with ``NAME=VALUE`` items (its top-level fields) in their place.

    Each VALUE is read as a YAML scalar, as in a config file (``1e-8``, ``true``), and checked as
    :func:`from_dict` checks it; ``where`` (e.g. the command-line option) is named in errors.

    Raises:
        ConfigError: an item that is not ``NAME=VALUE``, or what :func:`from_dict` raises.
    """
    data: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise ConfigError(f"{where}: {item!r} is not NAME=VALUE")
        try:
            data[name] = yaml.load(text, Loader=_Loader)
        except yaml.YAMLError:
            raise ConfigError(f"{where}: {item!r}: {text!r} is not a YAML value") from None
    return from_dict(cls, data, where)


def to_dict(cfg: Any) -> dict[str, Any]:
    """The plain-dict (YAML-ready) form of a config dataclass."""
    return dataclasses.asdict(cfg)


def load_config(cls: type[C], path: str | Path | None) -> C:
    """Load ``cls`` from a YAML file; None gives the dataclass defaults."""
    if path is None:
        return cls()
    path = Path(path)
    try:
        data = yaml.load(path.read_text(), Loader=_Loader)  # a SafeLoader: no tags build objects
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    return from_dict(cls, {} if data is None else data, str(path))
