"""The zenoh payload schema (docs/design.md §6): typed records, their JSON encoding and validation.

Every payload is a UTF-8 JSON object with a ``schema`` field naming its record type and version::

    {"schema":"quav.truth/1","vehicle":1,"run_id":7,"t_s":0.02,"t_us":20000,"pos_enu_m":[0.0,0.0,1.0],...}

Records are frozen dataclasses, validated when constructed, so a producer cannot build (and therefore
cannot publish) an invalid payload, and `decode` validates through the same checks. Each field is
declared with its wire check (the small `_Int`/`_Float`/`_Vector`/... table below); the per-class
list of checks is built once, when the class is defined.

Wire rules:

- Vectors are JSON lists of numbers and tuples of floats in Python. Numbers are finite: the NaN and
  Infinity tokens that Python's JSON decoder accepts are rejected, and `encode` never writes them.
- Booleans are not numbers: ``true`` is rejected where an integer or a number is expected, and an
  integer field rejects ``2.0``. ``vehicle`` is 1..255 (the MAVLink system id), ``run_id`` 0..2**31-1,
  ``seq`` and ``t_us`` 0..2**63-1 (an int64 recording column).
- Fields are required; fields whose type allows null (``mass_hat_kg``, ``d_hat_f_n``, ...) must still
  be present, as null.
- ``t_s`` must be exactly ``t_us / 1e6`` (an IEEE division, as every language computes it), so that
  files and topics join exactly on time.
- Unknown extra fields are ignored, so that producers can add fields without breaking older consumers
  ("add fields freely"); they are not kept on the record and not re-encoded. Renaming or removing a
  field, or changing its meaning, takes a new schema version.

Recordings (docs/design.md §7) use `columns`, `column_kinds`, `flatten` and `unflatten`: one column per
scalar field, vectors flattened to ``name_0, name_1, ...``. A record type has a fixed set of columns:
fixed-length vectors give one column per element, and a null vector gives empty cells (None). The
variable-length fields have a fixed recording width, padded with None when shorter: ``motor_cmd`` 4
columns (a quadrotor; longer commands cannot be flattened), ``err_norm_pred_m`` 50 columns (DESIGN
§8's default horizon, 1 s at 50 Hz).
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, ClassVar, TypeVar, overload

import orjson

from quav_sitl.contracts.params import StateSource

__all__ = [
    "SCHEMAS",
    "Alert",
    "Forecast",
    "Record",
    "SchemaError",
    "Telemetry",
    "Truth",
    "column_kinds",
    "columns",
    "decode",
    "encode",
    "flatten",
    "unflatten",
]


class SchemaError(ValueError):
    """A payload or record that does not match its schema; the message says exactly why.

    `kind` names the kind of rejection without the offending value ("payload is not valid JSON",
    "unknown schema", "quav.telemetry/1: field 'pos_enu_m'"), so that a consumer can count rejections
    and log the first of each kind without a hostile sender choosing how many kinds there are. It
    defaults to the message.
    """

    def __init__(self, message: str, *, kind: str | None = None) -> None:
        super().__init__(message)
        self.kind = message if kind is None else kind


class _Invalid(Exception):
    """A field check's reason ("must be finite, got nan"); the record adds the schema and field name."""


