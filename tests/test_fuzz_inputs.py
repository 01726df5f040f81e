"""Bad input through every file and payload decoder: schema payloads, TOML parameter and scenario files,
model artifacts, recordings. Each fails with its module's own error (one clear line naming the file,
the key or the field), never another exception, never unpickles, and never accepts a non-finite value
where the format forbids it. The socket-level half (zenoh payloads into running processes) is in
tests/test_fuzz_zenoh.py.

Hypothesis drives the decoders with arbitrary bytes, arbitrary JSON and TOML values and mutations of
valid inputs; the hand-picked cases hold the exact messages. Bugs found in files this suite does not
own are `xfail(strict=True)` tests whose reason says what breaks and how to fix it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import shutil
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from quav_sitl.contracts import params, schema
from quav_sitl.contracts.config import ConfigError, parse_override, read_toml
from quav_sitl.contracts.recording import CsvRecordingWriter, read_csv_recording, read_npz, write_npz_atomic
from quav_sitl.contracts.schema import SCHEMAS, SchemaError
from quav_sitl.tools import cli

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
FUZZ_FILES = settings(
    max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

# ---------------------------------------------------------------------------------------------------------
# JSON-like values, including what strict JSON forbids (NaN, infinities, huge integers, lone surrogates)

any_text = st.text(alphabet=st.characters(blacklist_categories=()), max_size=12)  # surrogates too
json_scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats()  # NaN and infinities included
    | st.sampled_from([1e308, -1e308, 5e-324, 2**63, -(2**63), 2**31, 0, -1, 256])
    | any_text
)
json_values = st.recursive(
    json_scalars,
    lambda children: st.lists(children, max_size=5) | st.dictionaries(any_text, children, max_size=5),
    max_leaves=12,
)


def _dumps(value: Any) -> str:
    return json.dumps(value, allow_nan=True)  # NaN / Infinity tokens, which the decoder must refuse


# ---------------------------------------------------------------------------------------------------------
# 1. Schema decoders

_FIXED_KINDS = {
    "payload is not valid JSON",
    "payload must be a JSON object",
    "payload has no 'schema' field",
    "payload field 'schema' must be a string",
    "unknown schema",
    *(f"expected schema {name!r}" for name in SCHEMAS),
}
_FIELD_KINDS = {
    f"{name}: {what} {field!r}"
    for name, cls in SCHEMAS.items()
    for field in cls._NAMES
    for what in ("field", "missing field")
}
KINDS = _FIXED_KINDS | _FIELD_KINDS  # every kind a decode error can have: a fixed set


def _valid_payloads() -> dict[str, dict[str, Any]]:
    vec = [0.1, -0.2, 1.0]
    common = {"vehicle": 1, "run_id": 7, "t_s": 0.02, "t_us": 20_000}
    return {
        "quav.telemetry/1": {
            "schema": "quav.telemetry/1", **common, "seq": 1, "pos_enu_m": vec, "vel_enu_mps": vec,
            "ref_enu_m": vec, "err_enu_m": vec, "err_norm_m": 0.3, "euler_rad": vec, "euler_cmd_rad": vec,
            "u1_n": 9.8, "u2_nm": vec, "mass_hat_kg": 1.5, "d_hat_f_n": None, "sigma1": vec, "sigma2": None,
            "motor_cmd": [0.5, 0.5, 0.5, 0.5], "armed": True, "mode": "AUTO.LOITER",
            "state_source": "estimate",
        },
        "quav.truth/1": {
            "schema": "quav.truth/1", **common, "pos_enu_m": vec, "vel_enu_mps": vec, "euler_rad": vec,
            "mass_kg": 1.8, "d_f_n": vec, "d_tau_nm": vec,
        },
        "quav.forecast/1": {
            "schema": "quav.forecast/1", **common, "dt_s": 0.02, "horizon_s": 1.0,
            "err_norm_pred_m": [0.1, 0.2, 0.3], "model": "pso-lstm",
        },
        "quav.alert/1": {
            "schema": "quav.alert/1", **common, "level": "warning", "peak_pred_m": 0.4,
            "threshold_m": 0.3, "horizon_s": 1.0, "message": "tracking error predicted ...",
        },
    }  # fmt: skip


VALID = _valid_payloads()


def _assert_valid_record(record: schema.Record) -> None:
    """What an accepted payload guarantees: finite numbers, exact time, a lossless re-encoding."""
    for name in record._NAMES:
        value = getattr(record, name)
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, float):
                assert math.isfinite(v), (name, value)
    assert record.t_s == record.t_us / 1e6
    assert schema.decode(schema.encode(record)) == record


def _decode_or_reject(data: bytes | str, expected: type[schema.Record] | None = None) -> str | None:
    """Decode; None if accepted (and then valid), else the rejection's kind (always one of KINDS)."""
    try:
        record = schema.decode(data, expected)
    except SchemaError as error:
        assert error.kind in KINDS, (error.kind, str(error))
        assert "\n" not in str(error)
        return error.kind
    _assert_valid_record(record)
    return None


@FUZZ
@given(st.binary(max_size=300))
def test_decode_of_arbitrary_bytes_raises_only_schema_errors(data: bytes) -> None:
    _decode_or_reject(data)
    _decode_or_reject(data, schema.Telemetry)


@FUZZ
@given(json_values)
def test_decode_of_arbitrary_json_raises_only_schema_errors(value: Any) -> None:
    text = _dumps(value)
    _decode_or_reject(text)
    _decode_or_reject(text.encode("utf-8", "surrogatepass"))


@st.composite
def mutated_payload(draw: st.DrawFn) -> dict[str, Any]:
    """A valid payload of some schema with one to three fields deleted, replaced or added."""
    obj = dict(VALID[draw(st.sampled_from(sorted(VALID)))])
    for _ in range(draw(st.integers(1, 3))):
        action = draw(st.sampled_from(["delete", "replace", "replace", "element", "add"]))
        key = draw(st.sampled_from(sorted(obj))) if obj else "schema"
        if action == "delete":
            obj.pop(key, None)
        elif action == "replace":
            obj[key] = draw(json_values)
        elif action == "element" and isinstance(obj.get(key), list) and obj[key]:
            items = list(obj[key])
            items[draw(st.integers(0, len(items) - 1))] = draw(json_scalars)
            obj[key] = items
        else:
            obj[draw(any_text)] = draw(json_values)
    return obj


@FUZZ
@given(mutated_payload())
def test_mutated_valid_payloads_are_rejected_by_kind_or_accepted_finite(obj: dict[str, Any]) -> None:
    text = _dumps(obj)
    _decode_or_reject(text)
    expected = SCHEMAS.get(obj.get("schema")) if isinstance(obj.get("schema"), str) else None
    _decode_or_reject(text, expected or schema.Alert)


