"""Typed, validated configuration: frozen dataclasses built from TOML tables.

Every parameter file, scenario file and process config in the stack goes through
`from_mapping`, so that every bad file fails the same way: a `ConfigError` whose message names the
file and the dotted key, e.g. ``paper-plus.toml: key 'mass_kg': must be > 0, got -1.0``.

Rules of the mapping (derived from the dataclass's type hints, checked once per load):

- a key the dataclass does not have is an error (`unknown key`), a field without a default that is
  absent is an error (`missing key`);
- ``float`` accepts TOML integers and floats (not booleans); ``int`` accepts integers only;
- ``tuple[float, float, float]`` needs exactly three numbers, ``tuple[T, ...]`` any number of T;
- ``Literal["a", "b"]`` accepts one of those strings, and so does a string enum (`enum.StrEnum`), which
  it becomes; ``X | None`` accepts an absent key as None;
- ``dict[str, Any]`` is a free-form table, passed on to be validated by whoever reads it (a
  process config's scenario overrides);
- a nested dataclass is a TOML table; a union of dataclasses that each have a ``kind: Literal[...]``
  field is a tagged table chosen by its ``kind`` key.

Value checks that need more than a type (positive mass, a rate that divides another) live in the
dataclass's ``__post_init__``, which raises `InvalidValue(key, message)`; `from_mapping` turns that into
a `ConfigError` with the file and the full dotted key.

`apply_overrides` implements ``--set key=value``: the value is read as a TOML value when it parses as
one (``10``, ``1.5``, ``true``, ``[1, 2]``, ``"text"``) and as a bare string otherwise.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file or override is invalid. The message names the source and the key."""


