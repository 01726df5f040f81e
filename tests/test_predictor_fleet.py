"""The predictor's fleet path held to its plain references (docs/design.md §8, STYLE lesson 7):

- `decoding.RowDecoder` == `schema.decode` + `alerting.feature_reader` (+ the float32 check) on valid
  payloads, and the same `SchemaError` (message and kind) on malformed ones;
- `fleet.FleetTracker`, one pass per drain, == `alerting.VehicleTracker` + `alerting.forecast_pending`
  with a pass after every sample, over random fleets with several samples of a vehicle in one drain,
  new runs, restarts, repeated times and silent vehicles;
- `fleet.FleetAlerts` == `alerting.AlertState`, step by step;
- `service.forecast_payloads` == `service.forecast_payload`, byte for byte;
- the shipped model's batched forecast == its forecast one window at a time (float tolerance).
"""

from __future__ import annotations

import dataclasses
import json
import random
from typing import Any

import numpy as np
import orjson
import pytest

from predictor_service import decoding, service
from predictor_service.alerting import (
    AlertState,
    Thresholds,
    VehicleTracker,
    feature_reader,
    forecast_pending,
    rounded_forecasts,
)
from predictor_service.decoding import RowDecoder, TelemetryRow, reference_row
from predictor_service.fleet import FleetAlerts, FleetPass, FleetTracker
from predictor_service.predictor import Predictor
from quav_sitl.contracts import schema

DEFAULT_FEATURES = (
    "err_norm_m", "err_h_m", "err_enu_m_2", "vel_h_mps", "vel_enu_mps_2", "tilt_cmd_rad", "u1_n",
)  # fmt: skip
# features that can be null or missing in a valid record: the reference's "not available" errors
NULLABLE_FEATURES = ("err_norm_m", "mass_hat_kg", "d_hat_f_n_0", "sigma1_2", "motor_cmd_3", "d_hat_f_h_n")


def _telemetry_dict(vehicle: int = 3, k: int = 5, err_m: float = 0.1) -> dict[str, Any]:
    t_us = 20_000 * k
    return {
        "schema": "quav.telemetry/1", "vehicle": vehicle, "run_id": 7, "seq": k, "t_s": t_us / 1e6,
        "t_us": t_us, "pos_enu_m": [err_m, 0.0, 2.0], "vel_enu_mps": [0.1, -0.2, 0.05],
        "ref_enu_m": [0.0, 0.0, 2.0], "err_enu_m": [err_m, 0.02, -0.01], "err_norm_m": err_m,
        "euler_rad": [0.01, 0.02, 0.0], "euler_cmd_rad": [0.03, -0.04, 0.0], "u1_n": 17.7,
        "u2_nm": [0.0, 0.0, 0.0], "mass_hat_kg": 1.8, "d_hat_f_n": [0.2, -0.1, 0.0],
        "sigma1": [0.0, 0.0, 0.0], "sigma2": [0.0, 0.0, 0.0], "motor_cmd": [0.5, 0.5, 0.5, 0.5],
        "armed": True, "mode": "AUTO.MISSION", "state_source": "estimate",
    }  # fmt: skip


def _outcome(decode: Any, payload: bytes) -> tuple[Any, ...]:
    try:
        row = decode(payload)
    except schema.SchemaError as exc:
        return ("refused", str(exc), exc.kind)
    return ("accepted", tuple(row), tuple(type(v) for v in row), tuple(type(v) for v in row.row))


# -- the cheap decode --------------------------------------------------------------------------------------


def test_the_fast_decode_checks_every_telemetry_field() -> None:
    assert set(decoding._FIELDS) == {f.name for f in dataclasses.fields(schema.Telemetry)}


@pytest.mark.parametrize("text", [b"NaN", b"Infinity", b"-Infinity", b"1e400", b"-1e400", b"[1e309]"])
def test_orjson_never_yields_a_non_finite_float(text: bytes) -> None:
    """What the fast checks rely on instead of a finiteness test."""
    with pytest.raises(orjson.JSONDecodeError):
        orjson.loads(text)


def test_the_fast_decode_takes_its_fast_path_on_a_valid_sample(monkeypatch: pytest.MonkeyPatch) -> None:
    decoder = RowDecoder(DEFAULT_FEATURES)
    payload = orjson.dumps(_telemetry_dict())
    expected = reference_row(payload, feature_reader(DEFAULT_FEATURES))

    def no_reference(*args: object) -> TelemetryRow:
        raise AssertionError("the reference was used")

    monkeypatch.setattr(decoding, "reference_row", no_reference)
    assert decoder.decode(payload) == expected