@FUZZ
@given(st.sampled_from(sorted(VALID)), st.sampled_from(["NaN", "Infinity", "-Infinity", "1e400", "-1e999"]))
def test_a_non_finite_token_in_any_numeric_field_is_rejected(name: str, token: str) -> None:
    obj = VALID[name]
    for key, value in obj.items():
        if isinstance(value, float) or (isinstance(value, list) and value and isinstance(value[0], float)):
            placeholder = "[PLACEHOLDER]" if isinstance(value, list) else "PLACEHOLDER"
            text = _dumps({**obj, key: "X"}).replace('"X"', placeholder.replace("PLACEHOLDER", token))
            assert _decode_or_reject(text) == f"{name}: field {key!r}"


cells = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**64), 2**64),
    st.floats(),
    any_text,
    st.builds(np.float64, st.floats()),
    st.builds(np.int64, st.integers(-(2**63), 2**63 - 1)),
    st.builds(np.str_, st.text(max_size=5)),
)


@FUZZ
@given(st.sampled_from(sorted(SCHEMAS)), st.data())
def test_unflatten_of_arbitrary_cells_raises_only_schema_errors(name: str, data: st.DataObject) -> None:
    cls = SCHEMAS[name]
    width = len(schema.columns(cls))
    base = list(schema.flatten(schema.decode(_dumps(VALID[name]))))
    values = data.draw(
        st.lists(cells, min_size=width, max_size=width) | st.lists(cells, max_size=width + 2)
        | st.builds(lambda i, v: [*base[:i], v, *base[i + 1 :]], st.integers(0, width - 1), cells)
    )  # fmt: skip
    try:
        record = schema.unflatten(cls, values)
    except SchemaError as error:
        assert error.kind in KINDS | {f"{name}: column count"}, error.kind
        return
    _assert_valid_record(record)


def test_rejection_kinds_do_not_carry_the_rejected_value() -> None:
    """A flood of distinct bad values is a handful of kinds: consumers log once per kind, not per value."""
    kinds = {_decode_or_reject(_dumps({**VALID["quav.alert/1"], "schema": f"quav.x/{i}"})) for i in range(50)}
    kinds |= {_decode_or_reject(_dumps({**VALID["quav.alert/1"], "level": f"lvl{i}"})) for i in range(50)}
    kinds |= {_decode_or_reject(_dumps({"schema": f"s{i}"}), schema.Alert) for i in range(50)}
    kinds |= {_decode_or_reject(b"\xff" * i + b"{") for i in range(1, 50)}
    assert kinds == {
        "unknown schema", "quav.alert/1: field 'level'", "expected schema 'quav.alert/1'",
        "payload is not valid JSON",
    }  # fmt: skip
    with pytest.raises(SchemaError) as caught:
        schema.decode(_dumps({**VALID["quav.alert/1"], "schema": "quav.x/9"}))
    assert caught.value.kind == "unknown schema" and "'quav.x/9'" in str(caught.value)
    assert SchemaError("anything").kind == "anything"  # a consumer's own message is its own kind


def test_oversized_and_deep_payloads_are_rejected_quickly() -> None:
    big = {**VALID["quav.forecast/1"], "err_norm_pred_m": [0.1] * 150_000}  # ~1 MB
    text = _dumps(big)
    assert len(text) > 750_000
    assert _decode_or_reject(text) is None  # unbounded horizon: accepted, all finite
    assert _decode_or_reject(text.replace("0.1]", "NaN]")) == "quav.forecast/1: field 'err_norm_pred_m'"
    assert _decode_or_reject(b"[" * 1_000_000) == "payload is not valid JSON"
    assert _decode_or_reject(b"1" * 1_000_000) == "payload is not valid JSON"  # > 4300 digits
    assert _decode_or_reject(b'{"schema": "' + b"x" * 1_000_000 + b'"}') == "unknown schema"


# ---------------------------------------------------------------------------------------------------------
# 2. TOML parameter and scenario files

DATA = Path(params.__file__).parents[1] / "data"
SHIPPED = [(kind, name) for kind in params.KINDS for name in params.shipped(kind)]
LOADERS: dict[str, Callable[[str], Any]] = {
    "vehicles": params.load_vehicle,
    "gains": params.load_gains,
    "noise": params.load_noise,
    "scenarios": params.load_setup,
}


def _toml_key(key: str) -> str:
    return json.dumps(key)  # a TOML basic string is a valid quoted key


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # \uXXXX escapes; a lone surrogate's is invalid TOML (a syntax error)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(type(value))


def _toml_document(data: dict[str, Any]) -> str:
    """A TOML document for `data`: one ``key = value`` line per top-level key (tables inline)."""
    return "".join(f"{_toml_key(k)} = {_toml_value(v)}\n" for k, v in data.items())


toml_scalars = (
    st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | st.sampled_from([0, -1, 1, 2**63 - 1, -(2**63), 3, 250, 1000, 7, 10**6])
    | st.floats()
    | st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, -0.0, 1e308, -1e308, 5e-324, 1e-300])
    | st.text(max_size=8)
    | st.sampled_from(["paper-plus", "realistic", "none", "hover", "spiral", "constant", "x.toml", "/"])
)
toml_values = st.recursive(
    toml_scalars,
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=3)
    ),
    max_leaves=8,
)


