"""The predictor's cheap telemetry decode: a payload straight to the window row it feeds.

`RowDecoder(features).decode(payload)` returns a `TelemetryRow`: the sample's identity (vehicle,
run, seq, time) and its feature row in the card's order. It is the hot path's replacement for
`schema.decode(payload, schema.Telemetry)` followed by `alerting.feature_reader(features)` and
`alerting.checked_row` (the plain reference, `reference_row`): the same values on every payload the
reference accepts, and on every payload it refuses the reference's own `schema.SchemaError` (same
message, same ``kind``).

How: orjson parses the bytes to a dict, and one pass of exact type and range checks over every
telemetry field (not only the features: a sample that `schema.decode` refuses is refused here too)
accepts the common case — every number a float, every vector a list of floats of the right length,
``t_s == t_us / 1e6``. Anything else (an integer where a float is expected, a null feature, a
non-ASCII mode, a payload orjson cannot parse, ...) goes through the reference, which accepts it or
says exactly why not. Floats from orjson are always finite: it refuses the NaN and Infinity tokens and
numbers beyond a double's range (tests/test_predictor_fleet.py checks it), so the fast checks need no
finiteness test. ``_FIELDS`` lists every telemetry field with its check; a test holds it to
`schema.Telemetry`'s fields, so a field added to the schema must be added here.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import orjson

from predictor_service.alerting import FLOAT32_MAX, checked_row, feature_plan, feature_reader
from quav_sitl.contracts import schema
from quav_sitl.contracts.params import StateSource

__all__ = ["RowDecoder", "TelemetryRow", "reference_row"]

_SCHEMA = schema.Telemetry.SCHEMA
_RUN_ID_MAX = 2**31 - 1
_COUNT_MAX = 2**63 - 1
_STATE_SOURCES = frozenset(s.value for s in StateSource)
_MOTORS_MAX = 16

# every field of schema.Telemetry and its kind of check (tests/test_predictor_fleet.py holds this to
# the schema's fields); the identity fields are checked apart, in `_valid`
_VEC3 = ("pos_enu_m", "vel_enu_mps", "ref_enu_m", "err_enu_m", "euler_rad", "euler_cmd_rad", "u2_nm")
_VEC3_OR_NULL = ("d_hat_f_n", "sigma1", "sigma2")
_FIELDS: dict[str, str] = {
    "vehicle": "vehicle", "run_id": "run_id", "seq": "count", "t_s": "t_s", "t_us": "count",
    **dict.fromkeys(_VEC3, "vec3"), "err_norm_m": "nonnegative", "u1_n": "real",
    "mass_hat_kg": "real_or_null", **dict.fromkeys(_VEC3_OR_NULL, "vec3_or_null"),
    "motor_cmd": "motors", "armed": "bool", "mode": "mode", "state_source": "state_source",
}  # fmt: skip


class TelemetryRow(NamedTuple):
    """One telemetry sample as the predictor keeps it: its identity and its feature row."""

    vehicle: int
    run_id: int
    seq: int
    t_s: float
    t_us: int
    row: tuple[float, ...]


def reference_row(payload: bytes, read: Callable[[schema.Telemetry], list[float]]) -> TelemetryRow:
    """The plain path: `schema.decode`, the feature reader and the float32 range check (raises
    `schema.SchemaError` as the service always has)."""
    record = schema.decode(payload, schema.Telemetry)
    row = checked_row(read(record), record.SCHEMA)
    return TelemetryRow(record.vehicle, record.run_id, record.seq, record.t_s, record.t_us, tuple(row))


def _is_vec3(value: Any) -> bool:
    return (
        type(value) is list
        and len(value) == 3
        and type(value[0]) is float
        and type(value[1]) is float
        and type(value[2]) is float
    )


def _valid(obj: Any) -> bool:
    """Whether `obj` (orjson's parse) is certainly a telemetry payload `schema.decode` accepts."""
    if type(obj) is not dict or obj.get("schema") != _SCHEMA:
        return False
    get = obj.get
    vehicle, run_id, seq, t_us, t_s = get("vehicle"), get("run_id"), get("seq"), get("t_us"), get("t_s")
    if not (
        type(vehicle) is int
        and 1 <= vehicle <= 255
        and type(run_id) is int
        and 0 <= run_id <= _RUN_ID_MAX
        and type(seq) is int
        and 0 <= seq <= _COUNT_MAX
        and type(t_us) is int
        and 0 <= t_us <= _COUNT_MAX
        and type(t_s) is float
        and t_s == t_us / 1e6  # hence t_s >= 0
    ):
        return False
    for name in _VEC3:
        if not _is_vec3(get(name)):
            return False
    for name in _VEC3_OR_NULL:
        value = get(name, 0)  # absent is not null
        if value is not None and not _is_vec3(value):
            return False
    err_norm, u1, mass = get("err_norm_m"), get("u1_n"), get("mass_hat_kg", 0)
    if not (type(err_norm) is float and err_norm >= 0.0 and type(u1) is float):
        return False
    if mass is not None and type(mass) is not float:
        return False
    motors = get("motor_cmd")
    if type(motors) is not list or len(motors) > _MOTORS_MAX:
        return False
    for value in motors:
        if type(value) is not float:
            return False
    mode, source = get("mode"), get("state_source")
    return (
        type(get("armed")) is bool
        and type(mode) is str
        and mode != ""
        and mode.isascii()  # anything else: the reference checks it for lone surrogates
        and type(source) is str
        and source in _STATE_SOURCES
    )


def _plain(k: int) -> Callable[[list[float]], float]:
    return operator.itemgetter(k)


def _derived(fn: Callable[..., float], positions: tuple[int, ...]) -> Callable[[list[float]], float]:
    if len(positions) == 2:
        a, b = positions
        return lambda flat: fn(flat[a], flat[b])
    return lambda flat: fn(*[flat[k] for k in positions])


class RowDecoder:
    """Telemetry payloads to `TelemetryRow`s for the features ``features`` (card names)."""

    def __init__(self, features: Sequence[str]) -> None:
        self.features = tuple(features)
        self._read = feature_reader(self.features)  # the reference (ValueError: not a telemetry field)
        # the fast reader: the inputs off the dict, then each feature from them (a derived one of
        # `features.DERIVED` by its function): the same float operations as `feature_reader`
        inputs, plan = feature_plan(self.features)
        self._getters = list(inputs)
        self._features = [_plain(ks[0]) if fn is None else _derived(fn, ks) for _, ks, fn in plan]

    def decode(self, payload: bytes) -> TelemetryRow:
        """The sample's identity and feature row; raises `schema.SchemaError` exactly as `reference_row`."""
        try:
            obj = orjson.loads(payload)
        except orjson.JSONDecodeError:
            return reference_row(payload, self._read)
        if not _valid(obj):
            return reference_row(payload, self._read)
        try:  # `_valid` leaves a float, a null vector or a short one (TypeError, IndexError), a null mass
            flat = [obj[name] if index is None else obj[name][index] for name, index in self._getters]
        except (TypeError, IndexError):
            return reference_row(payload, self._read)  # the reference: "feature ... is not available"
        if None in flat:
            return reference_row(payload, self._read)
        row = tuple([feature(flat) for feature in self._features])
        for value in row:
            if not -FLOAT32_MAX <= value <= FLOAT32_MAX:
                return reference_row(payload, self._read)  # the reference raises the exact error
        return TelemetryRow(obj["vehicle"], obj["run_id"], obj["seq"], obj["t_s"], obj["t_us"], row)