def _type_name(value: object) -> str:
    """The JSON type name of a decoded value ("list" for arrays); a qualified name for anything else."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list | tuple):
        return "list"
    if isinstance(value, dict):
        return "object"
    kind = type(value)
    return kind.__qualname__ if kind.__module__ == "builtins" else f"{kind.__module__}.{kind.__qualname__}"


def _is_missing(cell: object) -> bool:
    """Whether a recording cell is empty: None, or NaN (how a numeric column holds an empty cell)."""
    return cell is None or (isinstance(cell, float) and cell != cell)


def _to_float(value: Any) -> float:
    """A finite float from an int or float (not a bool); raises `_Invalid` with the reason otherwise."""
    if type(value) is not float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise _Invalid(f"must be a number, got {_type_name(value)}")
        try:
            value = float(value)
        except OverflowError:
            raise _Invalid("must be finite, got an integer too large for a float") from None
    if not math.isfinite(value):
        raise _Invalid(f"must be finite, got {value!r}")
    return value


# ---------------------------------------------------------------------------------------------------------
# Field checks. Each takes a decoded JSON value or a Python value, returns the normalised value (ints to
# floats for numbers, lists and arrays to tuples for vectors) or raises `_Invalid`. `kind` and `width` give
# a field's recording columns; `flat` and `unflat` convert between a value and its cells.


@dataclass(frozen=True)
class _Int:
    minimum: int
    maximum: int | None = None
    kind: ClassVar[str] = "int"
    width: ClassVar[int] = 0  # a scalar: one column named after the field

    def check(self, value: Any) -> int:
        if type(value) is not int:
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise _Invalid(f"must be an integer, got {_type_name(value)}")
            value = int(value)
        if value < self.minimum:
            raise _Invalid(f"must be >= {self.minimum}, got {value}")
        if self.maximum is not None and value > self.maximum:
            raise _Invalid(f"must be <= {self.maximum}, got {value}")
        return value

    def flat(self, name: str, value: Any) -> tuple[Any, ...]:
        return (value,)

    def unflat(self, cells: Sequence[Any]) -> Any:
        return cells[0]


@dataclass(frozen=True)
class _Float:
    minimum: int | None = None
    exclusive: bool = False  # minimum excluded: "> 0" rather than ">= 0"
    nullable: bool = False
    kind: ClassVar[str] = "float"
    width: ClassVar[int] = 0

    def check(self, value: Any) -> float | None:
        if type(value) is float and value - value == 0.0:  # the common case: a finite float
            number = value
        elif value is None and self.nullable:
            return None
        elif self.nullable and (isinstance(value, bool) or not isinstance(value, numbers.Real)):
            raise _Invalid(f"must be a number or null, got {_type_name(value)}")
        else:
            number = _to_float(value)
        if self.minimum is not None and (
            number < self.minimum or (self.exclusive and number == self.minimum)
        ):
            raise _Invalid(f"must be {'>' if self.exclusive else '>='} {self.minimum}, got {number!r}")
        return number

    def flat(self, name: str, value: Any) -> tuple[Any, ...]:
        return (value,)

    def unflat(self, cells: Sequence[Any]) -> Any:
        return None if self.nullable and _is_missing(cells[0]) else cells[0]


@dataclass(frozen=True)
class _Bool:
    kind: ClassVar[str] = "bool"
    width: ClassVar[int] = 0

    def check(self, value: Any) -> bool:
        if type(value) is not bool:
            raise _Invalid(f"must be a boolean, got {_type_name(value)}")
        return value

    def flat(self, name: str, value: Any) -> tuple[Any, ...]:
        return (value,)

    def unflat(self, cells: Sequence[Any]) -> Any:
        cell = cells[0]  # recordings hold booleans as 0/1
        if isinstance(cell, numbers.Integral) and not isinstance(cell, bool) and cell in (0, 1):
            return bool(cell)
        return cell


@dataclass(frozen=True)
class _Str:
    nonempty: bool = False
    choices: tuple[str, ...] = ()
    kind: ClassVar[str] = "str"
    width: ClassVar[int] = 0

    def check(self, value: Any) -> str:
        if type(value) is not str:
            if not isinstance(value, str):
                raise _Invalid(f"must be a string, got {_type_name(value)}")
            value = str(value)
        if not value.isascii():
            try:
                value.encode("utf-8")
            except UnicodeEncodeError:  # JSON can escape one ("\ud800"); no UTF-8 file can hold it
                raise _Invalid("must be valid Unicode text, got a lone surrogate") from None
        if self.choices and value not in self.choices:
            raise _Invalid(f"must be one of {', '.join(self.choices)}, got {value!r}")
        if self.nonempty and not value:
            raise _Invalid("must be a nonempty string, got ''")
        return value

    def flat(self, name: str, value: Any) -> tuple[Any, ...]:
        return (value,)

    def unflat(self, cells: Sequence[Any]) -> Any:
        return cells[0]


@dataclass(frozen=True)
class _Vector:
    """A list of finite numbers: `min_len` to `max_len` long (None: unbounded); `width` recording columns."""

    min_len: int
    max_len: int | None
    width: int
    nullable: bool = False
    kind: ClassVar[str] = "float"

    def _expected(self) -> str:
        if self.min_len == self.max_len:
            text = f"a list of {self.min_len} numbers"
        elif self.max_len is None:
            text = f"a list of at least {self.min_len} number{'' if self.min_len == 1 else 's'}"
        else:
            text = f"a list of {self.min_len} to {self.max_len} numbers"
        return f"{text} or null" if self.nullable else text

    def check(self, value: Any) -> tuple[float, ...] | None:
        if type(value) is list and self.min_len <= len(value) <= (self.max_len or len(value)):
            for element in value:  # the common case: finite floats
                if type(element) is not float or element - element != 0.0:
                    break
            else:
                return tuple(value)
        if value is None and self.nullable:
            return None
        if type(value) is not list and type(value) is not tuple:
            to_list = getattr(value, "tolist", None)  # a numpy array
            if to_list is not None:
                value = to_list()
            if not isinstance(value, list | tuple):
                raise _Invalid(f"must be {self._expected()}, got {_type_name(value)}")
        length = len(value)
        if length < self.min_len or (self.max_len is not None and length > self.max_len):
            raise _Invalid(f"must be {self._expected()}, got a list of {length}")
        out = []
        for index, element in enumerate(value):
            if type(element) is not float or element - element != 0.0:  # not a finite float
                try:
                    element = _to_float(element)
                except _Invalid as error:
                    raise _Invalid(f"element {index} {error}") from None
            out.append(element)
        return tuple(out)

    def flat(self, name: str, value: Any) -> tuple[Any, ...]:
        if value is None:
            return (None,) * self.width
        if len(value) > self.width:
            raise ValueError(
                f"field {name!r} has {len(value)} values; its recording columns hold at most {self.width}"
            )
        return (*value, *(None,) * (self.width - len(value)))

    def unflat(self, cells: Sequence[Any]) -> Any:
        if self.nullable and all(_is_missing(cell) for cell in cells):
            return None
        values = list(cells)
        if self.min_len != self.max_len:  # variable length: drop the padding
            while values and _is_missing(values[-1]):
                values.pop()
        return [None if _is_missing(value) else value for value in values]


_Spec = _Int | _Float | _Bool | _Str | _Vector

_VEHICLE = _Int(minimum=1, maximum=255)  # the MAVLink system id
_RUN_ID = _Int(minimum=0, maximum=2**31 - 1)
_COUNT = _Int(minimum=0, maximum=2**63 - 1)  # fits an int64 recording column
_NONNEGATIVE = _Float(minimum=0)
_POSITIVE = _Float(minimum=0, exclusive=True)
_REAL = _Float()
_VEC3 = _Vector(3, 3, width=3)
_VEC3_OR_NULL = _Vector(3, 3, width=3, nullable=True)


def _field(spec: _Spec) -> Any:
    """A required, keyword-only dataclass field carrying its wire check."""
    return field(metadata={"spec": spec})


class _Record:
    """Validation shared by the record types; `_checked` fills in the class variables."""

    SCHEMA: ClassVar[str]
    _SPECS: ClassVar[tuple[tuple[str, _Spec], ...]]
    _CHECKS: ClassVar[tuple[tuple[str, Callable[[Any], Any]], ...]]
    _NAMES: ClassVar[tuple[str, ...]]

    def __post_init__(self) -> None:
        for name, value in _check_fields(type(self), self.__dict__).items():
            object.__setattr__(self, name, value)


def _check_fields(cls: type[_Record], values: Mapping[str, Any]) -> dict[str, Any]:
    """The record's field values, checked and normalised, from a mapping holding them (and maybe more)."""
    checked = {}
    for name, check in cls._CHECKS:
        try:
            checked[name] = check(values[name])
        except KeyError:
            message = f"{cls.SCHEMA}: missing field {name!r}"
            raise SchemaError(message, kind=message) from None
        except _Invalid as error:
            kind = f"{cls.SCHEMA}: field {name!r}"
            raise SchemaError(f"{kind} {error}", kind=kind) from None
    t_exact = checked["t_us"] / 1e6
    if checked["t_s"] != t_exact:
        raise SchemaError(
            f"{cls.SCHEMA}: field 't_s' must equal t_us / 1e6 = {t_exact!r}, got {checked['t_s']!r}",
            kind=f"{cls.SCHEMA}: field 't_s'",
        )
    return checked