def _leaf_paths(value: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    paths = [path] if path else []
    if isinstance(value, dict):
        for k, v in value.items():
            paths += _leaf_paths(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            paths += _leaf_paths(v, (*path, i))
    return paths


def _get(data: Any, path: tuple[Any, ...]) -> Any:
    for part in path:
        data = data[part]
    return data


def _dotted(path: tuple[Any, ...]) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


@st.composite
def mutated_file(draw: st.DrawFn) -> tuple[str, dict[str, Any], tuple[Any, ...], Any]:
    """A shipped file's data with one value replaced, deleted or added: (kind, data, path, original)."""
    kind, name = draw(st.sampled_from(SHIPPED))
    data = read_toml(DATA / kind / f"{name}.toml")
    path = draw(st.sampled_from(_leaf_paths(data)))
    parent = _get(data, path[:-1])
    original = parent[path[-1]]
    action = draw(st.sampled_from(["replace", "replace", "replace", "delete", "add"]))
    if action == "delete" and isinstance(parent, dict):
        del parent[path[-1]]
    elif action == "add" and isinstance(parent, dict):
        parent[draw(st.text(min_size=1, max_size=6))] = draw(toml_values)
    else:
        parent[path[-1]] = draw(toml_values)
    return kind, data, path, original


def _load_bad(tmp_path: Path, kind: str, text: str | bytes, *, name: str = "bad.toml") -> str | None:
    """Load `text` as a file of `kind`; None if it loaded, else the ConfigError's message (one line)."""
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8", "surrogatepass"))
    try:
        LOADERS[kind](str(path))
    except ConfigError as error:
        message = str(error)
        assert "\n" not in message, message  # one line
        assert message.startswith((f"{name}: ", f"{path}: ")), message  # names the file
        return message
    return None


@FUZZ_FILES
@given(mutated_file())
def test_mutated_parameter_and_scenario_files_fail_with_a_config_error(
    tmp_path: Path, case: tuple[str, dict[str, Any], tuple[Any, ...], Any]
) -> None:
    kind, data, path, original = case
    message = _load_bad(tmp_path, kind, _toml_document(data))
    new = _get(data, path) if _leaf_exists(data, path) else None
    if (
        isinstance(original, float)
        and isinstance(new, float)
        and not math.isfinite(new)
        and (kind != "scenarios" or path[0] not in ("vehicle", "gains", "noise"))
    ):
        assert message is not None and f"key '{_dotted(path)}'" in message and "finite" in message, message


def _leaf_exists(data: Any, path: tuple[Any, ...]) -> bool:
    try:
        _get(data, path)
    except (KeyError, IndexError, TypeError):
        return False
    return True


@FUZZ_FILES
@given(st.sampled_from(SHIPPED), st.binary(max_size=64), st.integers(0, 10_000))
def test_cut_and_garbage_files_fail_with_a_config_error(
    tmp_path: Path, shipped: tuple[str, str], junk: bytes, cut: int
) -> None:
    kind, name = shipped
    raw = (DATA / kind / f"{name}.toml").read_bytes()
    _load_bad(tmp_path, kind, raw[:cut] + junk)


def _scenario(tmp_path: Path, **changes: Any) -> str:
    data = read_toml(DATA / "scenarios" / "hover.toml")
    for dotted, value in changes.items():
        *parents, last = dotted.split("__")
        node = data
        for part in parents:
            node = node.setdefault(part, {})
        if value is ...:
            del node[last]
        else:
            node[last] = value
    return _toml_document(data)


BAD_SCENARIOS: list[tuple[dict[str, Any], str]] = [
    ({"duration_s": math.nan}, "bad.toml: key 'duration_s': must be finite, got nan"),
    ({"duration_s": -math.inf}, "bad.toml: key 'duration_s': must be finite, got -inf"),
    ({"duration_s": -5.0}, "bad.toml: key 'duration_s': must be > 0, got -5.0"),
    ({"duration_s": "60"}, "bad.toml: key 'duration_s': must be a number, got string"),
    ({"mass__values_kg": [-1.8]}, "bad.toml: key 'mass.values_kg[0]': must be > 0, got -1.8"),
    ({"mass__values_kg": [0.0]}, "bad.toml: key 'mass.values_kg[0]': must be > 0, got 0.0"),
    ({"rates__physics_hz": 1000.0}, "bad.toml: key 'rates.physics_hz': must be an integer, got float"),
    ({"rates__physics_hz": -1000}, "bad.toml: key 'rates.physics_hz': must be > 0, got -1000"),
    (
        {"rates__physics_hz": 2**63 - 1},
        "bad.toml: key 'rates.physics_hz': 9223372036854775807 Hz does not divide 1000000 "
        "(sim time counts whole µs)",
    ),
    ({"seed": -1}, "bad.toml: key 'seed': must be in [0, 2**63), got -1"),
    ({"mode": "fast"}, "bad.toml: key 'mode': must be one of 'paper', 'realistic', got 'fast'"),
    (
        {"reference__kind": [1]},
        "bad.toml: key 'reference.kind': must be one of 'spiral', 'hover', 'waypoints', got [1]",
    ),
    (
        {"reference__kind": {"a": 1}},
        "bad.toml: key 'reference.kind': must be one of 'spiral', 'hover', 'waypoints', got {'a': 1}",
    ),
    (
        {"reference__pos_enu_m": [0.0] * 100_000},
        "bad.toml: key 'reference.pos_enu_m': must have 3 elements, got 100000",
    ),
    (
        {"mass__times_s": [0.0] * 50_000},
        "bad.toml: key 'mass.values_kg': has 1 entries but times_s has 50000",
    ),
    (
        {"mass__times_s": [0.0, math.nan], "mass__values_kg": [1.0, 1.0]},
        "bad.toml: key 'mass.times_s[1]': must be finite, got nan",
    ),
    ({"rates": ...}, "bad.toml: missing key 'rates'"),
    ({"mass__values_kg": ...}, "bad.toml: missing key 'mass.values_kg'"),
    (
        {"turbo": True},
        "bad.toml: unknown key 'turbo' (expected one of: name, mode, vehicle, gains, noise, duration_s, rates, reference, mass, initial, disturbance, seed, autostart, description)",
    ),
    (
        {"rates__turbo_hz": 9},
        "bad.toml: unknown key 'rates.turbo_hz' (expected one of: physics_hz, control_hz, telemetry_hz, gps_hz)",
    ),
    ({"rates": 250}, "bad.toml: key 'rates': must be a table, got integer"),
    (
        {"vehicle": "no-such-vehicle"},
        "bad.toml: key 'vehicle': unknown vehicle 'no-such-vehicle' (shipped: paper-plus, px4-iris, px4-quadx)",
    ),
    ({"gains": "absent.toml"}, "bad.toml: key 'gains': no such file "),
    ({"noise": 3}, "bad.toml: key 'noise': must be a string, got integer"),
]


@pytest.mark.parametrize(("changes", "message"), BAD_SCENARIOS, ids=[m[10:60] for _, m in BAD_SCENARIOS])
def test_hand_picked_bad_scenarios_name_the_file_and_key(
    tmp_path: Path, changes: dict[str, Any], message: str
) -> None:
    got = _load_bad(tmp_path, "scenarios", _scenario(tmp_path, **changes))
    assert got is not None and got.startswith(message), got
    if not message.endswith("no such file "):
        assert got == message


BAD_VEHICLE_LINES = [
    ("mass_kg = 3.5", "mass_kg = -3.5", "bad.toml: key 'mass_kg': must be > 0, got -3.5"),
    ("mass_kg = 3.5", "mass_kg = nan", "bad.toml: key 'mass_kg': must be finite, got nan"),
    ("mass_kg = 3.5", "mass_kg = 1e309", "bad.toml: key 'mass_kg': must be finite, got inf"),
    ("mass_kg = 3.5", 'mass_kg = "3.5"', "bad.toml: key 'mass_kg': must be a number, got string"),
    ("mass_kg = 3.5", "mass_kg = true", "bad.toml: key 'mass_kg': must be a number, got boolean"),
    ("inertia_kg_m2 = [0.0038, 0.0038, 0.008]", "inertia_kg_m2 = [0.0038, -0.0038, 0.008]",
     "bad.toml: key 'inertia_kg_m2[1]': must be > 0, got -0.0038"),
    ("resistance_ohm = 0.1", "resistance_ohm = -inf", "bad.toml: key 'motor.resistance_ohm': must be finite, got -inf"),
    ('spin = "ccw"', 'spin = "up"', "bad.toml: key 'rotors[0].spin': must be one of 'ccw', 'cw', got 'up'"),
    ("speed_max_rad_s = 1000.0", "speed_max_rad_s = 1e308\nmass = 1", "bad.toml: unknown key 'motor.mass' (expected one of: thrust_coeff_n_per_rad2_s2, drag_coeff_nm_per_rad2_s2, rotor_inertia_kg_m2, torque_constant_nm_per_a, resistance_ohm, voltage_max_v, speed_min_rad_s, speed_max_rad_s)"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("old", "new", "message"), BAD_VEHICLE_LINES, ids=[m[10:50] for *_, m in BAD_VEHICLE_LINES]
)
def test_hand_picked_bad_vehicles_name_the_file_and_key(
    tmp_path: Path, old: str, new: str, message: str
) -> None:
    text = (DATA / "vehicles" / "paper-plus.toml").read_text()
    assert old in text
    assert _load_bad(tmp_path, "vehicles", text.replace(old, new, 1)) == message


SINGULAR = (
    "bad.toml: key 'rotors': the rotor layout is singular: thrust, roll, pitch and yaw are not independent"
)
EXTREME_VEHICLE_LINES = [  # (old, new, the ConfigError's message; None: the file loads)
    ("drag_coeff_nm_per_rad2_s2 = 5.15025e-7", "drag_coeff_nm_per_rad2_s2 = 1e308", SINGULAR),  # κ = c/b = inf
    ("thrust_coeff_n_per_rad2_s2 = 1.71675e-5", "thrust_coeff_n_per_rad2_s2 = 5e-324", SINGULAR),  # κ = inf
    ("position_m = [0.5, 0.0, 0.0]", "position_m = [1e308, 1e308, 0.0]", SINGULAR),  # arm·b overflows
    ("drag_coeff_nm_per_rad2_s2 = 5.15025e-7", "drag_coeff_nm_per_rad2_s2 = 1e-300", SINGULAR),  # no yaw authority
    ("speed_max_rad_s = 1000.0", "speed_max_rad_s = 1e308", None),  # huge but nothing overflows at load
    ("mass_kg = 3.5", "mass_kg = 1e300", None),
]  # fmt: skip


@pytest.mark.parametrize(
    ("old", "new", "message"), EXTREME_VEHICLE_LINES, ids=[n for _, n, _ in EXTREME_VEHICLE_LINES]
)
def test_extreme_but_finite_vehicle_values_fail_cleanly(
    tmp_path: Path, old: str, new: str, message: str | None
) -> None:
    """Values whose products overflow (κ = c/b = inf, a rank test on infinities) are still config errors;
    extreme values whose products stay finite load. Which one happens is held per case."""
    text = (DATA / "vehicles" / "paper-plus.toml").read_text()
    assert old in text
    assert _load_bad(tmp_path, "vehicles", text.replace(old, new, 1)) == message


@pytest.mark.parametrize(
    ("text", "start"),
    [
        ("a = " + "[" * 5000 + "]" * 5000, "invalid TOML: nested too deeply"),
        ("a = " + "{b = " * 3000 + "1" + "}" * 3000, "invalid TOML: nested too deeply"),
        ("name = ", "invalid TOML: "),
        ("[rates\nphysics_hz = 1", "invalid TOML: "),
        ("a = 1\na = 2", "invalid TOML: "),
        ('name = "\\ud800"', "invalid TOML: "),
        (b'name = "\xff\xfe"', "invalid TOML: not UTF-8 text"),
        (b"\x00\x01\x02", "invalid TOML: "),
    ],
)
def test_syntax_errors_are_config_errors_naming_the_file(
    tmp_path: Path, text: str | bytes, start: str
) -> None:
    for kind in ("scenarios", "vehicles"):
        message = _load_bad(tmp_path, kind, text)
        assert message is not None and message.startswith(f"{tmp_path / 'bad.toml'}: {start}"), message


def test_an_unreadable_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"is a directory"):
        read_toml(tmp_path)
    if os.geteuid() != 0:  # root reads anything
        path = tmp_path / "locked.toml"
        path.write_text("a = 1")
        path.chmod(0)
        with pytest.raises(ConfigError, match=r"locked\.toml: cannot read: Permission denied"):
            read_toml(path)


@FUZZ
@given(st.text(max_size=40))
def test_set_overrides_of_any_text_parse_or_fail_with_a_config_error(text: str) -> None:
    try:
        key, _ = parse_override(text)
    except ConfigError as error:
        assert str(error).startswith("--set ")
        return
    assert key and "=" in text


def test_a_deeply_nested_set_value_is_a_config_error() -> None:
    with pytest.raises(ConfigError) as caught:
        parse_override("duration_s=" + "[" * 5000)
    assert str(caught.value) == "--set duration_s=...: the value is nested too deeply"


CLI_CASES = [
    # (config file text or None, --set items, the one-line message after "quav simulate: error: ")
    ('scenario = "hover"\nduration_s = nan\n', [], "cfg.toml and command line: key 'duration_s': must be finite, got nan"),
    ('scenario = "hover"\nturbo = true\n', [], "cfg.toml and command line: unknown key 'turbo' (expected one of: "),
    ("scenario = [1, 2]\n", [], "cfg.toml and command line: key 'scenario': must be a string, got array"),
    ("scenario = \n", [], "/cfg.toml: invalid TOML: "),
    ("a = " + "[" * 5000 + "]" * 5000, [], "/cfg.toml: invalid TOML: nested too deeply"),
    (None, ["duration_s=inf"], "command line: key 'duration_s': must be finite, got inf"),
    (None, ["record_every=[1]"], "command line: key 'record_every': must be an integer, got array"),
    (None, ["=5"], "--set '=5': expected key=value"),
    (None, ["a..b=1"], "--set 'a..b=1': the key has an empty part"),
    (None, ["duration_s=" + "{a=" * 3000], "--set duration_s=...: the value is nested too deeply"),
]  # fmt: skip


@pytest.mark.parametrize(("config", "sets", "message"), CLI_CASES, ids=[m[:40] for *_, m in CLI_CASES])
def test_quav_simulate_config_and_set_errors_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], config: str | None, sets: list[str], message: str
) -> None:
    argv = ["simulate"]
    if config is not None:
        (tmp_path / "cfg.toml").write_text(config)
        argv += ["--config", str(tmp_path / "cfg.toml")]
    for item in sets:
        argv += ["--set", item]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("quav simulate: error: "), err
    assert message in err, err


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"mass__values_kg": [-1.8]}, "bad.toml: key 'mass.values_kg[0]': must be > 0, got -1.8"),
        ({"reference__kind": [1]}, "bad.toml: key 'reference.kind': must be one of"),
        ({"vehicle": "no-such-vehicle"}, "bad.toml: key 'vehicle': unknown vehicle 'no-such-vehicle'"),
    ],
)
def test_quav_simulate_with_a_bad_scenario_file_exits_2_with_one_error(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, changes: dict[str, Any], message: str
) -> None:
    (tmp_path / "bad.toml").write_text(_scenario(tmp_path, **changes))
    with caplog.at_level("INFO"):
        assert cli.main(["simulate", "--set", f"scenario={tmp_path / 'bad.toml'}"]) == 2
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1 and errors[0].startswith(message), errors