def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()  # integers of any size, unlike orjson


def _mutations(valid: dict[str, Any], rng: random.Random) -> list[bytes]:
    """Payloads around a valid one: every field replaced by values of every JSON type, in range and
    out of it, or removed; the whole payload cut, re-typed, or carrying bad tokens."""
    values: list[Any] = [
        None, True, False, 0, 1, -1, 2, 255, 256, 2**31, 2**63, 2**64, 0.0, -0.0, 1.5, -1.5, 1e39, -1e39,
        1e300, "", "x", "AUTO.MISSION", "truth", "estimate", "é", [], [0.0], [0.0, 0.0], [0.0, 0.0, 0.0],
        [1, 2, 3], [0.0, 0.0, 0.0, 0.0], [None, 0.0, 0.0], [True, 0.0, 0.0], ["0", 0.0, 0.0],
        [0.5] * 16, [0.5] * 17, {}, {"a": 1}, [[0.0], 0.0, 0.0],
    ]  # fmt: skip
    out: list[bytes] = []
    for name in valid:
        for value in values:
            out.append(_dumps({**valid, name: value}))
        out.append(_dumps({k: v for k, v in valid.items() if k != name}))
    good = _dumps(valid)
    out += [good[:n] for n in sorted(rng.sample(range(len(good)), 30))]  # cut anywhere
    out += [
        b"", b"{", b"[]", b"null", b"1", b'"x"', b"\xff\xfe", good + b"x", b"\xef\xbb\xbf" + good,
        good.replace(b'"u1_n":17.7', b'"u1_n":NaN'), good.replace(b'"u1_n":17.7', b'"u1_n":Infinity'),
        good.replace(b'"u1_n":17.7', b'"u1_n":1e400'), good.replace(b'"mode":"AUTO.MISSION"', b'"mode":"\\ud800"'),
        good.replace(b'"t_s":0.1', b'"t_s":0.10000000000000002'), good.replace(b'"t_s":0.1', b'"t_s":1e-1'),
        good.replace(b'"seq":5', b'"seq":5.0'), good.replace(b'"vehicle":3', b'"vehicle":3,"vehicle":4'),
        good.replace(b'"err_norm_m":0.1', b'"err_norm_m":1'), good[:-1] + b',"extra":[1,{"x":null}]}',
        json.dumps({**valid, "mode": "AUTO.MISSION\u00e9"}, ensure_ascii=False).encode(),
        orjson.dumps({**valid, "schema": "quav.truth/1"}), orjson.dumps({**valid, "schema": 1}),
        orjson.dumps({**valid, "t_us": 2**63 - 1, "t_s": (2**63 - 1) / 1e6}),
        orjson.dumps({**valid, "t_us": 0, "t_s": 0.0, "seq": 0}),
        orjson.dumps({**valid, "err_enu_m": [1e39, 0.0, 0.0], "err_norm_m": 1e39}),
        orjson.dumps({**valid, "d_hat_f_n": None, "sigma1": None, "sigma2": None, "mass_hat_kg": None}),
        orjson.dumps({**valid, "motor_cmd": []}),
        b"[" * 100_000,
    ]  # fmt: skip
    return out


@pytest.mark.parametrize("features", [DEFAULT_FEATURES, NULLABLE_FEATURES], ids=["default", "nullable"])
def test_the_fast_decode_accepts_and_refuses_exactly_what_the_reference_does(
    features: tuple[str, ...],
) -> None:
    decoder = RowDecoder(features)
    read = feature_reader(features)
    rng = random.Random(8)
    payloads = _mutations(_telemetry_dict(), rng)
    accepted = refused = 0
    for payload in payloads:
        fast, slow = _outcome(decoder.decode, payload), _outcome(lambda p: reference_row(p, read), payload)
        assert fast == slow, payload[:300]
        accepted += fast[0] == "accepted"
        refused += fast[0] == "refused"
    assert accepted > 50 and refused > 500  # both kinds are exercised


def test_the_fast_decode_equals_the_reference_on_random_valid_samples() -> None:
    decoder = RowDecoder(DEFAULT_FEATURES)
    read = feature_reader(DEFAULT_FEATURES)
    rng = np.random.default_rng(3)
    for k in range(2000):
        d = _telemetry_dict(vehicle=int(rng.integers(1, 256)), k=int(rng.integers(0, 10**9)))
        for name in ("pos_enu_m", "vel_enu_mps", "err_enu_m", "euler_cmd_rad", "d_hat_f_n"):
            d[name] = (rng.normal(0, 10.0 ** rng.integers(-6, 3), 3)).tolist()
        d["err_norm_m"] = float(abs(rng.normal(0, 1)))
        d["u1_n"] = float(rng.normal(17, 5))
        d["motor_cmd"] = rng.random(int(rng.integers(0, 17))).tolist()
        payload = (
            schema.encode(schema.decode(orjson.dumps(d), schema.Telemetry)) if k % 2 else orjson.dumps(d)
        )
        assert _outcome(decoder.decode, payload) == _outcome(lambda p: reference_row(p, read), payload)