_R = TypeVar("_R", bound=_Record)


def _checked(cls: type[_R]) -> type[_R]:
    """Store the class's field checks, once, from its dataclass fields' metadata."""
    cls._SPECS = tuple((f.name, f.metadata["spec"]) for f in fields(cls))  # type: ignore[arg-type]
    cls._CHECKS = tuple((name, spec.check) for name, spec in cls._SPECS)
    cls._NAMES = tuple(name for name, _ in cls._SPECS)
    return cls


@_checked
@dataclass(frozen=True, kw_only=True)
class Telemetry(_Record):
    """The controller's view of one vehicle at one control step (``quav/{v}/telemetry``)."""

    SCHEMA: ClassVar[str] = "quav.telemetry/1"

    vehicle: int = _field(_VEHICLE)
    run_id: int = _field(_RUN_ID)
    seq: int = _field(_COUNT)
    t_s: float = _field(_NONNEGATIVE)
    t_us: int = _field(_COUNT)
    pos_enu_m: tuple[float, float, float] = _field(_VEC3)
    vel_enu_mps: tuple[float, float, float] = _field(_VEC3)
    ref_enu_m: tuple[float, float, float] = _field(_VEC3)
    err_enu_m: tuple[float, float, float] = _field(_VEC3)
    err_norm_m: float = _field(_NONNEGATIVE)
    euler_rad: tuple[float, float, float] = _field(_VEC3)
    euler_cmd_rad: tuple[float, float, float] = _field(_VEC3)
    u1_n: float = _field(_REAL)
    u2_nm: tuple[float, float, float] = _field(_VEC3)
    mass_hat_kg: float | None = _field(_Float(nullable=True))
    d_hat_f_n: tuple[float, float, float] | None = _field(_VEC3_OR_NULL)
    sigma1: tuple[float, float, float] | None = _field(_VEC3_OR_NULL)
    sigma2: tuple[float, float, float] | None = _field(_VEC3_OR_NULL)
    motor_cmd: tuple[float, ...] = _field(_Vector(0, 16, width=4))
    armed: bool = _field(_Bool())
    mode: str = _field(_Str(nonempty=True))
    state_source: str = _field(_Str(choices=tuple(s.value for s in StateSource)))