# ---------------------------------------------------------------------------------------------------------
# 3. Model artifacts (predictor_service/artifacts.py: read only here; bugs are xfail'd)

DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "predictor_service" / "models" / "default"
HIDDEN = json.loads((DEFAULT_MODEL / "card.json").read_text())["hyper_parameters"]["hidden_size"]


@pytest.fixture
def model_dir(tmp_path: Path) -> Path:
    out = tmp_path / "model"
    if out.exists():
        shutil.rmtree(out)
    shutil.copytree(DEFAULT_MODEL, out)
    return out


def _card(directory: Path) -> dict[str, Any]:
    return json.loads((directory / "card.json").read_text())


def _write_card(directory: Path, card: dict[str, Any]) -> None:
    (directory / "card.json").write_text(json.dumps(card, allow_nan=True))


def _weights(directory: Path, data: bytes) -> None:
    """Replace the weights and make the card's sha256 match, so that the weights' own checks run."""
    (directory / "model.safetensors").write_bytes(data)
    card = _card(directory)
    card["weights"]["sha256"] = hashlib.sha256(data).hexdigest()
    _write_card(directory, card)


def _artifact_error(directory: Path) -> str | None:
    """None if the artifact loads, else the ArtifactError's message; any other exception fails."""
    from predictor_service.artifacts import ArtifactError
    from predictor_service.predictor import Predictor

    try:
        Predictor.load(directory)
    except ArtifactError as error:
        assert "\n" not in str(error)
        assert str(directory) in str(error)  # names the file (or the directory)
        return str(error)
    return None