class InvalidValue(ValueError):
    """Raised by a dataclass's ``__post_init__``: ``key`` is relative to that dataclass."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"key '{key}': {message}")
        self.key = key
        self.message = message


def _json_type(value: object) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list | tuple):
        return "array"
    if isinstance(value, Mapping):
        return "table"
    return type(value).__name__


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _printable(key: str) -> str:
    """A key as shown in a one-line message: control characters (a quoted TOML key may hold a newline)
    escaped."""
    return key if key.isprintable() else key.encode("unicode_escape").decode("ascii")


def _fail(source: str, key: str, message: str) -> ConfigError:
    return ConfigError(f"{source}: key '{_printable(key)}': {message}")


def _convert(tp: Any, value: Any, *, source: str, key: str) -> Any:
    """Convert one TOML value to the Python type ``tp``, or raise ConfigError naming ``key``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)

    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        members = [a for a in args if a is not type(None)]
        if all(dataclasses.is_dataclass(m) for m in members) and len(members) > 1:
            return _convert_tagged(members, value, source=source, key=key)
        if len(members) == 1:
            return _convert(members[0], value, source=source, key=key)
        first_error: ConfigError | None = None
        for member in members:
            try:
                return _convert(member, value, source=source, key=key)
            except ConfigError as exc:
                first_error = first_error or exc
        raise first_error or _fail(source, key, "has no valid type")
    if origin is typing.Literal:
        if value not in args or isinstance(value, bool):
            choices = ", ".join(repr(a) for a in args)
            raise _fail(source, key, f"must be one of {choices}, got {value!r}")
        return value
    if isinstance(tp, type) and issubclass(tp, enum.StrEnum):
        values = [member.value for member in tp]
        if value not in values or not isinstance(value, str):
            choices = ", ".join(repr(v) for v in values)
            raise _fail(source, key, f"must be one of {choices}, got {value!r}")
        return tp(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _fail(source, key, f"must be a number, got {_json_type(value)}")
        result = float(value)
        if not math.isfinite(result):
            raise _fail(source, key, f"must be finite, got {result}")
        return result
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(source, key, f"must be an integer, got {_json_type(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise _fail(source, key, f"must be true or false, got {_json_type(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise _fail(source, key, f"must be a string, got {_json_type(value)}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise _fail(source, key, f"must be an array, got {_json_type(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, source=source, key=f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise _fail(source, key, f"must have {len(args)} elements, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, source=source, key=f"{key}[{i}]") for i, (a, v) in pairs)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise _fail(source, key, f"must be a table, got {_json_type(value)}")
        return dict(value)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise _fail(source, key, f"must be a table, got {_json_type(value)}")
        return _build(tp, value, source=source, prefix=key)
    raise TypeError(f"config type {tp!r} is not supported (key '{key}')")  # a programming error


def _convert_tagged(members: list[Any], value: Any, *, source: str, key: str) -> Any:
    if not isinstance(value, Mapping):
        raise _fail(source, key, f"must be a table, got {_json_type(value)}")
    by_kind: dict[str, Any] = {}
    for member in members:
        hints = typing.get_type_hints(member)
        for kind in typing.get_args(hints["kind"]):
            by_kind[kind] = member
    kind = value.get("kind")
    if not isinstance(kind, str) or kind not in by_kind:  # an array or table cannot be a dict key
        choices = ", ".join(repr(k) for k in by_kind)
        raise _fail(source, _join(key, "kind"), f"must be one of {choices}, got {kind!r}")
    return _build(by_kind[kind], value, source=source, prefix=key)


def _build(cls: type[T], data: Mapping[str, Any], *, source: str, prefix: str) -> T:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        expected = ", ".join(fields)
        raise ConfigError(
            f"{source}: unknown key '{_printable(_join(prefix, unknown[0]))}' (expected one of: {expected})"
        )
    kwargs: dict[str, Any] = {}
    for name, field in fields.items():
        full = _join(prefix, name)
        if name not in data:
            no_default = field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING
            if no_default:
                raise ConfigError(f"{source}: missing key '{full}'")
            continue
        kwargs[name] = _convert(hints[name], data[name], source=source, key=full)
    try:
        return cls(**kwargs)
    except InvalidValue as exc:
        raise _fail(source, _join(prefix, exc.key), exc.message) from None
    except ValueError as exc:  # a class validating with plain ValueErrors (e.g. ZenohOptions)
        if prefix:
            raise _fail(source, prefix, str(exc)) from None
        raise ConfigError(f"{source}: {exc}") from None


def from_mapping(cls: type[T], data: Mapping[str, Any], *, source: str) -> T:
    """Build and validate the frozen dataclass ``cls`` from a TOML-like mapping.

    ``source`` names where the data came from (a file name) and starts every error message.
    """
    return _build(cls, data, source=source, prefix="")


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing or unreadable file or bad TOML becomes a ConfigError naming the file."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: invalid TOML: not UTF-8 text") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise ConfigError(f"{path}: invalid TOML: nested too deeply") from None
    except OSError as exc:  # permission denied, an unreadable device ...
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None


def load_file(cls: type[T], path: str | Path, *, overrides: Mapping[str, Any] | None = None) -> T:
    """Read ``path`` and build ``cls`` from it, after merging ``overrides`` (a nested mapping)."""
    data = read_toml(path)
    if overrides:
        data = merge(data, overrides)
    return from_mapping(cls, data, source=Path(path).name)


def parse_override(text: str) -> tuple[str, Any]:
    """Parse one ``--set key=value``: the key is dotted, the value a TOML value or a bare string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {text!r}: expected key=value")
    if any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: the key has an empty part")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    except RecursionError:
        raise ConfigError(f"--set {key}=...: the value is nested too deeply") from None
    return key, value


def overrides_to_mapping(items: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Turn ``["a.b=1", "c=x"]`` into the nested mapping ``{"a": {"b": 1}, "c": "x"}``."""
    result: dict[str, Any] = {}
    for text in items:
        key, value = parse_override(text)
        node = result
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {text!r}: '{part}' is set to a value and used as a table")
            node = child
        node[parts[-1]] = value
    return result


def merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge two mappings: tables merge key by key, anything else in ``top`` replaces ``base``.

    A table whose ``kind`` changes (``--set disturbance.force_n.kind=none``) replaces the old table
    instead: the old kind's keys would not belong to the new one.
    """
    result = dict(base)
    for key, value in top.items():
        below = result.get(key)
        same_kind = (
            not isinstance(value, Mapping)
            or "kind" not in value
            or (isinstance(below, Mapping) and below.get("kind") == value["kind"])
        )
        if isinstance(value, Mapping) and isinstance(below, Mapping) and same_kind:
            result[key] = merge(below, value)
        else:
            result[key] = value
    return result


def to_mapping(obj: Any) -> Any:
    """The inverse of `from_mapping`: a dataclass as plain TOML-like data (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        items = ((f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init)
        return {name: to_mapping(value) for name, value in items if value is not None}
    if isinstance(obj, tuple | list):
        return [to_mapping(v) for v in obj]
    return obj
