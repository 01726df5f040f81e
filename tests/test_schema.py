"""The zenoh payload schema: round trips, exact error messages, recording columns."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from quav_sitl.contracts import schema
from quav_sitl.contracts.schema import SCHEMAS, Alert, Forecast, SchemaError, Telemetry, Truth

# ---------------------------------------------------------------------------------------------------------
# Strategies

finite = st.floats(allow_nan=False, allow_infinity=False)
nonnegative = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)
positive = st.floats(min_value=0.0, exclude_min=True, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite)
vec3_or_none = st.none() | vec3
vehicles = st.integers(1, 255)
run_ids = st.integers(0, 2**31 - 1)
counts = st.integers(0, 2**63 - 1)


@st.composite
def times(draw: st.DrawFn) -> dict[str, Any]:
    t_us = draw(st.integers(0, 2**63 - 1))
    return {"t_us": t_us, "t_s": t_us / 1e6}


@st.composite
def telemetry(draw: st.DrawFn, *, max_motors: int = 16) -> Telemetry:
    return Telemetry(
        vehicle=draw(vehicles),
        run_id=draw(run_ids),
        seq=draw(counts),
        **draw(times()),
        pos_enu_m=draw(vec3),
        vel_enu_mps=draw(vec3),
        ref_enu_m=draw(vec3),
        err_enu_m=draw(vec3),
        err_norm_m=draw(nonnegative),
        euler_rad=draw(vec3),
        euler_cmd_rad=draw(vec3),
        u1_n=draw(finite),
        u2_nm=draw(vec3),
        mass_hat_kg=draw(st.none() | finite),
        d_hat_f_n=draw(vec3_or_none),
        sigma1=draw(vec3_or_none),
        sigma2=draw(vec3_or_none),
        motor_cmd=tuple(draw(st.lists(finite, max_size=max_motors))),
        armed=draw(st.booleans()),
        mode=draw(st.text(min_size=1)),
        state_source=draw(st.sampled_from(["estimate", "truth"])),
    )


@st.composite
def truth(draw: st.DrawFn) -> Truth:
    return Truth(
        vehicle=draw(vehicles),
        run_id=draw(run_ids),
        **draw(times()),
        pos_enu_m=draw(vec3),
        vel_enu_mps=draw(vec3),
        euler_rad=draw(vec3),
        mass_kg=draw(positive),
        d_f_n=draw(vec3),
        d_tau_nm=draw(vec3),
    )


@st.composite
def forecast(draw: st.DrawFn, *, max_horizon: int | None = None) -> Forecast:
    return Forecast(
        vehicle=draw(vehicles),
        run_id=draw(run_ids),
        **draw(times()),
        dt_s=draw(positive),
        horizon_s=draw(positive),
        err_norm_pred_m=tuple(draw(st.lists(finite, min_size=1, max_size=max_horizon))),
        model=draw(st.text()),
    )


@st.composite
def alert(draw: st.DrawFn) -> Alert:
    return Alert(
        vehicle=draw(vehicles),
        run_id=draw(run_ids),
        **draw(times()),
        level=draw(st.sampled_from(["warning", "critical", "clear"])),
        peak_pred_m=draw(finite),
        threshold_m=draw(finite),
        horizon_s=draw(finite),
        message=draw(st.text()),
    )


any_record = telemetry() | truth() | forecast() | alert()


def _telemetry_fields() -> dict[str, Any]:
    return dict(
        vehicle=1,
        run_id=7,
        seq=3,
        t_s=1.5,
        t_us=1_500_000,
        pos_enu_m=(0.1, 0.2, 1.0),
        vel_enu_mps=(0.0, 0.0, 0.0),
        ref_enu_m=(0.0, 0.0, 1.0),
        err_enu_m=(0.1, 0.2, 0.0),
        err_norm_m=0.25,
        euler_rad=(0.0, 0.0, 0.5),
        euler_cmd_rad=(0.0, 0.0, 0.5),
        u1_n=14.7,
        u2_nm=(0.0, 0.0, 0.0),
        mass_hat_kg=1.5,
        d_hat_f_n=(0.0, 0.0, 0.1),
        sigma1=None,
        sigma2=None,
        motor_cmd=(0.5, 0.5, 0.5, 0.5),
        armed=True,
        mode="offboard",
        state_source="estimate",
    )


def _payload(**changes: Any) -> dict[str, Any]:
    """A valid telemetry payload (as a JSON object) with some fields changed or removed (value ...)."""
    obj = json.loads(schema.encode(Telemetry(**_telemetry_fields())))
    for key, value in changes.items():
        if value is ...:
            del obj[key]
        else:
            obj[key] = value
    return obj


# ---------------------------------------------------------------------------------------------------------
# Round trips


@given(any_record)
def test_every_record_type_round_trips_through_json(record: schema.Record) -> None:
    payload = schema.encode(record)
    assert isinstance(payload, bytes) and payload.isascii()
    assert json.loads(payload)["schema"] == record.SCHEMA
    decoded = schema.decode(payload)
    assert decoded == record
    assert type(decoded) is type(record)
    assert schema.decode(payload.decode(), type(record)) == record
    assert schema.encode(decoded) == payload


@given(telemetry())
def test_decoded_vectors_are_tuples_and_nulls_stay_none(record: Telemetry) -> None:
    decoded = schema.decode(schema.encode(record))
    assert isinstance(decoded.pos_enu_m, tuple) and isinstance(decoded.motor_cmd, tuple)
    for name in ("mass_hat_kg", "d_hat_f_n", "sigma1", "sigma2"):
        assert (getattr(decoded, name) is None) == (getattr(record, name) is None)


def test_encoding_is_compact_strict_json_with_schema_first() -> None:
    payload = schema.encode(Telemetry(**_telemetry_fields()))
    assert payload.startswith(b'{"schema":"quav.telemetry/1","vehicle":1,')
    assert b" " not in payload

    def no_constants(token: str) -> None:
        raise AssertionError(token)

    obj = json.loads(payload, parse_constant=no_constants)
    assert obj["sigma1"] is None and obj["motor_cmd"] == [0.5, 0.5, 0.5, 0.5]


def test_records_are_frozen_and_replace_revalidates() -> None:
    record = Telemetry(**_telemetry_fields())
    with pytest.raises(dataclasses.FrozenInstanceError):
        record.seq = 4  # type: ignore[misc]
    assert dataclasses.replace(record, seq=4).seq == 4
    with pytest.raises(SchemaError, match="field 'seq' must be >= 0, got -1"):
        dataclasses.replace(record, seq=-1)


def test_construction_normalises_numpy_and_int_values() -> None:
    fields = _telemetry_fields() | {
        "pos_enu_m": np.array([1.0, 2.0, 3.0]),
        "u1_n": 15,
        "seq": np.int64(3),
        "motor_cmd": np.array([0.25, 0.5], dtype=np.float32),
    }
    record = Telemetry(**fields)
    assert record.pos_enu_m == (1.0, 2.0, 3.0) and type(record.pos_enu_m[0]) is float
    assert record.u1_n == 15.0 and type(record.u1_n) is float
    assert record.seq == 3 and type(record.seq) is int
    assert record.motor_cmd == (0.25, 0.5)
    assert schema.decode(schema.encode(record)) == record


def test_unknown_extra_fields_are_ignored() -> None:
    obj = _payload(added_in_a_later_release=[1, 2, 3], battery_v=11.1)
    record = schema.decode(json.dumps(obj))
    assert record == Telemetry(**_telemetry_fields())
    assert not hasattr(record, "battery_v")
    assert b"battery_v" not in schema.encode(record)


def test_schemas_lists_every_record_type() -> None:
    assert dict(SCHEMAS) == {
        "quav.alert/1": Alert,
        "quav.forecast/1": Forecast,
        "quav.telemetry/1": Telemetry,
        "quav.truth/1": Truth,
    }
    assert issubclass(SchemaError, ValueError)


# ---------------------------------------------------------------------------------------------------------
# Malformed payloads: every kind, with its exact message

T = "quav.telemetry/1"

MALFORMED: list[tuple[Any, str]] = [
    (b"\xff{}", "payload is not valid JSON: not UTF-8 (invalid start byte at byte 0)"),
    (b"", "payload is not valid JSON: Expecting value at char 0"),
    ("{", "payload is not valid JSON: Expecting property name enclosed in double quotes at char 1"),
    ('{"schema": "quav.truth/1"} x', "payload is not valid JSON: Extra data at char 27"),
    ("[" * 100_000 + "]" * 100_000, "payload is not valid JSON: nested too deeply"),
    ("[1, 2]", "payload must be a JSON object, got list"),
    ("3", "payload must be a JSON object, got integer"),
    ("null", "payload must be a JSON object, got null"),
    ('"quav.telemetry/1"', "payload must be a JSON object, got string"),
    ({}, "payload has no 'schema' field"),
    ({"schema": 1}, "payload field 'schema' must be a string, got integer"),
    (
        _payload(schema="quav.telemetry/9"),
        "unknown schema 'quav.telemetry/9' "
        "(known: quav.alert/1, quav.forecast/1, quav.telemetry/1, quav.truth/1)",
    ),
    (_payload(pos_enu_m=...), f"{T}: missing field 'pos_enu_m'"),
    (_payload(sigma1=...), f"{T}: missing field 'sigma1'"),  # nullable, but still required
    (_payload(pos_enu_m=[1.0, 2.0]), f"{T}: field 'pos_enu_m' must be a list of 3 numbers, got a list of 2"),
    (_payload(pos_enu_m="1,2,3"), f"{T}: field 'pos_enu_m' must be a list of 3 numbers, got string"),
    (_payload(pos_enu_m=None), f"{T}: field 'pos_enu_m' must be a list of 3 numbers, got null"),
    (_payload(pos_enu_m=[0, "1", 2]), f"{T}: field 'pos_enu_m' element 1 must be a number, got string"),
    (_payload(pos_enu_m=[0, True, 2]), f"{T}: field 'pos_enu_m' element 1 must be a number, got boolean"),
    (_payload(d_hat_f_n={}), f"{T}: field 'd_hat_f_n' must be a list of 3 numbers or null, got object"),
    (
        _payload(motor_cmd=[0.5] * 17),
        f"{T}: field 'motor_cmd' must be a list of 0 to 16 numbers, got a list of 17",
    ),
    (_payload(t_s="1.5"), f"{T}: field 't_s' must be a number, got string"),
    (_payload(t_s=True), f"{T}: field 't_s' must be a number, got boolean"),
    (_payload(u1_n=[14.7]), f"{T}: field 'u1_n' must be a number, got list"),
    (_payload(mass_hat_kg="1.5"), f"{T}: field 'mass_hat_kg' must be a number or null, got string"),
    (_payload(seq=1.5), f"{T}: field 'seq' must be an integer, got number"),
    (_payload(seq=2.0), f"{T}: field 'seq' must be an integer, got number"),
    (_payload(vehicle=True), f"{T}: field 'vehicle' must be an integer, got boolean"),
    (_payload(armed=1), f"{T}: field 'armed' must be a boolean, got integer"),
    (_payload(mode=None), f"{T}: field 'mode' must be a string, got null"),
    (_payload(vehicle=0), f"{T}: field 'vehicle' must be >= 1, got 0"),
    (_payload(vehicle=256), f"{T}: field 'vehicle' must be <= 255, got 256"),
    (_payload(run_id=2**31), f"{T}: field 'run_id' must be <= 2147483647, got 2147483648"),
    (_payload(seq=-1), f"{T}: field 'seq' must be >= 0, got -1"),
    (_payload(t_us=2**63), f"{T}: field 't_us' must be <= 9223372036854775807, got 9223372036854775808"),
    (_payload(err_norm_m=-0.5), f"{T}: field 'err_norm_m' must be >= 0, got -0.5"),
    (_payload(state_source="gps"), f"{T}: field 'state_source' must be one of estimate, truth, got 'gps'"),
    (_payload(mode=""), f"{T}: field 'mode' must be a nonempty string, got ''"),
    (_payload(mode="x\ud800"), f"{T}: field 'mode' must be valid Unicode text, got a lone surrogate"),
    (_payload(t_s=1.4), f"{T}: field 't_s' must equal t_us / 1e6 = 1.5, got 1.4"),
    (_payload(t_s=1.5 + 2**-52), f"{T}: field 't_s' must equal t_us / 1e6 = 1.5, got 1.5000000000000002"),
    (_payload(pos_enu_m=[0, 1e400, 0]), f"{T}: field 'pos_enu_m' element 1 must be finite, got inf"),
    (_payload(u1_n=10**400), f"{T}: field 'u1_n' must be finite, got an integer too large for a float"),
]


@pytest.mark.parametrize(("payload", "message"), MALFORMED, ids=[m for _, m in MALFORMED])
def test_malformed_payloads_raise_exact_messages(payload: Any, message: str) -> None:
    data = payload if isinstance(payload, bytes | str) else json.dumps(payload)
    with pytest.raises(SchemaError) as caught:
        schema.decode(data)
    assert str(caught.value) == message


@pytest.mark.parametrize(
    ("token", "field", "message"),
    [
        ("NaN", "err_norm_m", f"{T}: field 'err_norm_m' must be finite, got nan"),
        ("Infinity", "u1_n", f"{T}: field 'u1_n' must be finite, got inf"),
        ("-Infinity", "mass_hat_kg", f"{T}: field 'mass_hat_kg' must be finite, got -inf"),
        ("[0, Infinity, 0]", "pos_enu_m", f"{T}: field 'pos_enu_m' element 1 must be finite, got inf"),
        ("[0.5, NaN]", "motor_cmd", f"{T}: field 'motor_cmd' element 1 must be finite, got nan"),
    ],
)
def test_nan_and_infinity_tokens_are_rejected_on_decode(token: str, field: str, message: str) -> None:
    text = json.dumps(_payload(**{field: "PLACEHOLDER"})).replace('"PLACEHOLDER"', token)
    with pytest.raises(SchemaError) as caught:
        schema.decode(text)
    assert str(caught.value) == message


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"err_norm_m": math.nan}, f"{T}: field 'err_norm_m' must be finite, got nan"),
        ({"u1_n": -math.inf}, f"{T}: field 'u1_n' must be finite, got -inf"),
        ({"pos_enu_m": (0.0, math.inf, 0.0)}, f"{T}: field 'pos_enu_m' element 1 must be finite, got inf"),
        ({"sigma2": np.array([0.0, 0.0, np.nan])}, f"{T}: field 'sigma2' element 2 must be finite, got nan"),
        ({"seq": True}, f"{T}: field 'seq' must be an integer, got boolean"),
        ({"armed": np.True_}, f"{T}: field 'armed' must be a boolean, got numpy.bool"),
        ({"pos_enu_m": (1.0, 2.0)}, f"{T}: field 'pos_enu_m' must be a list of 3 numbers, got a list of 2"),
        ({"state_source": "gps"}, f"{T}: field 'state_source' must be one of estimate, truth, got 'gps'"),
        ({"t_s": 1.5 + 1e-9}, f"{T}: field 't_s' must equal t_us / 1e6 = 1.5, got 1.500000001"),
    ],
)
def test_construction_validates_like_decoding(changes: dict[str, Any], message: str) -> None:
    with pytest.raises(SchemaError) as caught:
        Telemetry(**(_telemetry_fields() | changes))
    assert str(caught.value) == message


def test_each_record_type_checks_its_own_ranges() -> None:
    good_truth = dict(
        vehicle=2,
        run_id=0,
        t_s=0.0,
        t_us=0,
        pos_enu_m=(0.0, 0.0, 0.0),
        vel_enu_mps=(0.0, 0.0, 0.0),
        euler_rad=(0.0, 0.0, 0.0),
        mass_kg=1.5,
        d_f_n=(0.0, 0.0, 0.0),
        d_tau_nm=(0.0, 0.0, 0.0),
    )
    Truth(**good_truth)
    with pytest.raises(SchemaError, match=r"^quav\.truth/1: field 'mass_kg' must be > 0, got 0\.0$"):
        Truth(**(good_truth | {"mass_kg": 0}))
    good_forecast = dict(
        vehicle=1,
        run_id=0,
        t_s=0.02,
        t_us=20_000,
        dt_s=0.02,
        horizon_s=1.0,
        err_norm_pred_m=(0.1,),
        model="persistence",
    )
    Forecast(**good_forecast)
    with pytest.raises(SchemaError) as caught:
        Forecast(**(good_forecast | {"err_norm_pred_m": ()}))
    assert str(caught.value) == (
        "quav.forecast/1: field 'err_norm_pred_m' must be a list of at least 1 number, got a list of 0"
    )
    with pytest.raises(SchemaError, match=r"^quav\.forecast/1: field 'dt_s' must be > 0, got -0\.02$"):
        Forecast(**(good_forecast | {"dt_s": -0.02}))
    good_alert = dict(
        vehicle=1,
        run_id=0,
        t_s=0.02,
        t_us=20_000,
        level="warning",
        peak_pred_m=0.6,
        threshold_m=0.5,
        horizon_s=1.0,
        message="",
    )
    Alert(**good_alert)
    with pytest.raises(SchemaError) as caught:
        Alert(**(good_alert | {"level": "info"}))
    assert str(caught.value) == (
        "quav.alert/1: field 'level' must be one of warning, critical, clear, got 'info'"
    )


def test_expected_type_rejects_other_schemas() -> None:
    payload = schema.encode(
        Truth(
            vehicle=1,
            run_id=0,
            t_s=0.0,
            t_us=0,
            pos_enu_m=(0.0, 0.0, 0.0),
            vel_enu_mps=(0.0, 0.0, 0.0),
            euler_rad=(0.0, 0.0, 0.0),
            mass_kg=1.5,
            d_f_n=(0.0, 0.0, 0.0),
            d_tau_nm=(0.0, 0.0, 0.0),
        )
    )
    with pytest.raises(SchemaError) as caught:
        schema.decode(payload, Telemetry)
    assert str(caught.value) == "expected schema 'quav.telemetry/1', got 'quav.truth/1'"
    assert isinstance(schema.decode(payload, Truth), Truth)
    with pytest.raises(TypeError):
        schema.decode(payload, dict)  # type: ignore[call-overload]


# ---------------------------------------------------------------------------------------------------------
# Recording columns


def test_columns_flatten_vectors_and_omit_the_schema_field() -> None:
    names = schema.columns(Telemetry)
    assert names[:8] == (
        "vehicle",
        "run_id",
        "seq",
        "t_s",
        "t_us",
        "pos_enu_m_0",
        "pos_enu_m_1",
        "pos_enu_m_2",
    )
    assert names[-7:] == (
        "motor_cmd_0",
        "motor_cmd_1",
        "motor_cmd_2",
        "motor_cmd_3",
        "armed",
        "mode",
        "state_source",
    )
    assert "schema" not in names and len(set(names)) == len(names) == 45
    assert schema.columns(Truth, prefix="true_")[:3] == ("true_vehicle", "true_run_id", "true_t_s")
    assert len(schema.columns(Forecast)) == 6 + 50 + 1  # ..., err_norm_pred_m_0..49, model
    assert schema.columns(Alert) == (
        "vehicle",
        "run_id",
        "t_s",
        "t_us",
        "level",
        "peak_pred_m",
        "threshold_m",
        "horizon_s",
        "message",
    )
    kinds = dict(zip(names, schema.column_kinds(Telemetry), strict=True))
    assert [kinds[n] for n in ("vehicle", "t_s", "pos_enu_m_0", "armed", "mode")] == [
        "int",
        "float",
        "float",
        "bool",
        "str",
    ]


def test_flatten_pads_short_vectors_and_empties_null_ones() -> None:
    record = Telemetry(**(_telemetry_fields() | {"motor_cmd": (0.1, 0.2), "mass_hat_kg": None}))
    cells = dict(zip(schema.columns(Telemetry), schema.flatten(record), strict=True))
    assert [cells[f"motor_cmd_{i}"] for i in range(4)] == [0.1, 0.2, None, None]
    assert [cells[f"sigma1_{i}"] for i in range(3)] == [None, None, None]
    assert cells["mass_hat_kg"] is None and cells["armed"] is True and cells["t_us"] == 1_500_000
    with pytest.raises(ValueError, match="'motor_cmd' has 6 values; its recording columns hold at most 4"):
        schema.flatten(Telemetry(**(_telemetry_fields() | {"motor_cmd": (0.5,) * 6})))


@given(telemetry(max_motors=4) | truth() | forecast(max_horizon=50) | alert())
def test_unflatten_inverts_flatten(record: schema.Record) -> None:
    cells = schema.flatten(record)
    assert len(cells) == len(schema.columns(type(record)))
    assert schema.unflatten(type(record), cells) == record


def test_unflatten_reads_cells_as_a_recording_gives_them() -> None:
    record = Telemetry(**(_telemetry_fields() | {"motor_cmd": (0.1,), "mass_hat_kg": None}))

    def read_back(cell: Any) -> Any:
        if cell is None:
            return np.float64(math.nan)
        if isinstance(cell, str):
            return np.str_(cell)
        return np.int64(cell) if isinstance(cell, int) else np.float64(cell)  # armed comes back as 0/1

    as_read = [read_back(cell) for cell in schema.flatten(record)]
    assert schema.unflatten(Telemetry, as_read) == record
    with pytest.raises(SchemaError, match=r"^quav\.telemetry/1: expected 45 column values, got 44$"):
        schema.unflatten(Telemetry, as_read[:-1])
    as_read[5] = np.float64(math.nan)  # pos_enu_m_0 is not nullable
    with pytest.raises(SchemaError, match="field 'pos_enu_m' element 0 must be a number, got null"):
        schema.unflatten(Telemetry, as_read)