@_checked
@dataclass(frozen=True, kw_only=True)
class Truth(_Record):
    """The plant's true state and disturbances (``quav/{v}/truth``)."""

    SCHEMA: ClassVar[str] = "quav.truth/1"

    vehicle: int = _field(_VEHICLE)
    run_id: int = _field(_RUN_ID)
    t_s: float = _field(_NONNEGATIVE)
    t_us: int = _field(_COUNT)
    pos_enu_m: tuple[float, float, float] = _field(_VEC3)
    vel_enu_mps: tuple[float, float, float] = _field(_VEC3)
    euler_rad: tuple[float, float, float] = _field(_VEC3)
    mass_kg: float = _field(_POSITIVE)
    d_f_n: tuple[float, float, float] = _field(_VEC3)
    d_tau_nm: tuple[float, float, float] = _field(_VEC3)


@_checked
@dataclass(frozen=True, kw_only=True)
class Forecast(_Record):
    """A forecast of the tracking-error norm, one value per `dt_s` step (``quav/{v}/forecast``)."""

    SCHEMA: ClassVar[str] = "quav.forecast/1"

    vehicle: int = _field(_VEHICLE)
    run_id: int = _field(_RUN_ID)
    t_s: float = _field(_NONNEGATIVE)
    t_us: int = _field(_COUNT)
    dt_s: float = _field(_POSITIVE)
    horizon_s: float = _field(_POSITIVE)
    err_norm_pred_m: tuple[float, ...] = _field(_Vector(1, None, width=50))
    model: str = _field(_Str())