class _Tripwire:
    """Unpickling this creates `path`: proof that a loader unpickled something."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.path,))


@FUZZ_FILES
@given(st.data())
def test_bit_flipped_weights_never_load_wrongly_or_raise_another_error(
    model_dir: Path, data: st.DataObject
) -> None:
    raw = bytearray((DEFAULT_MODEL / "model.safetensors").read_bytes())
    header = 8 + struct.unpack("<Q", raw[:8])[0]
    where = data.draw(st.sampled_from(["length", "header", "anywhere"]))
    top = {"length": 7, "header": header - 1, "anywhere": len(raw) - 1}[where]
    for _ in range(data.draw(st.integers(1, 8))):
        raw[data.draw(st.integers(0, top))] ^= 1 << data.draw(st.integers(0, 7))
    flipped = bytes(raw)
    if flipped != DEFAULT_MODEL.joinpath("model.safetensors").read_bytes():  # (two flips may cancel)
        shutil.copyfile(
            DEFAULT_MODEL / "card.json", model_dir / "card.json"
        )  # (the fixture outlives examples)
        (model_dir / "model.safetensors").write_bytes(flipped)  # the card's sha256 is the original's
        message = _artifact_error(model_dir)
        assert message is not None and "sha256 differs from the card's" in message, message
    _weights(model_dir, flipped)  # now the checksum passes: the weights' own checks decide
    loaded = _loaded_state(model_dir)
    if loaded is not None:  # it loaded: the net holds exactly the file's tensors, all finite
        told = _decode_safetensors(flipped)
        assert sorted(loaded) == sorted(told)
        for key, (dtype, shape, data) in told.items():
            assert loaded[key] == (dtype, shape, data), f"tensor '{key}' is not the file's"
            assert np.isfinite(np.frombuffer(data, dtype=dtype)).all(), f"tensor '{key}' is not finite"


_SAFETENSORS_DTYPES = {"F32": "<f4", "F64": "<f8", "F16": "<f2", "I64": "<i8", "I32": "<i4"}


def _decode_safetensors(raw: bytes) -> dict[str, tuple[str, tuple[int, ...], bytes]]:
    """What a safetensors file says, read independently of the product: name -> (dtype, shape, bytes)."""
    n = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8 : 8 + n])
    body = raw[8 + n :]
    out = {}
    for key, info in header.items():
        if key == "__metadata__":
            continue
        start, end = info["data_offsets"]
        dtype = np.dtype(_SAFETENSORS_DTYPES[info["dtype"]])
        shape = tuple(info["shape"])
        assert end - start == dtype.itemsize * math.prod(shape), (
            f"{key}: the file's offsets and shape disagree"
        )
        out[key] = (dtype.str, shape, body[start:end])
    return out


def _loaded_state(directory: Path) -> dict[str, tuple[str, tuple[int, ...], bytes]] | None:
    """The tensors of the net the product loads from `directory` (None if refused, as `_artifact_error`)."""
    from predictor_service.artifacts import ArtifactError
    from predictor_service.predictor import Predictor

    try:
        predictor = Predictor.load(directory)
    except ArtifactError as error:
        assert "\n" not in str(error) and str(directory) in str(error)
        return None
    state = {}
    for key, tensor in predictor.net.state_dict().items():
        array = tensor.detach().cpu().numpy()
        state[key] = (
            array.dtype.newbyteorder("<").str,
            tuple(array.shape),
            array.astype(array.dtype.newbyteorder("<")).tobytes(),
        )
    return state


@FUZZ_FILES
@given(st.integers(0, 9531), st.binary(max_size=16))
def test_truncated_weights_never_load(model_dir: Path, cut: int, junk: bytes) -> None:
    raw = (DEFAULT_MODEL / "model.safetensors").read_bytes()
    data = raw[:cut] + junk
    assume(cut < len(raw) and len(data) != len(raw))  # (the same length is a byte substitution: above)
    _weights(model_dir, data)
    message = _artifact_error(model_dir)
    assert message is not None and "model.safetensors" in message


def _header(raw: bytes) -> tuple[dict[str, Any], bytes]:
    n = struct.unpack("<Q", raw[:8])[0]
    return json.loads(raw[8 : 8 + n]), raw[8 + n :]


def _with_header(header: dict[str, Any] | bytes, body: bytes) -> bytes:
    text = header if isinstance(header, bytes) else json.dumps(header).encode()
    return struct.pack("<Q", len(text)) + text + body


def _edited_header(edit: Callable[[dict[str, Any]], None]) -> bytes:
    header, body = _header((DEFAULT_MODEL / "model.safetensors").read_bytes())
    edit(header)
    return _with_header(header, body)


WEIGHT_CASES: list[tuple[str, Callable[[], bytes], str]] = [
    ("empty", lambda: b"", "not a safetensors file ("),
    ("header length 2**62", lambda: struct.pack("<Q", 2**62) + b"{}", "not a safetensors file ("),
    ("header length past the end", lambda: struct.pack("<Q", 10_000) + b"{}", "not a safetensors file ("),
    ("header not JSON", lambda: _with_header(b"{nope", b""), "not a safetensors file ("),
    ("header a list", lambda: _with_header(b"[1, 2]", b""), "not a safetensors file ("),
    ("100 MB header of spaces", lambda: _with_header(b"{" + b" " * 100_000_000 + b"}", b""), "not a safetensors file ("),
    ("offsets past the data", lambda: _edited_header(lambda h: h["head.bias"].__setitem__("data_offsets", [0, 10**9])), "not a safetensors file ("),
    ("dtype F64 with F32 offsets", lambda: _edited_header(lambda h: h["head.bias"].__setitem__("dtype", "F64")), "not a safetensors file ("),
    ("dtype unknown", lambda: _edited_header(lambda h: h["head.bias"].__setitem__("dtype", "Q7")), "not a safetensors file ("),
    ("a shape that does not fit its bytes", lambda: _edited_header(lambda h: h["head.bias"].__setitem__("shape", [76])), "not a safetensors file ("),
    ("dtype I32, same size", lambda: _edited_header(lambda h: h["head.bias"].__setitem__("dtype", "I32")), "tensor 'head.bias' is torch.int32, expected torch.float32"),
    ("shape transposed", lambda: _edited_header(lambda h: h["head.weight"].__setitem__("shape", [HIDDEN, 75])), f"tensor 'head.weight' has shape ({HIDDEN}, 75), the card's model needs (75, {HIDDEN})"),
    ("a tensor renamed", lambda: _edited_header(lambda h: h.__setitem__("head.biaz", h.pop("head.bias"))), "tensors do not match the card's model: missing head.bias; unexpected head.biaz"),
    ("a pickle", lambda: pickle.dumps({"head.bias": [0.0] * 75}), "not a safetensors file ("),
]  # fmt: skip


@pytest.mark.parametrize(("what", "make", "message"), WEIGHT_CASES, ids=[w for w, *_ in WEIGHT_CASES])
def test_hand_picked_bad_weights(model_dir: Path, what: str, make: Callable[[], bytes], message: str) -> None:
    _weights(model_dir, make())
    got = _artifact_error(model_dir)
    assert got is not None and got.startswith(f"{model_dir / 'model.safetensors'}: {message}"), got


def test_a_pickle_named_model_safetensors_is_never_unpickled(model_dir: Path, tmp_path: Path) -> None:
    import torch

    tripwire = tmp_path / "unpickled"
    for data in (
        pickle.dumps({"head.bias": _Tripwire(tripwire)}),
        pickle.dumps(_Tripwire(tripwire), protocol=0),
    ):
        _weights(model_dir, data)
        assert _artifact_error(model_dir) is not None
    torch.save({"head.bias": _Tripwire(tripwire)}, model_dir / "model.safetensors")  # torch's zip pickle
    _weights(model_dir, (model_dir / "model.safetensors").read_bytes())
    assert _artifact_error(model_dir) is not None
    assert not tripwire.exists()
    with pytest.raises(FileNotFoundError):  # the tripwire works: unpickling does touch the file
        tripwire.stat()
    pickle.loads(pickle.dumps(_Tripwire(tripwire)))
    assert tripwire.exists()


CARD_KEYS = [
    "format", "name", "hyper_parameters", "features", "horizon", "dt_s", "normalisation", "dataset",
    "metrics", "versions", "weights",
]  # fmt: skip


@FUZZ_FILES
@given(st.sampled_from(CARD_KEYS), st.sampled_from(["delete", "replace", "inner"]), json_values, st.data())
def test_mutated_cards_fail_with_an_artifact_error(
    model_dir: Path, key: str, action: str, value: Any, data: st.DataObject
) -> None:
    card = _card(DEFAULT_MODEL)  # the fixture's directory is shared by every example
    if action == "delete":
        del card[key]
    elif action == "inner" and isinstance(card[key], dict) and card[key]:
        card[key][data.draw(st.sampled_from(sorted(card[key])))] = value
    else:
        card[key] = value
    # bugs xfail'd below, kept out of this property: a horizon too large to allocate
    assume(not (key == "horizon" and isinstance(card.get(key), int) and card[key] > 10**7))
    _write_card(model_dir, card)
    _artifact_error(model_dir)


CARD_CASES: list[tuple[str, Callable[[dict[str, Any]], Any], str]] = [
    ("another format version", lambda c: c.__setitem__("format", "quav.predictor/2"), "format is 'quav.predictor/2', expected 'quav.predictor/1'"),
    ("no format", lambda c: c.pop("format"), "format is None, expected 'quav.predictor/1'"),
    ("missing weights", lambda c: c.pop("weights"), "missing key 'weights'"),
    ("missing normalisation", lambda c: c.pop("normalisation"), "missing key 'normalisation'"),
    ("hidden_size a string", lambda c: c["hyper_parameters"].__setitem__("hidden_size", "13"), "hyper_parameters: hidden_size must be an integer, got '13'"),
    ("hyper_parameters a list", lambda c: c.__setitem__("hyper_parameters", [13]), "hyper_parameters must be an object"),
    ("horizon a float", lambda c: c.__setitem__("horizon", 75.0), "horizon must be an integer in 1..10000, got 75.0"),
    ("horizon true", lambda c: c.__setitem__("horizon", True), "horizon must be an integer in 1..10000, got True"),
    ("horizon not the weights'", lambda c: c.__setitem__("horizon", 50), ""),
    ("dt_s NaN", lambda c: c.__setitem__("dt_s", math.nan), "dt_s must be a number in (0, 3600] s, got nan"),
    ("dt_s Infinity", lambda c: c.__setitem__("dt_s", math.inf), "dt_s must be a number in (0, 3600] s, got inf"),
    ("features not the set's", lambda c: c.__setitem__("features", ["err_norm_m"]), "features ['err_norm_m'] are not the hyper-parameters' set 'err_tilt'"),
    ("weights without sha256", lambda c: c.__setitem__("weights", {}), "weights must be an object with a sha256"),
    ("normalisation NaN", lambda c: c["normalisation"].__setitem__("target_scale", math.nan), "normalisation differs from the weights' buffers"),
    ("normalisation shorter", lambda c: c["normalisation"]["feature_mean"].pop(), "normalisation differs from the weights' buffers"),
]  # fmt: skip


@pytest.mark.parametrize(("what", "edit", "message"), CARD_CASES, ids=[w for w, *_ in CARD_CASES])
def test_hand_picked_bad_cards(
    model_dir: Path, what: str, edit: Callable[[dict[str, Any]], Any], message: str
) -> None:
    card = _card(model_dir)
    edit(card)
    _write_card(model_dir, card)
    got = _artifact_error(model_dir)
    if what == "horizon not the weights'":
        assert got == (
            f"{model_dir / 'model.safetensors'}: tensor 'head.weight' has shape (75, {HIDDEN}), "
            f"the card's model needs (50, {HIDDEN})"
        )
    else:
        assert got == f"{model_dir / 'card.json'}: {message}"


def test_a_card_that_is_not_text_or_json(model_dir: Path) -> None:
    card = model_dir / "card.json"
    card.write_bytes(b"\xff\xfe{}")
    assert _artifact_error(model_dir) == f"{card}: not UTF-8 text"
    card.write_text("")
    assert _artifact_error(model_dir) == f"{card}: not valid JSON (Expecting value at line 1)"
    card.write_text("[1, 2]")
    assert _artifact_error(model_dir) == f"{card}: the card must be a JSON object"


def test_a_deeply_nested_card_is_an_artifact_error(model_dir: Path) -> None:
    (model_dir / "card.json").write_text("[" * 100_000)
    assert _artifact_error(model_dir) is not None


def test_a_card_horizon_too_large_to_allocate_is_an_artifact_error(model_dir: Path) -> None:
    card = _card(model_dir)
    card["horizon"] = 2**40
    _write_card(model_dir, card)
    assert _artifact_error(model_dir) is not None


def test_non_finite_weights_are_an_artifact_error(model_dir: Path) -> None:
    from safetensors.torch import load_file, save_file

    tensors = load_file(str(model_dir / "model.safetensors"))
    tensors["head.weight"][0, 0] = float("nan")
    save_file(tensors, str(model_dir / "model.safetensors"))
    _weights(model_dir, (model_dir / "model.safetensors").read_bytes())
    assert _artifact_error(model_dir) is not None


def test_card_name_and_dt_s_are_checked(model_dir: Path) -> None:
    for key, value in (("name", {"x": 1}), ("dt_s", 1e308)):
        shutil.copy(DEFAULT_MODEL / "card.json", model_dir / "card.json")
        card = _card(model_dir)
        card[key] = value
        _write_card(model_dir, card)
        assert _artifact_error(model_dir) is not None, key


# ---------------------------------------------------------------------------------------------------------
# 4. Recordings (quav_sitl/contracts/recording.py readers; predictor_service/data.py, read only here)

TELEMETRY_COLUMNS = schema.columns(schema.Telemetry)


def _telemetry_rows(n: int) -> list[tuple[Any, ...]]:
    base = dict(VALID["quav.telemetry/1"])
    base.pop("schema")
    rows = []
    for k in range(n):
        t_us = 20_000 * k
        fields = {**base, "seq": k, "t_us": t_us, "t_s": t_us / 1e6, "err_norm_m": 0.01 * k}
        fields["mode"] = ["AUTO.LOITER", 'with "quotes", commas', "two\nlines", "ünï"][k % 4]
        rows.append(schema.flatten(schema.Telemetry(**fields)))
    return rows


@pytest.fixture
def recording(tmp_path: Path) -> tuple[Path, list[tuple[Any, ...]]]:
    path = tmp_path / "rec.csv"
    rows = _telemetry_rows(12)
    with CsvRecordingWriter(path, TELEMETRY_COLUMNS, metadata={"run_id": 7, "note": "x"}) as writer:
        for row in rows:
            writer.write_row(row)
    return path, rows


def _read_or_error(path: Path) -> Any:
    """The recording, or the ValueError's message (naming the file); any other exception fails."""
    try:
        return read_csv_recording(path)
    except ValueError as error:
        assert str(error).startswith(f"{path}: "), str(error)
        return str(error)