# -- the fleet tracker ---------------------------------------------------------------------------------------


class _WindowModel:
    """A deterministic stand-in whose forecast depends on every row of the window, in order, row by
    row: a batch of any size gives each window the same bits."""

    lookback = 6
    features = ("err_norm_m", "err_enu_m_0", "vel_enu_mps_1")
    horizon = 4
    dt_s = 0.02

    def forecast(self, windows: np.ndarray) -> np.ndarray:
        w = np.asarray(windows, dtype=np.float64)
        weights = np.arange(1, self.lookback + 1, dtype=np.float64) / self.lookback
        trend = (w[:, :, 0] * weights).sum(axis=1) / weights.sum()
        steps = np.arange(1, self.horizon + 1)
        return np.abs(trend[:, None] + steps * (w[:, -1, 0] - w[:, 0, 0])[:, None] + 0.01 * w[:, -1, 1:2])


def _stream(
    rng: np.random.Generator, *, vehicles: int, steps: int, events: float = 1.0
) -> list[list[dict[str, Any]]]:
    """Batches (one drain each) of telemetry dicts for a random fleet: errors that wander and burst
    past the thresholds, new runs, controller restarts (seq back), time going backwards, repeated
    times, vehicles falling silent and coming back."""
    state = {v: {"run": 1, "k": 0, "seq": 0, "err": 0.05} for v in range(1, vehicles + 1)}
    batches: list[list[dict[str, Any]]] = []
    for _ in range(steps):
        batch = []
        for v, s in state.items():
            if rng.random() < 0.1:  # silent this step
                continue
            event = rng.random() / events
            if event < 0.005:
                s["run"] += 1
            elif event < 0.01:
                s["seq"] = 0  # a restarted controller
            elif event < 0.015:
                s["k"] = max(0, s["k"] - 3)  # time going backwards
            elif event < 0.03:
                s["k"] = max(0, s["k"] - 1)  # the same time again
            s["err"] = abs(0.9 * s["err"] + rng.normal(0.03, 0.15 if rng.random() < 0.1 else 0.02))
            d = _telemetry_dict(vehicle=v, k=s["k"], err_m=float(s["err"]))
            d["run_id"], d["seq"] = s["run"], s["seq"]
            d["vel_enu_mps"] = rng.normal(0, 0.5, 3).tolist()
            batch.append(d)
            s["k"] += 1
            s["seq"] += 1
            for _ in range(int(rng.integers(1, 4)) if rng.random() < 0.05 else 0):  # more in this drain
                if rng.random() < 0.2 * events:  # a new run or a restart behind a waiting sample
                    if rng.random() < 0.5:
                        s["run"] += 1
                    else:
                        s["seq"] = 0
                s["k"] += 1
                d2 = {
                    **d,
                    "run_id": s["run"],
                    "seq": s["seq"],
                    "t_us": 20_000 * s["k"],
                    "t_s": 20_000 * s["k"] / 1e6,
                }
                batch.append(d2)
                s["k"] += 1
                s["seq"] += 1
        rng.shuffle(batch)  # type: ignore[arg-type]  # across vehicles, and a vehicle's own out of order
        batches.append(batch)
    return batches


def _thresholds_for(vehicle: int) -> Thresholds:
    if vehicle % 3 == 0:
        return Thresholds(warning_m=0.25, critical_m=0.5, clear_m=0.1)
    return Thresholds(warning_m=0.3, critical_m=1.0, clear_m=0.2)


def _as_rows(p: FleetPass) -> list[tuple[Any, ...]]:
    transitions = dict(p.transitions)
    return [
        (
            p.vehicles[i],
            p.run_ids[i],
            p.t_s[i],
            p.t_us[i],
            tuple(p.forecasts_m[i].tolist()),
            transitions.get(i),
        )
        for i in range(len(p))
    ]


