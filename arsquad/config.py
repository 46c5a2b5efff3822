"""Strict YAML <-> frozen dataclass mapping, shared by every config in arsquad.

The dataclasses are the schema; YAML only serialises them. Loading is strict: an unknown key,
a missing key, a wrong type or a value that fails the dataclass's own check is a ConfigError
whose one-line message names the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from arsquad.errors import UserError

T = TypeVar("T")


class ConfigError(UserError):
    """A config file or value that cannot be used; the message is one line naming file and key."""


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _at(source: str, key: str) -> str:
    """Error prefix: "file: key" (or just "file" at the top level)."""
    return f"{source}: {key}" if key else source


def _convert(value: Any, tp: Any, source: str, key: str) -> Any:
    """Convert a YAML value to the annotated type `tp`, or raise ConfigError naming file and key."""
    where = _at(source, key)
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        non_none = [a for a in args if a is not type(None)]
        errors = []
        for a in non_none:
            try:
                return _convert(value, a, source, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: bad value {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: must be one of {', '.join(map(repr, args))}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], source, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, source, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, source, key)
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        return dict(value)  # checked by whoever consumes it (e.g. task overrides, strictly)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config field type {_type_name(tp)} at {where}")


def from_dict(cls: type[T], data: Any, source: str, key: str = "") -> T:
    """Build dataclass `cls` from a mapping, strictly. `source` names the file (or origin) in
    every error, `key` the path of this mapping inside it ("" at the top)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{_at(source, key)}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields), key=str)
    if unknown:
        raise ConfigError(f"{_at(source, _key(key, unknown[0]))}: unknown key (known: {', '.join(fields)})")
    kwargs = {}
    for name, field in fields.items():
        if name not in data:
            has_default = (
                field.default is not dataclasses.MISSING
                or field.default_factory is not dataclasses.MISSING
            )
            if has_default:
                continue
            raise ConfigError(f"{_at(source, _key(key, name))}: missing key")
        kwargs[name] = _convert(data[name], hints[name], source, _key(key, name))
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # a check in __post_init__: "key: message"
        raise ConfigError(f"{source}: {exc}") from None


def _key(parent: str, name: str) -> str:
    return f"{parent}.{name}" if parent else str(name)


def to_dict(obj: Any) -> Any:
    """Plain YAML-ready data (dicts, lists, scalars) from a (nested) dataclass."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    return obj


def read_yaml(path: Path) -> Any:
    """Parse a YAML file; a missing or malformed file is a one-line ConfigError."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark else ""
        raise ConfigError(f"{path}: not valid YAML{line}") from None


def load(cls: type[T], path: Path) -> T:
    """Load dataclass `cls` from a YAML file, strictly."""
    return from_dict(cls, read_yaml(path), str(path))


def check(condition: bool, key: str, message: str) -> None:
    """Raise ConfigError("key: message") unless `condition`; used in dataclass __post_init__."""
    if not condition:
        raise ConfigError(f"{key}: {message}")


def resolve_named(name_or_path: str | Path, folder: str, kind: str) -> Path:
    """A shipped config under arsquad/configs/<folder>/ by name, or a path to a user's file."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise ConfigError(f"{p}: no such {kind} file")
        return p
    shipped = Path(__file__).parent / "configs" / folder / f"{name_or_path}.yaml"
    if not shipped.exists():
        names = ", ".join(shipped_names(folder))
        raise ConfigError(f"{name_or_path}: no such {kind} (shipped: {names}; or give a .yaml path)")
    return shipped


def shipped_names(folder: str) -> list[str]:
    """Names of the shipped configs in arsquad/configs/<folder>/."""
    return sorted(p.stem for p in (Path(__file__).parent / "configs" / folder).glob("*.yaml"))