@FUZZ_FILES
@given(st.data())
def test_a_half_written_last_line_reads_back_the_complete_rows(
    recording: tuple[Path, list[tuple[Any, ...]]], data: st.DataObject
) -> None:
    """As after SIGKILL mid-write: every complete row reads back exactly, the partial one is dropped."""
    path, rows = recording
    full = path.read_bytes()
    cut = data.draw(st.integers(0, len(full)))
    cut_path = path.with_name("cut.csv")
    cut_path.write_bytes(full[:cut])
    rec = read_csv_recording(cut_path)
    n = len(rec)
    assert n <= len(rows)
    for k in range(n):
        assert rec.data["seq"][k] == rows[k][2] and rec.data["mode"][k] == rows[k][-2]
    if cut == len(full):
        assert n == len(rows) and rec.metadata == {"run_id": 7, "note": "x"}


@FUZZ_FILES
@given(st.data())
def test_garbage_and_mutated_recordings_raise_only_value_errors(
    recording: tuple[Path, list[tuple[Any, ...]]], data: st.DataObject
) -> None:
    path, _ = recording
    raw = bytearray(path.read_bytes())
    how = data.draw(st.sampled_from(["garbage", "bytes", "insert", "head"]))
    if how == "garbage":
        raw = bytearray(data.draw(st.binary(max_size=400)))
    elif how == "head":
        raw = bytearray(b"# quav.recording/1\n") + bytearray(data.draw(st.binary(max_size=400)))
    else:
        for _ in range(data.draw(st.integers(1, 6))):
            at = data.draw(st.integers(0, len(raw) - 1))
            junk = data.draw(
                st.sampled_from([b",", b'"', b"\n", b"\r", b"\x00", b"#", b"\xff", b"x", b"1e999"])
            )
            raw[at : at + (how == "bytes")] = junk
    bad = path.with_name("bad.csv")
    bad.write_bytes(bytes(raw))
    _read_or_error(bad)


