"""The predictor service: its pure logic (windows, hysteresis, batching) and, end to end, real processes.

The end-to-end test starts a router, `python -m predictor_service.service` and
`python -m quav_sitl.tools.alerts` on a free loopback port, publishes a ramp of synthetic telemetry from
the test and reads the alerts `quav alerts` prints. Waits are conditions with deadlines, never sleeps.
"""

from __future__ import annotations

import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import samples

from predictor_service import alerting, service
from predictor_service.alerting import AlertLevel, AlertState, PushResult, Thresholds, VehicleTracker
from quav_sitl.contracts import schema
from quav_sitl.contracts.config import ConfigError, from_mapping
from quav_sitl.tools import cli

REPO = Path(__file__).resolve().parents[1]
FEATURES = ("err_norm_m", "err_enu_m_0", "err_enu_m_1", "err_enu_m_2")


def telemetry(vehicle: int = 1, run_id: int = 7, k: int = 0, err_m: float = 0.05, **fields: object):
    t_us = 20_000 * k
    values: dict[str, object] = dict(
        vehicle=vehicle, run_id=run_id, seq=k, t_s=t_us / 1e6, t_us=t_us,
        pos_enu_m=(err_m, 0.0, 1.0), vel_enu_mps=(0.0, 0.0, 0.0), ref_enu_m=(0.0, 0.0, 1.0),
        err_enu_m=(err_m, 0.0, 0.0), err_norm_m=err_m, euler_rad=(0.0, 0.0, 0.0),
        euler_cmd_rad=(0.0, 0.0, 0.0), u1_n=9.81, u2_nm=(0.0, 0.0, 0.0), mass_hat_kg=1.0,
        d_hat_f_n=None, sigma1=None, sigma2=None, motor_cmd=(0.5, 0.5, 0.5, 0.5), armed=True,
        mode="offboard", state_source="estimate",
    )  # fmt: skip
    values.update(fields)
    return schema.Telemetry(**values)  # type: ignore[arg-type]


# -- hysteresis ------------------------------------------------------------------------------------------


def _levels(state: AlertState, peaks: list[float]) -> list[str | None]:
    return [None if (tr := state.update(p)) is None else tr.level for p in peaks]


def test_warning_is_raised_only_after_n_consecutive_forecasts_above_it() -> None:
    state = AlertState(Thresholds(), consecutive=3)
    assert _levels(state, [0.4, 0.4, 0.1, 0.4, 0.4]) == [None] * 5  # the dip restarts the count
    assert _levels(state, [0.4]) == ["warning"]
    assert state.level is AlertLevel.WARNING


def test_alerts_are_not_repeated_while_the_level_holds() -> None:
    state = AlertState(Thresholds(), consecutive=2)
    assert _levels(state, [0.5] * 10) == [None, "warning"] + [None] * 8
    assert _levels(state, [1.5] * 10) == [None, "critical"] + [None] * 8
    assert _levels(state, [0.5] * 5) == [None] * 5  # back between the thresholds: still critical


def test_critical_can_be_reached_straight_from_ok_and_carries_its_threshold() -> None:
    state = AlertState(Thresholds(warning_m=0.3, critical_m=1.0, clear_m=0.2), consecutive=3)
    transitions = [state.update(2.0) for _ in range(3)]
    assert transitions[:2] == [None, None]
    assert transitions[2] == alerting.Transition("critical", 2.0, 1.0)


def test_clear_needs_the_peak_below_the_lower_threshold() -> None:
    state = AlertState(Thresholds(warning_m=0.3, critical_m=1.0, clear_m=0.2), consecutive=1)
    assert _levels(state, [0.35, 0.25, 0.21, 0.2]) == ["warning", None, None, None]
    tr = state.update(0.19)
    assert tr == alerting.Transition("clear", 0.19, 0.2)
    assert state.level is AlertLevel.OK
    assert _levels(state, [0.1, 0.1]) == [None, None]  # no second clear
    assert _levels(state, [0.35]) == ["warning"]  # and it can be raised again