def _run_both(
    model: Any, batches: list[list[dict[str, Any]]], *, consecutive: int, clear: int
) -> tuple[dict[int, list[tuple[Any, ...]]], dict[int, list[tuple[Any, ...]]]]:
    """Each vehicle's forecasts and level changes: the reference with a pass after every sample, and
    the fleet tracker with one pass per drain (``batches``)."""
    ref = VehicleTracker(
        lookback=model.lookback, features=model.features, thresholds_for=_thresholds_for,
        consecutive=consecutive, clear_consecutive=clear,
    )  # fmt: skip
    fleet = FleetTracker(
        lookback=model.lookback, n_features=len(model.features), thresholds_for=_thresholds_for,
        consecutive=consecutive, clear_consecutive=clear, capacity=4,
    )  # fmt: skip
    decoder = RowDecoder(model.features)
    slow: dict[int, list[tuple[Any, ...]]] = {}
    fast: dict[int, list[tuple[Any, ...]]] = {}
    for step, batch in enumerate(batches):
        now = 0.02 * step
        for d in batch:
            payload = orjson.dumps(d)
            record = schema.decode(payload, schema.Telemetry)
            assert ref.add(record, now) == fleet.add(decoder.decode(payload), now)
            for r in forecast_pending(ref, model):
                slow.setdefault(r.vehicle, []).append(
                    (r.run_id, r.t_s, r.t_us, r.err_norm_pred_m, r.transition)
                )
        got = fleet.forecast(model)
        for row in [] if got is None else _as_rows(got):
            fast.setdefault(row[0], []).append(row[1:])
        assert ref.expire(now, 0.1) == fleet.expire(now, 0.1)
        assert ref.served == fleet.served
    assert fleet.skipped == 0
    return slow, fast


def test_the_fleet_tracker_forecasts_every_sample_as_a_pass_after_every_sample() -> None:
    model = _WindowModel()
    batches = _stream(np.random.default_rng(11), vehicles=90, steps=400)
    slow, fast = _run_both(model, batches, consecutive=3, clear=5)
    assert fast == slow
    levels = [tr.level for rows in slow.values() for *_, tr in rows if tr is not None]
    assert {"warning", "critical", "clear"} <= set(levels)  # every kind of level change was compared
    assert sum(map(len, slow.values())) > 20_000


def test_the_fleet_tracker_with_the_shipped_model_forecasts_as_the_per_vehicle_tracker() -> None:
    model = Predictor.load_default()
    # long enough for a thousand forecasts whatever the shipped model's lookback (a window fills first)
    steps = model.lookback + 150
    batches = _stream(np.random.default_rng(5), vehicles=40, steps=steps, events=0.1)
    slow, fast = _run_both(model, batches, consecutive=3, clear=25)
    assert {v: [row[:3] for row in rows] for v, rows in fast.items()} == {
        v: [row[:3] for row in rows] for v, rows in slow.items()
    }
    a = np.array([row[3] for v in sorted(slow) for row in slow[v]])
    b = np.array([row[3] for v in sorted(fast) for row in fast[v]])
    # batches of other sizes may differ in float32's last bit, which can move a 10 µm rounding a step
    np.testing.assert_allclose(b, a, rtol=0, atol=1.5e-5)
    assert len(a) > 1000


def test_a_sample_waiting_behind_more_than_the_backlog_is_skipped_and_counted() -> None:
    model = _WindowModel()
    tracker = FleetTracker(
        lookback=model.lookback, n_features=3, thresholds_for=_thresholds_for, backlog=4, consecutive=1
    )
    decoder = RowDecoder(model.features)
    n = model.lookback + 4 + 5
    for k in range(n):
        tracker.add(decoder.decode(orjson.dumps(_telemetry_dict(vehicle=9, k=k, err_m=2.0))), now_s=0.0)
    batch = tracker.forecast(model)
    assert batch is not None
    assert batch.t_us == [20_000 * k for k in range(n - 5, n)]  # the newest backlog + 1, oldest first
    assert tracker.skipped == n - model.lookback + 1 - 5
    assert [tr.level for _, tr in batch.transitions] == ["critical"]  # once, at the first forecast


def test_the_batched_forecast_is_the_forecast_one_window_at_a_time() -> None:
    model = Predictor.load_default()
    rng = np.random.default_rng(2)
    windows = np.abs(rng.normal(0.1, 0.2, (300, model.lookback, len(model.features)))).astype(np.float32)
    windows[:, :, -1] = rng.normal(18, 3, (300, model.lookback))  # u1_n
    batched = model.forecast(windows)
    alone = np.concatenate([model.forecast(windows[i : i + 1]) for i in range(len(windows))])
    np.testing.assert_allclose(batched, alone, rtol=0, atol=1e-5)