@_checked
@dataclass(frozen=True, kw_only=True)
class Alert(_Record):
    """A tracking-error alert raised (or cleared) by the predictor (``quav/{v}/alerts``)."""

    SCHEMA: ClassVar[str] = "quav.alert/1"

    vehicle: int = _field(_VEHICLE)
    run_id: int = _field(_RUN_ID)
    t_s: float = _field(_NONNEGATIVE)
    t_us: int = _field(_COUNT)
    level: str = _field(_Str(choices=("warning", "critical", "clear")))
    peak_pred_m: float = _field(_REAL)
    threshold_m: float = _field(_REAL)
    horizon_s: float = _field(_REAL)
    message: str = _field(_Str())


Record = Telemetry | Truth | Forecast | Alert
_RecordT = TypeVar("_RecordT", Telemetry, Truth, Forecast, Alert)

# JSON through orjson: at 5,000 samples a second (100 vehicles at 50 Hz into one predictor) the
# standard library's json costs ~17 µs to parse a telemetry sample and ~40 µs to write one, orjson ~3 µs
# each. Records hold only finite floats, ints within int64, strings, booleans and tuples, which orjson
# writes as the standard library would (floats in their shortest round-trip form). A payload orjson
# cannot parse is parsed again by the standard library, so that what it accepts beyond strict JSON
# (NaN and Infinity tokens, lone surrogates) is refused by the field checks with their exact messages.
_ASCII_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False)

SCHEMAS: MappingProxyType[str, type[Record]] = MappingProxyType(
    {cls.SCHEMA: cls for cls in (Alert, Forecast, Telemetry, Truth)}
)


def encode(record: Record) -> bytes:
    """The record as a compact UTF-8 (ASCII) JSON object with its ``schema`` field first."""
    if not isinstance(record, _Record):
        raise TypeError(f"expected a schema record, got {type(record).__name__}")
    payload: dict[str, Any] = {"schema": record.SCHEMA}
    for name in record._NAMES:
        payload[name] = getattr(record, name)
    out = orjson.dumps(payload)
    if not out.isascii():  # a non-ASCII string (rare): escaped as the standard library does
        out = _ASCII_JSON.encode(payload).encode("ascii")
    return out