def test_thresholds_are_validated_with_exact_messages() -> None:
    with pytest.raises(ValueError) as info:
        Thresholds(warning_m=0.3, critical_m=1.0, clear_m=0.3)
    assert str(info.value) == "thresholds must satisfy clear_m < warning_m <= critical_m, got 0.3, 0.3, 1.0"
    with pytest.raises(ValueError, match=r"^critical_m must be > 0, got -1.0$"):
        Thresholds(critical_m=-1.0)


# -- windows ---------------------------------------------------------------------------------------------


def test_feature_reader_flattens_vector_names() -> None:
    read = alerting.feature_reader(FEATURES)
    assert read(telemetry(err_m=0.5)) == [0.5, 0.5, 0.0, 0.0]
    with pytest.raises(ValueError, match="feature 'nope_0' is not a telemetry field"):
        alerting.feature_reader(["nope_0"])
    with pytest.raises(schema.SchemaError, match="feature 'sigma1_0' is not available"):
        alerting.feature_reader(["sigma1_0"])(telemetry())


def test_window_keeps_the_last_lookback_rows_in_order() -> None:
    window = alerting.VehicleWindow(3, 1)
    for k in range(5):
        assert window.push(7, 20_000 * k, 0.02 * k, [float(k)]) is PushResult.ADDED
        assert window.full == (k >= 2)
    np.testing.assert_array_equal(window.array()[:, 0], [2.0, 3.0, 4.0])


def test_window_resets_on_a_new_run_and_on_time_going_backwards() -> None:
    window = alerting.VehicleWindow(3, 1)
    for k in range(3):
        window.push(7, 20_000 * k, 0.02 * k, [float(k)])
    assert window.push(8, 0, 0.0, [10.0]) is PushResult.RESET  # a new run_id
    np.testing.assert_array_equal(window.array()[:, 0], [10.0])
    window.push(8, 20_000, 0.02, [11.0])
    assert window.push(8, 20_000, 0.02, [99.0]) is PushResult.DUPLICATE
    assert window.push(8, 0, 0.0, [12.0]) is PushResult.RESET  # time went backwards
    np.testing.assert_array_equal(window.array()[:, 0], [12.0])
    assert not window.full


def test_window_resets_when_the_telemetry_seq_restarts_with_its_controller() -> None:
    """A controller restarted mid-flight rejoins the same run at a later time, but with a fresh state
    estimate and its seq back near 0: its error series does not continue the old one's."""
    window = alerting.VehicleWindow(3, 1)
    for k in range(4):
        assert window.push(7, 20_000 * k, 0.02 * k, [float(k)], seq=1000 + 5 * k) is PushResult.ADDED
    assert window.push(7, 20_000 * 9, 0.18, [0.5], seq=12) is PushResult.RESET
    np.testing.assert_array_equal(window.array()[:, 0], [0.5])
    assert window.push(7, 20_000 * 10, 0.2, [0.6], seq=17) is PushResult.ADDED


class _FakeModel:
    """Forecasts the last err_norm_m for the whole horizon; records each batch it is given."""

    lookback = 4
    features = FEATURES
    horizon = 5
    dt_s = 0.02

    def __init__(self) -> None:
        self.batches: list[tuple[int, ...]] = []

    def forecast(self, windows: np.ndarray) -> np.ndarray:
        self.batches.append(windows.shape)
        return np.repeat(windows[:, -1, :1], self.horizon, axis=1).astype(np.float64)


def _tracker(**kwargs: object) -> VehicleTracker:
    model = _FakeModel()
    return VehicleTracker(
        lookback=model.lookback, features=FEATURES, thresholds_for=lambda v: Thresholds(), **kwargs
    )  # type: ignore[arg-type]