def _text(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def test_hand_picked_bad_recordings(tmp_path: Path, recording: tuple[Path, list[tuple[Any, ...]]]) -> None:
    good, _ = recording
    lines = good.read_text().split("\n")[:-1]  # the format line, 2 metadata lines, the header, rows
    p = tmp_path / "b.csv"
    cases = [
        (["# quav.recording/2", *lines[1:]], "line 1: not a quav recording (expected '# quav.recording/1', got '# quav.recording/2')"),
        ([lines[0], "# run_id 7", *lines[2:]], "line 2: not a '# key: <JSON value>' metadata line"),
        ([lines[0], "# run_id: {7", *lines[2:]], "line 2: metadata 'run_id' is not a JSON value"),
        ([lines[0], "# run_id: 7", "# run_id: 8", *lines[3:]], "line 3: duplicate metadata key 'run_id'"),
        ([lines[0], "# 7up: 1", *lines[2:]], "line 2: not a '# key: <JSON value>' metadata line"),
        ([*lines[:3], "vehicle,,seq", *lines[4:5]], "line 4: column names must be nonempty and unique"),
        ([*lines[:4], "1,7"], "line 5: expected 45 fields, got 2"),
        ([*lines[:4], lines[4].replace(",7,", ",seven,", 1)], "line 5: column 'run_id' must be an integer, got 'seven'"),
        ([*lines[:4], "1" + "," * 44 + "x" * 200_000], "line 5: field larger than field limit (131072)"),
        ([*lines[:3], '"vehicle,run_id', *lines[4:]], "line 4: unexpected end of data"),
    ]  # fmt: skip
    for text, message in cases:
        got = _read_or_error(_text(p, text))
        assert isinstance(got, str) and got.startswith(f"{p}: {message}"), (message, got)
    p.write_bytes(good.read_bytes()[:40] + b"\xff\xfe\n")
    assert _read_or_error(p) == f"{p}: not UTF-8 text (byte 40)"
    p.write_bytes(b"\x00" * 1000 + b"\n")
    assert _read_or_error(p).startswith(f"{p}: line 1: not a quav recording")


def test_training_data_with_missing_columns_or_garbage_is_a_value_error(
    tmp_path: Path, recording: tuple[Path, list[tuple[Any, ...]]]
) -> None:
    from predictor_service.data import load_flights

    good, _ = recording
    lines = good.read_text().split("\n")[:-1]
    header = lines[3].split(",")
    drop = header.index("err_norm_m")
    cut = [",".join(c for i, c in enumerate(line.split(",")) if i != drop) for line in lines[3:4]]
    p = _text(tmp_path / "nocol.csv", [*lines[:3], *cut])
    with pytest.raises(ValueError) as caught:
        load_flights([p])
    assert str(caught.value) == f"{p}: not a telemetry recording (no column 'err_norm_m')"
    garbage = tmp_path / "garbage.csv"
    garbage.write_bytes(os.urandom(2000))
    with pytest.raises(ValueError, match=r"garbage\.csv: "):
        load_flights([garbage])
    half = tmp_path / "half.csv"
    half.write_bytes(good.read_bytes()[:-30])  # a killed writer: the last row is partial
    flights, dt_s = load_flights([half])
    assert sum(len(f.t_s) for f in flights) == 11 and dt_s == 0.02


# -- NPZ run files -----------------------------------------------------------------------------------------


@pytest.fixture
def run_file(tmp_path: Path) -> Path:
    path = tmp_path / "run.npz"
    write_npz_atomic(path, {"t_s": np.arange(50) * 0.02, "pos_enu_m": np.zeros((50, 3))}, {"run_id": 7})
    return path


def _npz_or_error(path: Path) -> Any:
    try:
        return read_npz(path)
    except ValueError as error:
        assert str(error).startswith(f"{path}: "), str(error)
        return str(error)


@FUZZ_FILES
@given(st.data())
def test_cut_and_bit_flipped_run_files_raise_only_value_errors(run_file: Path, data: st.DataObject) -> None:
    raw = bytearray(run_file.read_bytes())
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
        expect_error = True
    else:
        for _ in range(data.draw(st.integers(1, 4))):
            raw[data.draw(st.integers(0, len(raw) - 1))] ^= 1 << data.draw(st.integers(0, 7))
        expect_error = False
    bad = run_file.with_name("bad.npz")
    bad.write_bytes(bytes(raw))
    got = _npz_or_error(bad)
    if expect_error:
        assert isinstance(got, str)


def test_hand_picked_bad_run_files(tmp_path: Path, run_file: Path) -> None:
    tripwire = tmp_path / "unpickled"
    p = tmp_path / "p.npz"
    np.savez(p, x=np.array([_Tripwire(tripwire)], dtype=object), __metadata__=np.array("{}"))
    assert _npz_or_error(p).startswith(f"{p}: array 'x' cannot be read without unpickling (")
    p.write_bytes(pickle.dumps(_Tripwire(tripwire)))
    assert "pickled" in _npz_or_error(p)
    assert not tripwire.exists()
    cases: list[tuple[bytes, str]] = [
        (b"", "not an NPZ run file (empty or truncated)"),
        (run_file.read_bytes()[:100], "not an NPZ run file (File is not a zip file)"),
        (b"PK\x03\x04" + os.urandom(200), "not an NPZ run file ("),
    ]
    for data, message in cases:
        p.write_bytes(data)
        got = _npz_or_error(p)
        assert isinstance(got, str) and got.startswith(f"{p}: {message}"), got
    raw = bytearray(run_file.read_bytes())
    raw[raw.find(b"\x93NUMPY") + 200] ^= 0xFF  # inside the first array's data: a bad CRC
    p.write_bytes(bytes(raw))
    assert _npz_or_error(p).startswith(f"{p}: array ")
    np.savez(p, x=np.zeros(3))
    assert _npz_or_error(p) == f"{p}: no '__metadata__' JSON string; not a quav run file"
    np.savez(p, x=np.zeros(3), __metadata__=np.array("{not json"))
    assert _npz_or_error(p) == f"{p}: '__metadata__' is not valid JSON"
    np.savez(p, __metadata__=np.array(["{}", "{}"]))
    assert _npz_or_error(p) == f"{p}: no '__metadata__' JSON string; not a quav run file"
    np.savez_compressed(p, x=np.zeros(1000), __metadata__=np.array("{}"))
    raw = bytearray(p.read_bytes())
    raw[len(raw) // 3] ^= 0xFF  # inside the deflated data
    p.write_bytes(bytes(raw))
    assert isinstance(_npz_or_error(p), str)
    np.save(tmp_path / "x.npy", np.zeros(3))
    assert _npz_or_error(tmp_path / "x.npy") == f"{tmp_path / 'x.npy'}: not an NPZ run file"


# ---------------------------------------------------------------------------------------------------------
# 5. The same bad files through the real processes: one clear line on stderr, the CLI's exit code, no
# traceback (cli.py: 2 for a bad config; `quav predictor` and `quav train`: 1 for a bad model or data)


@pytest.mark.slow
def test_processes_given_bad_files_exit_with_one_clear_line(tmp_path: Path) -> None:
    import subprocess
    import sys

    (tmp_path / "cfg.toml").write_text('scenario = "hover"\nduration_s = nan\n')
    pickled = tmp_path / "pickled"
    shutil.copytree(DEFAULT_MODEL, pickled)
    tripwire = tmp_path / "unpickled"
    _weights(pickled, pickle.dumps(_Tripwire(tripwire)))
    garbage = tmp_path / "garbage.csv"
    garbage.write_bytes(b"\xff" + os.urandom(3000))
    cases = [
        (["-m", "quav_sitl.tools.cli", "simulate", "--config", str(tmp_path / "cfg.toml")], 2,
         "quav simulate: error: cfg.toml and command line: key 'duration_s': must be finite, got nan"),
        (["-m", "predictor_service", "--model", str(pickled)], 1,
         f"cannot load the model: {pickled / 'model.safetensors'}: not a safetensors file ("),
        (["-m", "quav_sitl.tools.cli", "train", "--data", str(garbage), "--out", str(tmp_path / "out")], 1,
         f"{garbage}: not UTF-8 text (byte 0)"),
    ]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("RUST_LOG", "ZENOH_CONFIG")}
    running = [
        subprocess.Popen(
            [sys.executable, *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for args, _, _ in cases
    ]
    for proc, (args, code, message) in zip(running, cases, strict=True):
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == code, (args, err)
        assert "Traceback" not in err and err.count("\n") == 1 and message in err, (args, err)
    assert not tripwire.exists()
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