@overload
def decode(data: bytes | bytearray | memoryview | str, expected: type[_RecordT]) -> _RecordT: ...
@overload
def decode(data: bytes | bytearray | memoryview | str, expected: None = None) -> Record: ...
def decode(data: bytes | bytearray | memoryview | str, expected: type[Record] | None = None) -> Record:
    """Parse and validate one payload; with `expected`, only that record type is accepted.

    Raises `SchemaError` with the reason for anything that is not a valid payload (its `kind` is one of
    a fixed set: the ``payload ...`` and ``... schema`` kinds below, or a field of the record type).
    """
    if expected is not None and expected not in SCHEMAS.values():
        raise TypeError(f"expected must be a schema record type, got {expected!r}")
    not_json = "payload is not valid JSON"
    try:
        text = data if isinstance(data, str) else str(data, "utf-8")
    except UnicodeDecodeError as error:
        reason = f"not UTF-8 ({error.reason} at byte {error.start})"
        raise SchemaError(f"{not_json}: {reason}", kind=not_json) from None
    try:
        try:
            obj = orjson.loads(text)
        except json.JSONDecodeError:  # orjson's is json's: what orjson refuses (NaN, Infinity, lone
            obj = json.loads(text)  # surrogates, huge numbers) gets the standard library's reading
    except json.JSONDecodeError as error:
        raise SchemaError(f"{not_json}: {error.msg} at char {error.pos}", kind=not_json) from None
    except RecursionError:
        raise SchemaError(f"{not_json}: nested too deeply", kind=not_json) from None
    except ValueError as error:  # e.g. an integer with more digits than Python converts
        raise SchemaError(f"{not_json}: {error}", kind=not_json) from None
    if type(obj) is not dict:
        kind = "payload must be a JSON object"
        raise SchemaError(f"{kind}, got {_type_name(obj)}", kind=kind)
    try:
        name = obj["schema"]
    except KeyError:
        raise SchemaError("payload has no 'schema' field") from None
    if type(name) is not str:
        kind = "payload field 'schema' must be a string"
        raise SchemaError(f"{kind}, got {_type_name(name)}", kind=kind)
    if expected is not None:
        if name != expected.SCHEMA:
            kind = f"expected schema {expected.SCHEMA!r}"
            raise SchemaError(f"{kind}, got {name!r}", kind=kind)
        cls = expected
    else:
        try:
            cls = SCHEMAS[name]
        except KeyError:
            known = ", ".join(sorted(SCHEMAS))
            raise SchemaError(f"unknown schema {name!r} (known: {known})", kind="unknown schema") from None
    # Build the record from values checked by the same checks as its __post_init__, without checking
    # them twice (a frozen dataclass's __init__ alone costs about as much as json.loads here).
    record = object.__new__(cls)
    record.__dict__.update(_check_fields(cls, obj))
    return record


# ---------------------------------------------------------------------------------------------------------
# Recording columns (docs/design.md §7).


def _record_class(cls: type[Record]) -> type[Record]:
    if cls not in SCHEMAS.values():
        raise TypeError(f"expected a schema record type, got {cls!r}")
    return cls


def columns(cls: type[Record], *, prefix: str = "") -> tuple[str, ...]:
    """The record type's recording columns, vectors flattened to ``name_0, name_1, ...``.

    `prefix` is prepended to every column (``"true_"`` for truth beside telemetry in one file).
    """
    names: list[str] = []
    for name, spec in _record_class(cls)._SPECS:
        if spec.width:
            names.extend(f"{prefix}{name}_{index}" for index in range(spec.width))
        else:
            names.append(prefix + name)
    return tuple(names)


def column_kinds(cls: type[Record]) -> tuple[str, ...]:
    """Each column's kind, in `columns` order: ``"int"``, ``"bool"``, ``"float"`` or ``"str"``."""
    kinds: list[str] = []
    for _, spec in _record_class(cls)._SPECS:
        kinds.extend([spec.kind] * (spec.width or 1))
    return tuple(kinds)


def flatten(record: Record) -> tuple[Any, ...]:
    """The record's values in `columns` order; None for empty cells (null vectors, padding)."""
    if not isinstance(record, _Record):
        raise TypeError(f"expected a schema record, got {type(record).__name__}")
    cells: list[Any] = []
    for name, spec in record._SPECS:
        cells.extend(spec.flat(name, getattr(record, name)))
    return tuple(cells)


def unflatten(cls: type[_RecordT], values: Sequence[Any]) -> _RecordT:
    """The record from its `columns` values (the inverse of `flatten`), validated.

    Empty cells may be None or NaN (as read from a numeric column); booleans may be 0/1; numpy scalars
    are accepted.
    """
    specs = _record_class(cls)._SPECS
    expected = sum(spec.width or 1 for _, spec in specs)
    if len(values) != expected:
        raise SchemaError(
            f"{cls.SCHEMA}: expected {expected} column values, got {len(values)}",
            kind=f"{cls.SCHEMA}: column count",
        )
    kwargs: dict[str, Any] = {}
    start = 0
    for name, spec in specs:
        stop = start + (spec.width or 1)
        kwargs[name] = spec.unflat(values[start:stop])
        start = stop
    return cls(**kwargs)