def test_every_vehicle_with_a_new_sample_is_forecast_in_one_batch() -> None:
    tracker, model = _tracker(consecutive=1), _FakeModel()
    for k in range(4):
        for v in (1, 2, 3):
            tracker.add(telemetry(vehicle=v, k=k), now_s=0.0)
    tracker.add(telemetry(vehicle=4, k=0), now_s=0.0)  # window not full yet: not forecast
    results = alerting.forecast_pending(tracker, model)
    assert model.batches == [(3, 4, 4)]
    assert [r.vehicle for r in results] == [1, 2, 3]
    assert results[0].t_us == 60_000 and results[0].err_norm_pred_m == pytest.approx((0.05,) * 5)
    assert alerting.forecast_pending(tracker, model) == []  # nothing new: no forecast
    tracker.add(telemetry(vehicle=2, k=4, err_m=0.5), now_s=0.0)
    (result,) = alerting.forecast_pending(tracker, model)
    assert model.batches[-1] == (1, 4, 4)
    assert result.vehicle == 2 and result.transition == alerting.Transition("warning", 0.5, 0.3)


def test_tracker_serves_only_its_vehicles_and_drops_silent_ones() -> None:
    tracker = _tracker(vehicles=frozenset({1, 5}))
    assert tracker.add(telemetry(vehicle=2), now_s=0.0) is None
    tracker.add(telemetry(vehicle=1), now_s=0.0)
    tracker.add(telemetry(vehicle=5), now_s=4.0)
    assert tracker.served == [1, 5]
    assert tracker.expire(now_s=6.0, timeout_s=5.0) == [1]
    assert tracker.served == [5]


def test_a_new_run_resets_the_alert_state_silently() -> None:
    tracker, model = _tracker(consecutive=1), _FakeModel()
    for k in range(4):
        tracker.add(telemetry(k=k, err_m=0.5), now_s=0.0)
    (first,) = alerting.forecast_pending(tracker, model)
    assert first.transition is not None and first.transition.level == "warning"
    for k in range(4):
        assert tracker.add(telemetry(run_id=8, k=k, err_m=0.5), now_s=0.0) is (
            PushResult.RESET if k == 0 else PushResult.ADDED
        )
    (again,) = alerting.forecast_pending(tracker, model)
    assert again.run_id == 8 and again.transition is not None and again.transition.level == "warning"


# -- config ----------------------------------------------------------------------------------------------


def test_config_defaults_and_per_vehicle_thresholds() -> None:
    config = from_mapping(
        service.PredictorConfig,
        {"vehicles": [1, 2], "vehicle_thresholds": {"2": {"warning_m": 0.5}}},
        source="test.toml",
    )
    assert config.thresholds_for(1) == Thresholds(0.3, 1.0, 0.2)
    assert config.thresholds_for(2) == Thresholds(0.5, 1.0, 0.2)
    assert (config.consecutive, config.vehicle_timeout_s) == (3, 5.0)


def test_config_rejects_bad_thresholds_with_the_key() -> None:
    with pytest.raises(ConfigError) as info:
        from_mapping(
            service.PredictorConfig, {"vehicle_thresholds": {"2": {"clear_m": 0.4}}}, source="t.toml"
        )
    assert str(info.value) == (
        "t.toml: key 'vehicle_thresholds.2': thresholds must satisfy clear_m < warning_m <= critical_m, "
        "got 0.4, 0.3, 1.0"
    )
    with pytest.raises(
        ConfigError, match=r"key 'vehicle_thresholds\.x': the key must be a vehicle id 1\.\.255"
    ):
        from_mapping(service.PredictorConfig, {"vehicle_thresholds": {"x": {}}}, source="t.toml")
    with pytest.raises(ConfigError) as info:
        from_mapping(service.PredictorConfig, {"backlog_samples": -1}, source="t.toml")
    assert str(info.value) == "t.toml: key 'backlog_samples': must be 0..1000, got -1"


# -- the service loop against a fake session: malformed samples ------------------------------------------


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Sample:
    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr = key
        self.payload = _Payload(data)


