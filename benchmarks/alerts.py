"""Benchmark: the online predictor (issue 8) with real processes on loopback; prints one JSON object.

    python benchmarks/alerts.py [--model DIR] [--latency-s 40] [--load-vehicles 100]
                                [--lockstep-duration 20] [--skip latency,load,lead,steps,lockstep]

Every phase starts its own `quav router` on a free loopback port (``--zenoh-listen tcp/127.0.0.1:PORT``)
and connects everything to it explicitly (multicast scouting stays off: `quav_sitl.tools.zenoh_io`), and
waits for readiness (a bound port, a liveliness token, a first message), never a fixed sleep.

- ``latency``: a predictor (``python -m predictor_service``) and this process, which publishes one
  synthetic vehicle (1) at 50 Hz: ``low`` samples (0.03 m) with bursts of ``high`` ones (1.5 m), so that
  alerts are raised and cleared over and over. Each alert carries the ``t_us`` of the sample that raised
  it; ``sample_to_alert_ms_*`` is the wall time from publishing that sample to receiving the alert on
  ``quav/1/alerts`` (both clocks are this process's ``perf_counter``). ``sample_to_forecast_ms_*`` is the
  same for every forecast on ``quav/1/forecast``.
- ``load``: the same while a load process (``--role load``) publishes ``--load-vehicles`` more vehicles
  (2, 3, …) at 50 Hz each, staggered over the 20 ms period, with hover-like noise.
  ``forecast_vehicles_per_s`` is the predictor's own count of vehicle-forecasts per second while the
  load is on: its periodic ``stats:`` log lines whose interval lies inside the measurement window
  (``..._whole_run`` divides its exit line's total by the time from its first to its last pass, the
  one-vehicle warm-up included); ``offered_samples_per_s`` is what the load offered, so the two show
  whether the predictor kept up.
- ``lead``: router, plant (``python -m quav_sitl --scenario alert-ramp --speed max``), controller
  (``python -m firmware_bridge --no-gcs --record``) and predictor. ``alert_lead_time_s`` =
  (first sim time at or after the ramp's start at which the controller's recorded ``err_norm_m`` exceeds
  the warning threshold) − (sim time of the alert active then, as received on ``quav/1/alerts``)
  (`predictor_service.replay.lead_time_s`); positive = early. The start-up transient (the mass estimate
  converging from the configured 3.5 kg to the vehicle's 1.8 kg) is reported apart, as
  ``lead_startup_alerts``. ``lead_offline_*`` replays the recorded flight through the same model offline
  (`predictor_service.replay`), as a check that no sample was lost on the way.
- ``steps``: ``sitl-time-varying`` (unannounced payload drops) flown in process, as shipped and in 9
  randomised variants, its alerts replayed offline: per mass step, the peak error, the crossing of
  the warning threshold and the lead (+) or lag (-) of the warning, at 0.3 m and at 0.2 m (`_steps`).
- ``lockstep``: plant and controller on ``sitl-time-varying`` at ``--speed max`` for
  ``--lockstep-duration`` sim seconds, telemetry on zenoh; once alone (``lockstep_without_predictor``)
  and once with a predictor serving that vehicle plus 10 simulated ones at 50 Hz
  (``lockstep_with_predictor``). The plant runs under ``--role plant``, which times every tick (the wall
  time between two integrated ticks, i.e. the whole lockstep round trip) and prints ticks/s and the
  tick-time percentiles.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RATE_HZ = 50.0
DT_US = 20_000
LOW_M, HIGH_M = 0.03, 1.5
PROBE = 1  # the probe vehicle's id


# ------------------------------------------------------------------------------------- processes


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_port(port: int, deadline: float) -> None:
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.02)
    raise SystemExit(f"nothing listens on port {port}")


def _spawn(args: list[str], *, log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as err:
        return subprocess.Popen([sys.executable, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=err)


def _stop(proc: subprocess.Popen[bytes], *, timeout_s: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)


@contextlib.contextmanager
def _router(tmp: Path) -> Iterator[str]:
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = _spawn(
        ["-m", "quav_sitl.tools.cli", "router", "--zenoh-listen", endpoint], log=tmp / f"router-{port}.log"
    )
    try:
        _wait_port(port, time.monotonic() + 20)
        yield endpoint
    finally:
        _stop(proc)


def _predictor(
    endpoint: str, model: str | None, *, log: Path, extra: tuple[str, ...] = ()
) -> subprocess.Popen[bytes]:
    args = ["-m", "predictor_service", "--zenoh-connect", endpoint, "--consecutive", "3", *extra]
    if model:
        args += ["--model", model]
    return _spawn(args, log=log)


def _load(endpoint: str, *, first: int, vehicles: int, seconds: float, log: Path) -> subprocess.Popen[bytes]:
    me = str(Path(__file__).resolve())
    return _spawn(
        [me, "--role", "load", "--endpoint", endpoint, "--first-vehicle", str(first),
         "--load-vehicles", str(vehicles), "--max-s", str(seconds)],
        log=log,
    )  # fmt: skip


_STOPPED_RE = re.compile(
    r"(\d+) forecasts in (\d+) passes over ([0-9.]+) s; malformed samples (\{.*?\}); "
    r"subscriber dropped (\d+); publish dropped (\d+)"
)


def _predictor_summary(log: Path) -> dict[str, Any]:
    text = log.read_text(errors="replace")
    match = _STOPPED_RE.search(text)
    if not match:
        raise SystemExit(f"the predictor did not report its forecasts:\n{text[-3000:]}")
    forecasts, passes, span = int(match.group(1)), int(match.group(2)), float(match.group(3))
    return {
        "forecasts": forecasts,
        "passes": passes,
        "span_s": span,
        "vehicles_per_pass": forecasts / passes if passes else 0.0,
        "malformed": match.group(4),
        "subscriber_dropped": int(match.group(5)),
        "publish_dropped": int(match.group(6)),
    }


_STATS_RE = re.compile(
    r"^(\S+ \S+) quav\.predictor INFO stats: (\d+) forecasts in (\d+) passes over ([0-9.]+) s", re.M
)


def _stats_in_window(log: Path, start_wall: float, end_wall: float) -> dict[str, Any]:
    """The predictor's periodic ``stats:`` lines whose whole interval lies in the measurement window:
    forecasts a second while the load was on (the exit line's total also counts the warm-up)."""
    import datetime

    forecasts = passes = 0
    span = 0.0
    for stamp, f, p, s in _STATS_RE.findall(log.read_text(errors="replace")):
        end = datetime.datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").timestamp()
        if end - float(s) >= start_wall and end <= end_wall:
            forecasts, passes, span = forecasts + int(f), passes + int(p), span + float(s)
    return {
        "forecasts": forecasts, "passes": passes, "span_s": round(span, 3),
        "forecasts_per_s": round(forecasts / span, 1) if span else None,
    }  # fmt: skip


# ------------------------------------------------------------------------------------- telemetry


def _sample_dict(vehicle: int, run_id: int) -> dict[str, Any]:
    """A hover-like telemetry payload as a dict (fields as `schema.Telemetry`); mutated per sample."""
    from quav_sitl.contracts import schema

    record = schema.Telemetry(
        vehicle=vehicle, run_id=run_id, seq=0, t_s=0.0, t_us=0, pos_enu_m=(0.0, 0.0, 2.0),
        vel_enu_mps=(0.0, 0.0, 0.0), ref_enu_m=(0.0, 0.0, 2.0), err_enu_m=(0.0, 0.0, 0.0), err_norm_m=0.0,
        euler_rad=(0.0, 0.0, 0.0), euler_cmd_rad=(0.0, 0.0, 0.0), u1_n=17.7, u2_nm=(0.0, 0.0, 0.0),
        mass_hat_kg=1.8, d_hat_f_n=(0.0, 0.0, 0.0), sigma1=(0.0, 0.0, 0.0), sigma2=(0.0, 0.0, 0.0),
        motor_cmd=(0.5, 0.5, 0.5, 0.5), armed=True, mode="AUTO.MISSION", state_source="estimate",
    )  # fmt: skip
    return json.loads(schema.encode(record))


def _fill(d: dict[str, Any], k: int, err_enu: tuple[float, float, float]) -> bytes:
    t_us = DT_US * (k + 1)
    d["seq"], d["t_us"], d["t_s"] = k, t_us, t_us / 1e6
    d["err_enu_m"] = list(err_enu)
    d["err_norm_m"] = math.sqrt(err_enu[0] ** 2 + err_enu[1] ** 2 + err_enu[2] ** 2)
    d["pos_enu_m"] = [err_enu[0], err_enu[1], 2.0 + err_enu[2]]
    return json.dumps(d, separators=(",", ":")).encode()


def _run_load(endpoint: str, first: int, vehicles: int, max_s: float) -> None:
    """``--role load``: ``vehicles`` hover-like vehicles at 50 Hz, in 10 groups staggered over 20 ms."""
    from quav_sitl.tools import zenoh_io
    from quav_sitl.tools.process import stop_on_signals

    rng = np.random.default_rng(first)
    ids = list(range(first, first + vehicles))
    groups = [ids[g::10] for g in range(10)]
    with (
        stop_on_signals() as stop,
        zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session,
    ):
        if not session.wait_open(timeout_s=20):
            raise SystemExit("load: no router")
        pubs = {v: zenoh_io.declare_publisher(session, zenoh_io.telemetry_key(v)) for v in ids}
        dicts = {v: _sample_dict(v, 1000 + v) for v in ids}
        walk = {v: np.zeros(3) for v in ids}
        sent = dropped = late = 0
        start = time.perf_counter()
        k = 0
        while not stop.is_set() and time.perf_counter() - start < max_s:
            for g, group in enumerate(groups):
                due = start + (k + g / 10) / RATE_HZ
                delay = due - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.02:
                    late += 1
                for v in group:
                    walk[v] = 0.97 * walk[v] + rng.normal(0.0, 0.004, 3)
                    ok = pubs[v].put(_fill(dicts[v], k, tuple(walk[v] + rng.normal(0.0, 0.003, 3))))
                    sent += ok
                    dropped += not ok
            k += 1
        wall = time.perf_counter() - start
    print(json.dumps({"sent": sent, "dropped": dropped, "late_groups": late, "wall_s": wall}), flush=True)


class _Probe:
    """Publishes vehicle 1 from this process and receives its forecasts and alerts (one clock)."""

    def __init__(self, session: Any) -> None:
        from quav_sitl.tools import zenoh_io

        self.pub = zenoh_io.declare_publisher(session, zenoh_io.telemetry_key(PROBE))
        self.sent_ns: dict[int, int] = {}
        self.forecast_ms: list[float] = []
        self.alerts: list[tuple[int, str, float]] = []  # (t_us, level, ms)
        self.lock = threading.Lock()
        self.subs = [
            session.zenoh.declare_subscriber(zenoh_io.forecast_key(PROBE), self._on_forecast),
            session.zenoh.declare_subscriber(zenoh_io.alerts_key(PROBE), self._on_alert),
        ]
        self.dict = _sample_dict(PROBE, 7)

    def _latency_ms(self, payload: bytes) -> tuple[dict[str, Any], float | None]:
        now = time.perf_counter_ns()
        obj = json.loads(payload)
        with self.lock:
            sent = self.sent_ns.get(int(obj["t_us"]))
        return obj, None if sent is None else (now - sent) / 1e6

    def _on_forecast(self, sample: Any) -> None:
        _, ms = self._latency_ms(sample.payload.to_bytes())
        if ms is not None:
            self.forecast_ms.append(ms)

    def _on_alert(self, sample: Any) -> None:
        obj, ms = self._latency_ms(sample.payload.to_bytes())
        if ms is not None:
            self.alerts.append((int(obj["t_us"]), str(obj["level"]), ms))

    def publish(self, k: int, err_m: float) -> None:
        payload = _fill(self.dict, k, (err_m, 0.0, 0.0))
        with self.lock:
            self.sent_ns[DT_US * (k + 1)] = time.perf_counter_ns()
        self.pub.put(payload)

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def _lookback(model: str | None) -> int:
    from predictor_service.predictor import default_model_dir

    card = Path(model) if model else default_model_dir()
    return int(json.loads((card / "card.json").read_text())["hyper_parameters"]["lookback"])


def _percentiles(values: list[float], prefix: str) -> dict[str, Any]:
    if not values:
        return {f"{prefix}_n": 0}
    a = np.asarray(values)
    return {
        f"{prefix}_p50": round(float(np.percentile(a, 50)), 3),
        f"{prefix}_p99": round(float(np.percentile(a, 99)), 3),
        f"{prefix}_max": round(float(a.max()), 3),
        f"{prefix}_n": len(values),
    }


def _latency(tmp: Path, model: str | None, *, seconds: float, load_vehicles: int) -> dict[str, Any]:
    from quav_sitl.tools import zenoh_io

    tag = f"load{load_vehicles}"
    with _router(tmp) as endpoint:
        predictor = _predictor(endpoint, model, log=tmp / f"predictor-{tag}.log")
        load = None
        try:
            with zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session:
                if not session.wait_open(timeout_s=20):
                    raise SystemExit("no router")
                probe = _Probe(session)
                k = 0
                start = time.perf_counter()

                def tick(err: float) -> None:
                    nonlocal k
                    delay = start + k / RATE_HZ - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                    probe.publish(k, err)
                    k += 1

                deadline = time.monotonic() + 60
                while not probe.forecast_ms:  # readiness: the whole chain answers
                    if time.monotonic() > deadline or predictor.poll() is not None:
                        raise SystemExit("the predictor did not forecast within 60 s")
                    tick(LOW_M)
                if load_vehicles:
                    load = _load(endpoint, first=PROBE + 1, vehicles=load_vehicles, seconds=seconds + 30,
                                 log=tmp / f"load-{tag}.log")  # fmt: skip
                    alive = zenoh_io.alive_key(PROBE + load_vehicles, "predictor")
                    deadline = time.monotonic() + 60
                    while not zenoh_io.alive_keys(session, alive, timeout_s=0.2):
                        if time.monotonic() > deadline or load.poll() is not None:
                            raise SystemExit("the predictor did not serve the load within 60 s")
                        tick(LOW_M)
                probe.forecast_ms.clear()
                probe.alerts.clear()
                lookback = _lookback(model)
                # low long enough for the window to flush the burst and the clear to be confirmed
                from predictor_service.service import PredictorConfig

                cycle = [HIGH_M] * 6 + [LOW_M] * (lookback + PredictorConfig().clear_consecutive + 20)
                measure_from = time.perf_counter()
                window_wall = [time.time(), 0.0]
                while time.perf_counter() - measure_from < seconds:
                    for err in cycle:
                        tick(err)
                window_wall[1] = time.time()
                tail = time.monotonic() + 1.0
                while time.monotonic() < tail:
                    tick(LOW_M)
                probe.close()
        finally:
            if load is not None:
                _stop(load)
            _stop(predictor)
    summary = _predictor_summary(tmp / f"predictor-{tag}.log")
    summary["in_window"] = _stats_in_window(tmp / f"predictor-{tag}.log", *window_wall)
    alerts_ms = [ms for _, level, ms in probe.alerts if level != "clear"]
    out: dict[str, Any] = {
        **_percentiles(alerts_ms, "raise_ms"),
        **_percentiles([ms for *_, ms in probe.alerts], "alert_ms"),
        **_percentiles(probe.forecast_ms, "forecast_ms"),
        "predictor": summary,
    }
    if load is not None:
        assert load.stdout is not None
        load_report = json.loads(load.stdout.read().decode().strip().splitlines()[-1])
        out["load"] = load_report
        out["offered_samples_per_s"] = round(load_report["sent"] / load_report["wall_s"] + RATE_HZ, 1)
    return out


# ------------------------------------------------------------------------------------- lead time


def _lead(tmp: Path, model: str | None, *, thresholds: Any) -> dict[str, Any]:
    from predictor_service import replay
    from predictor_service.alerting import Transition
    from quav_sitl.contracts.params import load_setup
    from quav_sitl.contracts.recording import read_csv_recording
    from quav_sitl.tools import zenoh_io

    scenario = "alert-ramp"
    setup = load_setup(scenario)
    ramp_start_s = float(setup.scenario.disturbance.force_n.start_s)
    duration = setup.scenario.duration_s
    record = tmp / "lead-telemetry.csv"
    alerts: list[dict[str, Any]] = []
    with _router(tmp) as endpoint:
        predictor = _predictor(endpoint, model, log=tmp / "predictor-lead.log")
        procs = [predictor]
        try:
            with zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session:
                if not session.wait_open(timeout_s=20):
                    raise SystemExit("no router")
                got_forecast = threading.Event()
                subs = [
                    session.zenoh.declare_subscriber(
                        zenoh_io.alerts_key(PROBE), lambda s: alerts.append(json.loads(s.payload.to_bytes()))
                    ),
                    session.zenoh.declare_subscriber("quav/250/forecast", lambda s: got_forecast.set()),
                ]
                # readiness: a dummy vehicle (250) gets a forecast back through the router
                dummy = zenoh_io.declare_publisher(session, zenoh_io.telemetry_key(250))
                d = _sample_dict(250, 1)
                deadline = time.monotonic() + 60
                k = 0
                while not got_forecast.wait(0.005):
                    if time.monotonic() > deadline:
                        raise SystemExit("the predictor did not forecast within 60 s")
                    dummy.put(_fill(d, k, (LOW_M, 0.0, 0.0)))
                    k += 1
                dummy.undeclare()
                port = _free_port()
                common = ["--scenario", scenario, "--port", str(port), "--zenoh-connect", endpoint]
                plant = _spawn(["-m", "quav_sitl", *common, "--speed", "max"], log=tmp / "plant-lead.log")
                procs.append(plant)
                _wait_port(port, time.monotonic() + 30)
                wall0 = time.monotonic()
                ctrl = _spawn(
                    ["-m", "firmware_bridge", *common, "--no-gcs", "--record", str(record),
                     "--duration", str(duration)],
                    log=tmp / "controller-lead.log",
                )  # fmt: skip
                procs.append(ctrl)
                plant.wait(timeout=600)
                ctrl.wait(timeout=60)
                flight_wall_s = time.monotonic() - wall0
                end = time.monotonic() + 2.0  # the last alerts in flight
                while time.monotonic() < end:
                    time.sleep(0.05)
                for sub in subs:
                    sub.undeclare()
        finally:
            for proc in procs:
                _stop(proc)
    rec = read_csv_recording(record)
    t, err = np.asarray(rec.data["t_s"]), np.asarray(rec.data["err_norm_m"])
    alerts.sort(key=lambda a: a["t_us"])
    transitions = [(a["t_s"], Transition(a["level"], a["peak_pred_m"], a["threshold_m"])) for a in alerts]
    crossing = replay.crossing_time_s(t, err, threshold_m=thresholds.warning_m, after_s=ramp_start_s)
    lead = replay.lead_time_s(t, err, transitions, threshold_m=thresholds.warning_m, after_s=ramp_start_s)
    from predictor_service.predictor import Predictor

    predictor_model = Predictor.load(model) if model else Predictor.load_default()
    from predictor_service.data import derive_features

    numeric = {c: np.asarray(v) for c, v in rec.data.items()}
    columns = derive_features({c: v.astype(np.float64) for c, v in numeric.items() if v.dtype.kind in "fiub"})
    from predictor_service.service import PredictorConfig

    clear_after = PredictorConfig().clear_consecutive
    offline = replay.replay(
        columns, t, predictor_model, thresholds=thresholds, consecutive=3, clear_consecutive=clear_after
    )
    offline_lead = replay.lead_time_s(t, err, offline.transitions, threshold_m=thresholds.warning_m,
                                      after_s=ramp_start_s)  # fmt: skip
    return {
        "alert_lead_time_s": None if lead is None else round(lead, 3),
        "lead_error_crossing_t_s": crossing,
        "lead_alerts": [(round(a["t_s"], 2), a["level"]) for a in alerts if a["t_s"] >= ramp_start_s],
        "lead_startup_alerts": [(round(a["t_s"], 2), a["level"]) for a in alerts if a["t_s"] < ramp_start_s],
        "lead_startup_error_max_m": round(float(err[t < ramp_start_s].max()), 3),
        "lead_offline_lead_time_s": None if offline_lead is None else round(offline_lead, 3),
        "lead_offline_alerts": [(round(x, 2), tr.level) for x, tr in offline.transitions],
        "lead_telemetry_samples": len(t),
        "lead_flight_wall_s": round(flight_wall_s, 1),
    }


# ------------------------------------------------------------------------------------- mass steps


def _steps(tmp: Path, model: str | None, *, thresholds: Any, runs: int = 10) -> dict[str, Any]:
    """``sitl-time-varying`` (unannounced payload drops): per mass step, the lead (+) or lag (-) of the
    warning relative to the error's crossing, at the shipped warning threshold and at 0.2 m.

    The flights are in process (`quav dataset`: the loopback link, the same flight as SITL bit for
    bit), the alerts offline (`predictor_service.replay`, held to the service's own path by
    tests/test_alerts_e2e.py): variant 0 as shipped plus ``runs - 1`` randomised variants (seed 21).
    A step cannot be foreseen, so this is a figure, not a target.
    """
    from predictor_service import replay
    from predictor_service.alerting import Thresholds
    from predictor_service.data import derive_features
    from predictor_service.predictor import Predictor
    from predictor_service.service import PredictorConfig
    from quav_sitl.contracts.recording import read_csv_recording

    data = tmp / "steps.csv"
    subprocess.run(
        [sys.executable, "-m", "quav_sitl.tools.cli", "dataset", "--scenario", "sitl-time-varying", "--runs",
         str(runs), "--seed", "21", "--out", str(data), "--force", "--no-progress"],
        check=True, capture_output=True,
    )  # fmt: skip
    rec = read_csv_recording(data)
    cols = {c: np.asarray(v) for c, v in rec.data.items()}
    predictor_model = Predictor.load(model) if model else Predictor.load_default()
    clear_after = PredictorConfig().clear_consecutive
    levels = {"shipped": thresholds, "warning_0.2m": Thresholds(warning_m=0.2, clear_m=0.15)}
    out: dict[str, Any] = {"flights": 0, "steps": 0}
    for name, th in levels.items():
        rows = []
        for run in np.unique(cols["run_id"]):
            sel = cols["run_id"] == run
            flight = {c: v[sel].astype(np.float64) for c, v in cols.items() if v.dtype.kind in "fiub"}
            t, err, mass = flight["t_s"], flight["err_norm_m"], flight["true_mass_kg"]
            res = replay.replay(derive_features(flight), t, predictor_model, thresholds=th, consecutive=3,
                                clear_consecutive=clear_after)  # fmt: skip
            raised = [x for x, tr in res.transitions if tr.level != "clear"]
            for k in np.flatnonzero(np.diff(mass) != 0) + 1:
                step = float(t[k])
                window = (t >= step) & (t < step + 5.0)
                peak = float(err[window].max())
                crossing = replay.crossing_time_s(t[window], err[window], threshold_m=th.warning_m)
                near = [x for x in raised if step - 2.0 <= x < step + 5.0]
                rows.append({
                    "run": int(run), "step_t_s": round(step, 2),
                    "mass_kg": [round(float(mass[k - 1]), 2), round(float(mass[k]), 2)],
                    "peak_err_m": round(peak, 3), "crossing_t_s": crossing,
                    "alerts_t_s": [round(x, 2) for x in near],
                    "lead_s": None if crossing is None or not near else round(crossing - near[0], 2),
                })  # fmt: skip
            out["flights"] = len(np.unique(cols["run_id"]))
        out["steps"] = len(rows)
        crossed = [r for r in rows if r["crossing_t_s"] is not None]
        out[name] = {
            "warning_m": th.warning_m,
            "steps_crossing": len(crossed),
            "crossings_warned": sum(r["lead_s"] is not None for r in crossed),
            "leads_s": [r["lead_s"] for r in crossed],
            "alerts_without_crossing": sum(bool(r["alerts_t_s"]) for r in rows if r["crossing_t_s"] is None),
            "per_step": rows,
        }
    return out


# ------------------------------------------------------------------------------------- lockstep


def _run_plant(args: list[str]) -> None:
    """``--role plant``: `quav plant` with every integrated tick timed; prints the figures as JSON."""
    from quav_sitl.lockstep import core
    from quav_sitl.tools.cli import main as quav

    stamps: list[int] = []
    original = core.SimulatorCore._on_actuators

    def timed(self: Any, msg: Any) -> bytes:
        before = self.answered
        out = original(self, msg)
        if self.answered != before:
            stamps.append(time.perf_counter_ns())
        return out

    core.SimulatorCore._on_actuators = timed  # type: ignore[method-assign]
    code = quav(["plant", *args])
    ticks_ms = np.diff(np.asarray(stamps, dtype=np.int64)) / 1e6
    wall = (stamps[-1] - stamps[0]) / 1e9 if len(stamps) > 1 else math.nan
    print(json.dumps({
        "exit_code": code,
        "ticks": len(stamps),
        "ticks_per_s": round((len(stamps) - 1) / wall, 1),
        "tick_ms_p50": round(float(np.percentile(ticks_ms, 50)), 4),
        "tick_ms_p99": round(float(np.percentile(ticks_ms, 99)), 4),
        "tick_ms_max": round(float(ticks_ms.max()), 3),
    }), flush=True)  # fmt: skip


def _lockstep(tmp: Path, model: str | None, *, duration: float, with_predictor: bool) -> dict[str, Any]:
    from quav_sitl.tools import zenoh_io

    tag = "with" if with_predictor else "without"
    with _router(tmp) as endpoint:
        procs: list[subprocess.Popen[bytes]] = []
        try:
            if with_predictor:
                predictor = _predictor(endpoint, model, log=tmp / f"predictor-lockstep-{tag}.log")
                procs.append(predictor)
                load = _load(
                    endpoint, first=2, vehicles=10, seconds=600, log=tmp / f"load-lockstep-{tag}.log"
                )
                procs.append(load)
                with zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session:
                    deadline = time.monotonic() + 60
                    while not zenoh_io.alive_keys(
                        session, zenoh_io.alive_key(11, "predictor"), timeout_s=0.2
                    ):
                        if time.monotonic() > deadline or predictor.poll() is not None:
                            raise SystemExit("the predictor did not serve the 10 simulated vehicles in 60 s")
                        time.sleep(0.05)
            port = _free_port()
            common = ["--port", str(port), "--zenoh-connect", endpoint, "--duration", str(duration)]
            me = str(Path(__file__).resolve())
            plant = _spawn([me, "--role", "plant", "--", *common, "--speed", "max"],
                           log=tmp / f"plant-lockstep-{tag}.log")  # fmt: skip
            procs.append(plant)
            _wait_port(port, time.monotonic() + 30)
            ctrl = _spawn(
                ["-m", "firmware_bridge", *common, "--no-gcs"], log=tmp / f"controller-lockstep-{tag}.log"
            )
            procs.append(ctrl)
            out, _ = plant.communicate(timeout=900)
            ctrl.wait(timeout=60)
        finally:
            for proc in reversed(procs):
                _stop(proc)
    result = json.loads(out.decode().strip().splitlines()[-1])
    if with_predictor:
        result["predictor"] = _predictor_summary(tmp / f"predictor-lockstep-{tag}.log")
    return result


# ------------------------------------------------------------------------------------- main


def main(*, model: str | None, latency_s: float, load_vehicles: int, lockstep_duration: float,
         skip: set[str], keep: str | None) -> dict[str, Any]:  # fmt: skip
    from predictor_service.alerting import Thresholds
    from predictor_service.threads import configure_torch_threads

    configure_torch_threads()  # the in-process replays, as `quav predictor` runs its model
    thresholds = Thresholds()
    result: dict[str, Any] = {
        "model": model or "default",
        "load_average_start": [round(x, 2) for x in os.getloadavg()],
    }
    with tempfile.TemporaryDirectory() as scratch:
        tmp = Path(keep) if keep else Path(scratch)
        tmp.mkdir(parents=True, exist_ok=True)
        if "latency" not in skip:
            one = _latency(tmp, model, seconds=latency_s, load_vehicles=0)
            result["sample_to_alert_ms_p99_1vehicle"] = one.get("alert_ms_p99")
            result["latency_1vehicle"] = one
        if "load" not in skip:
            many = _latency(tmp, model, seconds=latency_s, load_vehicles=load_vehicles)
            result[f"sample_to_alert_ms_p99_{load_vehicles}vehicles"] = many.get("alert_ms_p99")
            summary = many["predictor"]
            # while the load is on (the predictor's periodic stats inside the measurement window); the
            # whole run's figure (warm-up with one vehicle included) beside it
            result["forecast_vehicles_per_s"] = summary["in_window"]["forecasts_per_s"]
            result["forecast_vehicles_per_s_whole_run"] = round(summary["forecasts"] / summary["span_s"], 1)
            result[f"latency_{load_vehicles}vehicles"] = many
        if "lead" not in skip:
            lead = _lead(tmp, model, thresholds=thresholds)
            result["alert_lead_time_s"] = lead.pop("alert_lead_time_s")
            result["lead"] = lead
        if "steps" not in skip:
            result["mass_steps"] = _steps(tmp, model, thresholds=thresholds)
        if "lockstep" not in skip:
            result["lockstep_without_predictor"] = _lockstep(
                tmp, model, duration=lockstep_duration, with_predictor=False
            )
            result["lockstep_with_predictor"] = _lockstep(
                tmp, model, duration=lockstep_duration, with_predictor=True
            )
    import torch

    result["machine"] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
    }
    result["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", metavar="DIR", default=None, help="model artifact (the packaged default)")
    parser.add_argument(
        "--latency-s", type=float, default=40.0, help="wall seconds of alert cycles per phase (40)"
    )
    parser.add_argument(
        "--load-vehicles", type=int, default=100, help="simulated vehicles of the load phase (100)"
    )
    parser.add_argument(
        "--lockstep-duration", type=float, default=20.0, help="sim seconds per lockstep run (20)"
    )
    parser.add_argument(
        "--skip", default="", help="comma-separated phases to skip: latency,load,lead,steps,lockstep"
    )
    parser.add_argument(
        "--keep", metavar="DIR", default=None, help="keep the process logs and recording in DIR"
    )
    parser.add_argument("--role", choices=("load", "plant"), help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--first-vehicle", type=int, default=2, help=argparse.SUPPRESS)
    parser.add_argument("--max-s", type=float, default=60.0, help=argparse.SUPPRESS)
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    ns = parser.parse_args()
    if ns.role == "load":
        _run_load(ns.endpoint, ns.first_vehicle, ns.load_vehicles, ns.max_s)
    elif ns.role == "plant":
        _run_plant([a for a in ns.rest if a != "--"])
    else:
        print(json.dumps(main(
            model=ns.model, latency_s=ns.latency_s, load_vehicles=ns.load_vehicles,
            lockstep_duration=ns.lockstep_duration, skip={s for s in ns.skip.split(",") if s}, keep=ns.keep,
        )))  # fmt: skip
