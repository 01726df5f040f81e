"""Alerts end to end (issue 8): real router, plant, controller and predictor on loopback, and the
offline replay the lead time is computed with.

The process tests (``slow``) start `quav router` on a free port, connect everything to it explicitly
(multicast scouting stays off), and wait for readiness — a bound port, a liveliness token, a first
forecast — never a fixed sleep; every wait has a deadline and a timeout fails the test. Before a flight
starts, the predictor must have answered a dummy vehicle (250) with a forecast, so that it sees the
flight from its first sample.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import samples

from predictor_service import replay
from predictor_service.alerting import (
    Thresholds,
    Transition,
    VehicleTracker,
    feature_reader,
    forecast_pending,
)
from predictor_service.predictor import Predictor
from predictor_service.threads import configure_torch_threads
from quav_sitl.contracts import schema
from quav_sitl.contracts.params import load_setup

REPO = Path(__file__).resolve().parents[1]
THRESHOLDS = Thresholds(warning_m=0.3, critical_m=1.0, clear_m=0.2)


@pytest.fixture(scope="module")
def model() -> Predictor:
    configure_torch_threads()  # as `quav predictor` runs it
    return Predictor.load_default()


def _telemetry(
    k: int, err: np.ndarray, *, run_id: int = 3, vehicle: int = 1, **fields: Any
) -> schema.Telemetry:
    t_us = 20_000 * k
    values: dict[str, Any] = dict(
        vehicle=vehicle, run_id=run_id, seq=k, t_s=t_us / 1e6, t_us=t_us,
        pos_enu_m=(float(err[0]), float(err[1]), 2.0 + float(err[2])), vel_enu_mps=(0.0, 0.0, 0.0),
        ref_enu_m=(0.0, 0.0, 2.0), err_enu_m=tuple(float(e) for e in err),
        err_norm_m=float(np.linalg.norm(err)), euler_rad=(0.0, 0.0, 0.0),
        euler_cmd_rad=(0.0, -0.01 * k / 50, 0.0), u1_n=17.7, u2_nm=(0.0, 0.0, 0.0), mass_hat_kg=1.8,
        d_hat_f_n=(0.02 * k / 50, 0.0, 0.0), sigma1=(0.0, 0.0, 0.0), sigma2=(0.0, 0.0, 0.0),
        motor_cmd=(0.5, 0.5, 0.5, 0.5), armed=True, mode="AUTO.MISSION", state_source="estimate",
    )  # fmt: skip
    values.update(fields)
    return schema.Telemetry(**values)


# -- the offline replay and the lead time (fast) ----------------------------------------------------------


def test_the_online_service_can_read_every_feature_of_the_default_model(model: Predictor) -> None:
    row = feature_reader(model.features)(_telemetry(5, np.array([0.1, 0.0, 0.0])))
    assert len(row) == len(model.features) and row[0] == pytest.approx(0.1)


def test_replay_is_the_online_tracker_batched(model: Predictor) -> None:
    """The fast path (whole flight, large batches) against the slow reference (the service's tracker,
    one sample and one forecast at a time): the same forecasts and the same alerts."""
    rng = np.random.default_rng(4)
    n = 400
    ramp = np.clip((np.arange(n) - 150) / 150, 0, None) ** 2 * 0.8  # a quiet start, then a runaway
    errs = np.column_stack([ramp + rng.normal(0, 0.01, n), rng.normal(0, 0.01, n), rng.normal(0, 0.01, n)])
    records = [_telemetry(k, errs[k]) for k in range(n)]
    tracker = VehicleTracker(
        lookback=model.lookback, features=model.features, thresholds_for=lambda v: THRESHOLDS, consecutive=3
    )
    slow_t, slow_f, slow_tr = [], [], []
    for record in records:
        tracker.add(record, now_s=0.0)
        for result in forecast_pending(tracker, model):
            slow_t.append(result.t_s)
            slow_f.append(result.err_norm_pred_m)
            if result.transition is not None:
                slow_tr.append((result.t_s, result.transition))
    read = feature_reader(model.features)
    rows = np.array([read(r) for r in records])
    columns = {name: rows[:, i] for i, name in enumerate(model.features)}
    fast = replay.replay(
        columns, np.array([r.t_s for r in records]), model, thresholds=THRESHOLDS, consecutive=3
    )
    np.testing.assert_array_equal(fast.t_s, slow_t)
    # batched float32 arithmetic may differ in the last bit, which can move a 10 µm rounding by one step
    np.testing.assert_allclose(fast.forecasts_m, np.array(slow_f), rtol=0, atol=1.5e-5)
    assert [(t, tr.level) for t, tr in fast.transitions] == [(t, tr.level) for t, tr in slow_tr]
    assert any(tr.level == "critical" for _, tr in slow_tr)


def test_the_fast_forecast_payload_is_the_schema_encoding_value_for_value() -> None:
    from predictor_service.alerting import rounded_forecasts
    from predictor_service.service import forecast_payload

    rng = np.random.default_rng(2)
    for k in range(50):
        values = tuple(
            rounded_forecasts(rng.gamma(1.0, 0.3, (1, 50)) * 10.0 ** rng.integers(-6, 4))[0].tolist()
        )
        t_us = int(rng.integers(0, 2**40))
        fields = dict(vehicle=int(rng.integers(1, 256)), run_id=int(rng.integers(0, 2**31)), t_s=t_us / 1e6,
                      t_us=t_us, dt_s=0.02, horizon_s=50 * 0.02, err_norm_pred_m=values, model="pso-lstm")  # fmt: skip
        fast = forecast_payload(**fields)
        assert json.loads(fast) == json.loads(schema.encode(schema.Forecast(**fields))), k
        assert list(json.loads(fast)) == list(json.loads(schema.encode(schema.Forecast(**fields))))  # order
        assert schema.decode(fast, schema.Forecast) == schema.Forecast(**fields), k
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError):
            forecast_payload(**{**fields, "err_norm_pred_m": (0.1, bad)})


def _tr(level: str) -> Transition:
    return Transition(level, 0.5, 0.3)


def test_lead_time_is_measured_from_the_alert_active_at_the_crossing() -> None:
    t = np.arange(0, 30, 0.02)
    err = np.where(t < 2, 0.35, 0.05) + np.where(t >= 20, (t - 20) * 0.1, 0.0)  # a start-up hump, then a ramp
    crossing = replay.crossing_time_s(t, err, threshold_m=0.3, after_s=10.0)
    assert crossing == pytest.approx(22.52)
    early = [(0.9, _tr("warning")), (2.5, _tr("clear")), (21.0, _tr("warning")), (23.0, _tr("critical"))]
    assert replay.lead_time_s(t, err, early, threshold_m=0.3, after_s=10.0) == pytest.approx(1.52)
    late = [(0.9, _tr("warning")), (2.5, _tr("clear")), (23.0, _tr("warning"))]
    assert replay.lead_time_s(t, err, late, threshold_m=0.3, after_s=10.0) == pytest.approx(-0.48)
    never_cleared = [(0.9, _tr("warning"))]  # the start-up alert is still active at the crossing
    assert replay.lead_time_s(t, err, never_cleared, threshold_m=0.3, after_s=10.0) == pytest.approx(21.62)
    assert replay.lead_time_s(t, err, [], threshold_m=0.3, after_s=10.0) is None
    assert replay.lead_time_s(t, np.minimum(err, 0.2), early, threshold_m=0.3, after_s=10.0) is None
    assert replay.false_alerts(t, err, early, threshold_m=0.3, within_s=2.0) == []
    assert replay.false_alerts(t, err, early, threshold_m=0.3, within_s=1.0) == [21.0]
    assert replay.false_alerts(t, err, [(5.0, _tr("warning"))], threshold_m=0.3, within_s=3.0) == [5.0]


def test_derived_features_are_the_same_in_training_and_online(tmp_path: Path) -> None:
    from predictor_service import data
    from quav_sitl.contracts.recording import CsvRecordingWriter

    rng = np.random.default_rng(1)
    records = [
        _telemetry(k, rng.normal(0, 0.1, 3), euler_cmd_rad=tuple(rng.normal(0, 0.3, 3)),
                   d_hat_f_n=tuple(rng.normal(0, 2, 3)), vel_enu_mps=tuple(rng.normal(0, 1, 3)))
        for k in range(50)
    ]  # fmt: skip
    path = tmp_path / "flight.csv"
    with CsvRecordingWriter(path, schema.columns(schema.Telemetry), metadata={}) as writer:
        for record in records:
            writer.write_row(schema.flatten(record))
    (flight,), _ = data.load_flights([path])
    names = data.FEATURE_SETS["err_tilt"]
    online = np.array([feature_reader(names)(r) for r in records])
    np.testing.assert_array_equal(np.stack([flight.columns[n] for n in names], axis=1), online)
    assert online[3, names.index("tilt_cmd_rad")] == pytest.approx(np.hypot(*records[3].euler_cmd_rad[:2]))


def test_flights_are_cut_after_the_error_first_exceeds_max_target(tmp_path: Path) -> None:
    from predictor_service import data
    from quav_sitl.contracts.recording import CsvRecordingWriter

    columns = schema.columns(schema.Telemetry)
    path = tmp_path / "runaway.csv"
    with CsvRecordingWriter(path, columns, metadata={}) as writer:
        for k in range(200):
            err = np.array([0.05 if k < 100 else 0.05 * 1.1 ** (k - 100), 0.0, 0.0])
            writer.write_row(schema.flatten(_telemetry(k, err)))
    whole, _ = data.load_flights([path])
    cut, _ = data.load_flights([path], max_target=3.0)
    assert len(whole[0]) == 200
    first_above = int(np.argmax(whole[0].columns["err_norm_m"] > 3.0))
    assert len(cut[0]) == first_above + 1 and cut[0].columns["err_norm_m"][-1] > 3.0
    with pytest.raises(ValueError, match=r"^max_target must be > 0, got 0$"):
        data.load_flights([path], max_target=0)


# -- real processes ---------------------------------------------------------------------------------------


_free_port = samples.free_port


def _until(condition: Callable[[], bool], *, timeout_s: float, what: str, poll_s: float = 0.02) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@dataclass
class _Stack:
    """Processes on one router; every one is killed on exit. Logs go to files under ``tmp``."""

    tmp: Path
    endpoint: str = ""
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)

    def spawn(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        with (self.tmp / f"{name}.log").open("wb") as log:
            proc = subprocess.Popen([sys.executable, *args], cwd=REPO, stdout=subprocess.DEVNULL, stderr=log)
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def predictor(self, name: str = "predictor") -> subprocess.Popen[bytes]:
        return self.spawn(
            name, ["-m", "predictor_service", "--zenoh-connect", self.endpoint, "--consecutive", "3"]
        )

    def flight(
        self,
        scenario: str,
        *,
        duration_s: float,
        speed: str,
        record: Path,
        controller_set: tuple[str, ...] = (),
    ) -> None:
        port = _free_port()
        common = ["--scenario", scenario, "--port", str(port), "--zenoh-connect", self.endpoint,
                  "--duration", str(duration_s)]  # fmt: skip
        self.spawn("plant", ["-m", "quav_sitl", *common, "--speed", speed])
        _until(lambda: _port_open(port), timeout_s=30, what="the plant's port")
        sets = [a for kv in controller_set for a in ("--set", kv)]
        self.spawn(
            "controller", ["-m", "firmware_bridge", *common, "--no-gcs", "--record", str(record), *sets]
        )

    def wait_flight(self, *, timeout_s: float) -> None:
        for name in ("plant", "controller"):
            try:
                code = self.procs[name].wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                raise AssertionError(  # noqa: B904 (the timeout is the failure)
                    f"the {name} did not finish within {timeout_s} s:\n{self.log(name)[-2000:]}"
                )
            assert code == 0, self.log(name)[-2000:]


@contextmanager
def _stack(tmp: Path) -> Iterator[_Stack]:
    stack = _Stack(tmp)
    port = _free_port()
    stack.endpoint = f"tcp/127.0.0.1:{port}"
    try:
        stack.spawn("router", ["-m", "quav_sitl.tools.cli", "router", "--zenoh-listen", stack.endpoint])
        _until(lambda: _port_open(port), timeout_s=20, what="the router's port")
        yield stack
    finally:
        for proc in reversed(list(stack.procs.values())):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in stack.procs.values():
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)


class _Watcher:
    """A zenoh client in the test: alerts, forecasts and telemetry of vehicle 1, with arrival order."""

    def __init__(self, session: Any) -> None:
        from quav_sitl.tools import zenoh_io

        self.session = session
        self.lock = threading.Lock()
        self.events: list[tuple[str, dict[str, Any]]] = []  # (kind, payload), in arrival order
        self.dummy_forecast = threading.Event()
        z = session.zenoh
        self.subs = [
            z.declare_subscriber("quav/1/alerts", lambda s: self._add("alert", s)),
            z.declare_subscriber("quav/1/forecast", lambda s: self._add("forecast", s)),
            z.declare_subscriber("quav/1/telemetry", lambda s: self._add("telemetry", s)),
            z.declare_subscriber("quav/250/forecast", lambda s: self.dummy_forecast.set()),
        ]
        self.zenoh_io = zenoh_io

    def _add(self, kind: str, sample: Any) -> None:
        payload = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.events.append((kind, payload))

    def of(self, kind: str) -> list[dict[str, Any]]:
        with self.lock:
            return [p for k, p in self.events if k == kind]

    def wait_predictor_ready(self, predictor: subprocess.Popen[bytes], *, timeout_s: float = 60) -> None:
        """Publish a dummy vehicle 250 until the predictor answers it with a forecast (the whole chain is up)."""
        zio = self.zenoh_io
        self.dummy_forecast.clear()
        pub = zio.declare_publisher(self.session, zio.telemetry_key(250))
        deadline = time.monotonic() + timeout_s
        k = 0
        while not self.dummy_forecast.wait(0.005):
            assert predictor.poll() is None, "the predictor exited"
            if time.monotonic() > deadline:
                raise AssertionError(f"the predictor did not forecast within {timeout_s} s")
            pub.put(schema.encode(_telemetry(k, np.array([0.02, 0.0, 0.0]), vehicle=250, run_id=1)))
            k += 1
        pub.undeclare()

    def alive(self, key: str) -> bool:
        return bool(self.zenoh_io.alive_keys(self.session, key, timeout_s=0.2))

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


@contextmanager
def _watcher(endpoint: str) -> Iterator[_Watcher]:
    from quav_sitl.tools import zenoh_io

    with zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session:
        assert session.wait_open(timeout_s=20), "the test's zenoh session did not open"
        watcher = _Watcher(session)
        try:
            yield watcher
        finally:
            watcher.close()


def _recorded(path: Path) -> tuple[np.ndarray, np.ndarray]:
    from quav_sitl.contracts.recording import read_csv_recording

    rec = read_csv_recording(path)
    return np.asarray(rec.data["t_s"]), np.asarray(rec.data["err_norm_m"])


def _transitions(alerts: list[dict[str, Any]]) -> list[tuple[float, Transition]]:
    return [(a["t_s"], Transition(a["level"], a["peak_pred_m"], a["threshold_m"])) for a in alerts]


RAMP_START_S = float(load_setup("alert-ramp").scenario.disturbance.force_n.start_s)


@pytest.mark.slow
def test_the_warning_arrives_before_the_error_crosses_the_threshold_on_alert_ramp(tmp_path: Path) -> None:
    record = tmp_path / "telemetry.csv"
    with _stack(tmp_path) as stack, _watcher(stack.endpoint) as watch:
        predictor = stack.predictor()
        watch.wait_predictor_ready(predictor)
        stack.flight("alert-ramp", duration_s=34.0, speed="max", record=record)
        stack.wait_flight(timeout_s=60)
        _until(
            lambda: any(f["t_s"] >= 33.9 for f in watch.of("forecast")),
            timeout_s=10,
            what="the last forecast",
        )
        events = list(watch.events)
    t, err = _recorded(record)
    alerts = [p for k, p in events if k == "alert"]
    crossing = replay.crossing_time_s(t, err, threshold_m=0.3, after_s=RAMP_START_S)
    assert crossing is not None and RAMP_START_S + 10 < crossing < 34.0, crossing
    lead = replay.lead_time_s(t, err, _transitions(alerts), threshold_m=0.3, after_s=RAMP_START_S)
    assert lead is not None and lead >= 1.0, (lead, crossing, alerts)  # the target
    # the alert active at the crossing was raised on the ramp, not left over from the start-up transient
    raised = [a for a in alerts if a["level"] != "clear" and a["t_s"] <= crossing]
    assert raised and raised[-1]["t_s"] >= RAMP_START_S, alerts
    # and it reached the subscriber before the first telemetry sample above 0.3 m did (wall-clock order)
    order = [(k, p) for k, p in events if k in ("alert", "telemetry")]
    first_above = next(i for i, (k, p) in enumerate(order) if k == "telemetry" and p["t_s"] >= RAMP_START_S
                       and p["err_norm_m"] > 0.3)  # fmt: skip
    assert any(k == "alert" and p["t_s"] == raised[-1]["t_s"] for k, p in order[:first_above])
    assert any(a["level"] == "critical" for a in alerts)


@pytest.mark.slow
def test_no_alert_over_60_s_of_hover_with_realistic_noise(tmp_path: Path) -> None:
    """``hover`` with the take-off mass configured (as an operator does; as shipped the controller
    starts from 3.5 kg for the 1.8 kg vehicle and the error really exceeds 0.3 m for a second)."""
    record = tmp_path / "telemetry.csv"
    with _stack(tmp_path) as stack, _watcher(stack.endpoint) as watch:
        predictor = stack.predictor()
        watch.wait_predictor_ready(predictor)
        stack.flight("hover", duration_s=60.0, speed="max", record=record,
                     controller_set=("gains.smc.mass_hat_initial_kg=1.8",))  # fmt: skip
        stack.wait_flight(timeout_s=90)
        _until(
            lambda: any(f["t_s"] >= 59.9 for f in watch.of("forecast")),
            timeout_s=10,
            what="the last forecast",
        )
        forecasts, alerts = watch.of("forecast"), watch.of("alert")
    t, err = _recorded(record)
    # the predictor served the flight: at --speed max (about 5x real time here) a pass that finds several
    # new samples of a vehicle forecasts the newest; with two CPU hogs beside it 2,744 of 3,000 samples
    # were forecast (none are missed at 1x, or in the load benchmark: benchmarks/alerts.py)
    assert t[-1] >= 59.9 and len(forecasts) > 0.8 * len(t)
    assert alerts == []
    assert float(np.max([max(f["err_norm_pred_m"]) for f in forecasts])) < THRESHOLDS.warning_m
    assert float(err[t > 0.5].max()) < THRESHOLDS.warning_m  # a quiet flight: no alert was due either


@pytest.mark.slow
def test_forecasts_and_alerts_resume_after_the_predictor_is_killed_mid_flight(tmp_path: Path) -> None:
    record = tmp_path / "telemetry.csv"
    with _stack(tmp_path) as stack, _watcher(stack.endpoint) as watch:
        first = stack.predictor("predictor-1")
        watch.wait_predictor_ready(first)
        stack.flight("alert-ramp", duration_s=34.0, speed="4", record=record)
        _until(lambda: any(f["t_s"] >= 3.0 for f in watch.of("forecast")), timeout_s=30, what="forecasts")
        _until(lambda: watch.alive("quav/1/alive/predictor"), timeout_s=10, what="the predictor's token")
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10)
        killed_at = max(f["t_s"] for f in watch.of("forecast"))
        _until(lambda: not watch.alive("quav/1/alive/predictor"), timeout_s=10, what="the token to go")
        second = stack.predictor("predictor-2")
        _until(lambda: watch.alive("quav/1/alive/predictor"), timeout_s=60, what="the new predictor's token")
        assert second.poll() is None
        stack.wait_flight(timeout_s=60)
        _until(
            lambda: any(f["t_s"] >= 33.9 for f in watch.of("forecast")),
            timeout_s=10,
            what="the last forecast",
        )
        forecasts, alerts = watch.of("forecast"), watch.of("alert")
    t, err = _recorded(record)
    crossing = replay.crossing_time_s(t, err, threshold_m=0.3, after_s=RAMP_START_S)
    assert crossing is not None and killed_at < RAMP_START_S
    resumed = [f for f in forecasts if f["t_s"] > killed_at]
    resumed_from = min(f["t_s"] for f in resumed)
    assert resumed_from < crossing - 5.0, (killed_at, resumed_from, crossing)  # well before the runaway
    assert len(resumed) >= 0.95 * 50 * (33.9 - resumed_from)  # and without gaps since
    assert {f["run_id"] for f in resumed} == {f["run_id"] for f in forecasts}  # the same vehicle and run
    lead = replay.lead_time_s(t, err, _transitions(alerts), threshold_m=0.3, after_s=RAMP_START_S)
    assert lead is not None and lead >= 1.0, (lead, crossing, alerts)  # the target