def test_malformed_samples_are_counted_once_logged_per_kind_and_skipped(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    good = [_Sample("quav/1/telemetry", schema.encode(telemetry(k=k, err_m=0.5))) for k in range(4)]
    bad = [
        _Sample("quav/1/telemetry", b"{not json"),
        _Sample("quav/1/telemetry", b"{not json either"),
        _Sample("quav/1/telemetry", b'{"schema": "quav.telemetry/1"}'),
        _Sample("quav/2/telemetry", schema.encode(telemetry(vehicle=1, k=9))),  # wrong key
    ]
    batches = [bad[:2] + good[:2], bad[2:] + good[2:]]
    stop = threading.Event()
    published: list[tuple[str, bytes]] = []

    class _Sub:
        def __init__(self) -> None:
            self.pending: list[_Sample] = []

        def recv(self, *, timeout_s: float) -> _Sample | None:
            if not self.pending:
                if not batches:
                    stop.set()
                    return None
                self.pending = list(batches.pop(0))
            return self.pending.pop(0)

        def drain(self) -> list[_Sample]:
            out, self.pending = self.pending, []
            return out

        def undeclare(self) -> None:
            pass

    class _Pub:
        def __init__(self, key: str) -> None:
            self.key = key

        def put(self, payload: bytes) -> bool:
            published.append((self.key, payload))
            return True

        def undeclare(self) -> None:
            pass

    from quav_sitl.tools import zenoh_io

    monkeypatch.setattr(zenoh_io, "declare_subscriber_channels", lambda session, keys: _Sub())
    monkeypatch.setattr(zenoh_io, "declare_publisher", lambda session, key, express=False: _Pub(key))
    monkeypatch.setattr(zenoh_io, "declare_liveliness_token", lambda session, key: _Pub(key))
    model = _FakeModel()
    model.card = {"name": "fake"}  # type: ignore[attr-defined]
    config = service.PredictorConfig(consecutive=1)
    with caplog.at_level("INFO", logger="quav.predictor"):
        assert service.serve(config, stop=stop, session=None, model=model) == 0
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 3  # payload is not valid JSON / missing field / wrong key: once each
    assert (
        "malformed samples {'payload is not valid JSON': 2, \"quav.telemetry/1: missing field 'vehicle'\": 1, "
        '"payload vehicle differs from the key\'s": 1}' in caplog.records[-1].getMessage()
    )
    forecasts = [schema.decode(p, schema.Forecast) for k, p in published if k == "quav/1/forecast"]
    alerts = [schema.decode(p, schema.Alert) for k, p in published if k == "quav/1/alerts"]
    assert (
        len(forecasts) == 1 and forecasts[0].model == "fake" and forecasts[0].horizon_s == pytest.approx(0.1)
    )
    assert [(a.level, a.threshold_m, a.t_us) for a in alerts] == [("warning", 0.3, 60_000)]


# -- end to end: router, predictor and `quav alerts` as processes ----------------------------------------


_free_port = samples.free_port


def _wait_port(port: int, deadline: float) -> None:
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise AssertionError(f"nothing listens on {port}")


def _spawn(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _lines(proc: subprocess.Popen[str]) -> queue.Queue[str]:
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return lines


@pytest.mark.slow
def test_predictor_raises_warning_then_critical_on_a_ramp_end_to_end() -> None:
    from quav_sitl.tools import zenoh_io

    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs: list[subprocess.Popen[str]] = []
    try:
        procs.append(_spawn(["-m", "quav_sitl.tools.cli", "router", "--zenoh-listen", endpoint]))
        _wait_port(port, time.monotonic() + 20)
        predictor = _spawn([
            "-m", "predictor_service.service", "--zenoh-connect", endpoint,
            "--warning", "0.3", "--critical", "1.0", "--clear", "0.2", "--consecutive", "3",
        ])  # fmt: skip
        procs.append(predictor)
        alerts = _spawn(
            ["-m", "quav_sitl.tools.alerts", "--zenoh-connect", endpoint, "--vehicle", "1", "--forecasts"]
        )
        procs.append(alerts)
        lines = _lines(alerts)
        received: list[dict[str, object]] = []

        def take(until: float) -> None:
            while True:
                try:
                    received.append(json.loads(lines.get(timeout=max(0.0, until - time.monotonic()))))
                except queue.Empty:
                    return
                if time.monotonic() >= until:
                    return

        with zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session:
            pub = zenoh_io.declare_publisher(session, zenoh_io.telemetry_key(1))
            k = 0
            start = time.monotonic()
            # flat 0.05 m until `quav alerts` prints a forecast: the whole chain is up
            deadline = start + 30
            while not any(m.get("schema") == "quav.forecast/1" for m in received):
                assert time.monotonic() < deadline, "no forecast printed within 30 s"
                pub.put(schema.encode(telemetry(run_id=3, k=k, err_m=0.05)))
                k += 1
                take(start + k * 0.02)
            ramp_from = k
            for i in range(400):  # 0.05 m to 1.5 m over 6 s at 50 Hz, then 2 s at 1.5 m
                err = min(1.5, 0.05 + 1.45 * i / 300)
                pub.put(schema.encode(telemetry(run_id=3, k=ramp_from + i, err_m=err)))
                take(start + (ramp_from + i + 1) * 0.02)
            take(time.monotonic() + 0.5)
        for proc in (predictor, alerts):
            proc.send_signal(signal.SIGINT)
        _, err = predictor.communicate(timeout=10)
        assert predictor.returncode == 0, err
        assert alerts.wait(timeout=10) == 0, alerts.stderr.read() if alerts.stderr else ""
        levels = [
            (m["level"], m["threshold_m"], m["vehicle"]) for m in received if m["schema"] == "quav.alert/1"
        ]
        assert levels == [("warning", 0.3, 1), ("critical", 1.0, 1)]
        forecasts = [m for m in received if m["schema"] == "quav.forecast/1"]
        assert len(forecasts) > 200 and forecasts[-1]["model"] == "pso-lstm"
        assert all(m["vehicle"] == 1 and m["run_id"] == 3 for m in forecasts)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)


# -- the command lines -----------------------------------------------------------------------------------


def test_predictor_command_line_builds_its_config() -> None:
    from quav_sitl.tools.options import build_config

    args = cli.subcommand_parser("predictor").parse_args(
        [
            "--vehicles",
            "1,2,5",
            "--warning",
            "0.4",
            "--consecutive",
            "5",
            "--backlog",
            "3",
            "--set",
            "vehicle_thresholds.2.critical_m=2",
        ]
    )
    config = build_config(service.PredictorConfig, args)
    assert config.vehicles == (1, 2, 5) and config.warning_m == 0.4 and config.consecutive == 5
    assert config.backlog_samples == 3 and service.PredictorConfig().backlog_samples == 10
    assert config.thresholds_for(2) == Thresholds(0.4, 2.0, 0.2)
    with pytest.raises(SystemExit):
        cli.subcommand_parser("predictor").parse_args(["--vehicles", "1,x"])


def test_alerts_command_line_and_line_format() -> None:
    from quav_sitl.tools import alerts
    from quav_sitl.tools.options import build_config

    config = build_config(
        alerts.AlertsConfig, cli.subcommand_parser("alerts").parse_args(["--vehicle", "3", "--forecasts"])
    )
    assert config.keys() == ["quav/3/alerts", "quav/3/forecast"]
    assert alerts.AlertsConfig().keys() == ["quav/*/alerts"]
    assert alerts.format_line(b'{ "schema": "quav.alert/1",\n "level": "warning" }') == (
        '{"schema":"quav.alert/1","level":"warning"}'
    )
    with pytest.raises(ValueError, match="payload is not a JSON object but list"):
        alerts.format_line(b"[1]")
    with pytest.raises(ValueError):
        alerts.format_line(b"{not json")


def test_forecasts_are_never_negative_the_target_is_a_norm() -> None:
    """A window of a vehicle settling to zero error made the shipped model's linear head dip below 0."""
    import torch

    from predictor_service.predictor import Predictor

    predictor = Predictor.load_default()
    windows = np.zeros((2, predictor.lookback, len(predictor.features)))
    windows[1, :, 0] = np.linspace(0.05, 0.0, predictor.lookback)
    with torch.inference_mode():
        raw = predictor.net(torch.from_numpy(windows.astype(np.float32))).numpy()
    assert raw.min() < 0.0  # what the network alone gives here
    forecast = predictor.forecast(windows)
    assert forecast.min() == 0.0 and np.array_equal(forecast[raw > 0], raw[raw > 0].astype(np.float64))