def test_fleet_alerts_are_the_alert_state_of_each_vehicle() -> None:
    rng = np.random.default_rng(9)
    n = 50
    thresholds = [_thresholds_for(v) for v in range(n)]
    ref = [AlertState(th, consecutive=3, clear_consecutive=7) for th in thresholds]
    fleet = FleetAlerts(8, consecutive=3, clear_consecutive=7)
    fleet.grow(n)
    for slot, th in enumerate(thresholds):
        fleet.start(slot, th)
    changes = 0
    levels: set[str] = set()
    for step in range(3000):
        slots = np.flatnonzero(rng.random(n) < 0.7)
        peaks = np.round(np.abs(rng.normal(0.25, 0.4, len(slots))), 2)
        if step % 500 == 499:
            fleet.reset(7)
            ref[7].reset()
        expected = [
            (i, tr) for i, s in enumerate(slots) if (tr := ref[s].update(float(peaks[i]))) is not None
        ]
        assert fleet.update(slots, peaks) == expected
        levels.update(tr.level for _, tr in expected)
        changes += len(expected)
    assert changes > 50 and levels == {"warning", "critical", "clear"}


def test_the_fleet_tracker_grows_past_its_capacity_and_reuses_free_slots() -> None:
    model = _WindowModel()
    tracker = FleetTracker(lookback=model.lookback, n_features=3, thresholds_for=_thresholds_for, capacity=2)
    decoder = RowDecoder(model.features)
    for k in range(model.lookback):
        for v in range(1, 12):
            tracker.add(decoder.decode(orjson.dumps(_telemetry_dict(vehicle=v, k=k))), now_s=float(v))
    assert tracker.capacity == 16 and tracker.served == list(range(1, 12))
    batch = tracker.forecast(model)
    assert batch is not None and batch.vehicles == list(range(1, 12))
    assert tracker.expire(now_s=8.5, timeout_s=3.0) == [1, 2, 3, 4, 5]
    tracker.add(decoder.decode(orjson.dumps(_telemetry_dict(vehicle=200, k=0))), now_s=9.0)
    assert tracker.capacity == 16 and 200 in tracker and tracker.served == [6, 7, 8, 9, 10, 11, 200]
    assert tracker.forecast(model) is None  # 200's window is not full


# -- publishing -----------------------------------------------------------------------------------------------


def test_the_fast_forecast_payloads_are_forecast_payload_byte_for_byte() -> None:
    rng = np.random.default_rng(6)
    raw = np.abs(rng.normal(0, 1, (64, 75))) * 10.0 ** rng.integers(-6, 3, (64, 1))
    raw[3, 0] = 0.0
    raw[4, :] = -0.0
    raw[5, 7] = np.nan
    raw[6, 9] = np.inf
    forecasts = rounded_forecasts(raw)
    batch = FleetPass(
        vehicles=list(range(1, 65)), run_ids=[int(x) for x in rng.integers(0, 2**31, 64)],
        t_s=[k * 20_000 / 1e6 for k in range(64)], t_us=[k * 20_000 for k in range(64)],
        forecasts_m=forecasts, transitions=[],
    )  # fmt: skip
    got = service.forecast_payloads(batch, dt_s=0.02, horizon_s=75 * 0.02, model="pso-lstm")
    assert [v for v, _ in got] == batch.vehicles
    for i, (vehicle, payload) in enumerate(got):
        fields = dict(
            vehicle=vehicle, run_id=batch.run_ids[i], t_s=batch.t_s[i], t_us=batch.t_us[i], dt_s=0.02,
            horizon_s=75 * 0.02, err_norm_pred_m=tuple(forecasts[i].tolist()), model="pso-lstm",
        )  # fmt: skip
        if i in (5, 6):
            assert payload is None
            with pytest.raises(ValueError, match="finite"):
                service.forecast_payload(**fields)  # type: ignore[arg-type]
        else:
            assert payload == service.forecast_payload(**fields)  # type: ignore[arg-type]
            assert schema.decode(payload, schema.Forecast).err_norm_pred_m == fields["err_norm_pred_m"]


def test_the_finiteness_check_of_a_batch_finds_one_bad_value_and_passes_huge_finite_ones() -> None:
    model = Predictor.load_default()
    windows = np.full((200, model.lookback, len(model.features)), np.finfo(np.float32).max, np.float32)
    windows[:, :, 0] = 0.1
    assert model.forecast(windows).shape == (200, model.horizon)  # huge but finite: accepted
    for bad in (np.nan, np.inf, -np.inf):
        w = windows.copy()
        w[137, 5, 3] = bad
        with pytest.raises(ValueError, match=r"^windows must be finite \(no NaN or inf\)$"):
            model.forecast(w)
