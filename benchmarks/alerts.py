"""Benchmark: the online predictor (issue 8) with real processes on loopback; prints one JSON object.

    python benchmarks/alerts.py [--model DIR] [--latency-s 40] [--load-vehicles 100]
                                [--fleet-window-s 10] [--fleet-max 1000] [--fleet-budget-s 150]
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
- ``load`` (also ``fleet``): fleets of simulated vehicles, each through a fresh predictor: 100, 200 and
  ``--load-vehicles``, then the ceiling search, 100 vehicles further each time while the last fleet
  lost nothing (up to ``--fleet-max`` vehicles and ``--fleet-budget-s`` wall seconds). A publisher
  process (``--role fleet-load``) sends vehicles 1..N at 50 Hz in 10 groups staggered over the period;
  one in ten are probes that raise and clear alerts over and over (bursts of 1.5 m, each probe at its
  own phase), the others hover with noise. Vehicle ids stop at 255 (MAVLink system ids), so a fleet
  of N > 255 is 255 vehicles at 50 x N / 255 Hz: the same forecasts a second (the predictor forecasts
  every sample, whatever its rate). It waits until the predictor subscribes and serves every vehicle,
  then 2 s, then measures ``--fleet-window-s`` (10 s) of samples. A subscriber process
  (``--role fleet-count``) receives every forecast and alert. Both stamp with ``time.monotonic_ns``
  (CLOCK_MONOTONIC: one clock for every process), so ``sample_to_alert_ms_*`` (``alert_ms`` every
  level change, ``raise_ms`` the raises) and ``forecast_ms_*`` run from publishing a sample to
  receiving what it caused. Counts over the window: ``offered`` (samples the publisher sent),
  ``received`` (distinct forecasts the subscriber got for them), ``dropped`` = offered − received;
  over the whole run (``whole_run``): offered (samples that complete a window), ``served`` (the
  predictor's own count, its exit line), received, and where the difference went
  (``lost_before_predictor``: never reached it; ``not_forecast``: its subscriber queue or backlog;
  ``lost_after_predictor``). ``fleet_ceiling_vehicles`` is the largest fleet that lost nothing, with
  every smaller one; ``forecast_vehicles_per_s`` the forecasts received a second at that fleet
  (``..._whole_run``: the predictor's count over its first to last pass there), and
  ``sample_to_alert_ms_p99_{N}vehicles`` the p99 at N vehicles.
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


_SKIPPED_RE = re.compile(r"samples skipped behind a backlog (\d+)")


def _predictor_summary(log: Path) -> dict[str, Any]:
    text = log.read_text(errors="replace")
    match = _STOPPED_RE.search(text)
    if not match:
        raise SystemExit(f"the predictor did not report its forecasts:\n{text[-3000:]}")
    forecasts, passes, span = int(match.group(1)), int(match.group(2)), float(match.group(3))
    skipped = _SKIPPED_RE.search(text)
    return {
        "skipped_behind_backlog": int(skipped.group(1)) if skipped else 0,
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


# ------------------------------------------------------------------------------------- fleet

MAX_VEHICLE = 255  # vehicle ids are MAVLink system ids 1..255 (docs/design.md §6)
_FORECAST_T_US = re.compile(rb'"t_us":(\d+)')


def _fleet_rate_hz(vehicles: int) -> tuple[int, float]:
    """(vehicles published, their rate): a fleet beyond 255 is 255 vehicles at 50 Hz x fleet / 255, the
    same forecasts a second (the predictor forecasts every new sample, whatever its rate)."""
    if vehicles <= MAX_VEHICLE:
        return vehicles, RATE_HZ
    return MAX_VEHICLE, RATE_HZ * vehicles / MAX_VEHICLE


def _probe_cycle(lookback: int, clear_consecutive: int) -> list[float]:
    """A probe vehicle's error, one value per sample: a burst that raises an alert, then low long enough
    for the window to flush the burst and the clear to be confirmed."""
    return [HIGH_M] * 6 + [LOW_M] * (lookback + clear_consecutive + 20)


def _run_fleet_load(
    endpoint: str, *, vehicles: int, rate_hz: float, probes: int, lookback: int, clear_consecutive: int,
    warmup_s: float, window_s: float, out: Path,
) -> None:  # fmt: skip
    """``--role fleet-load``: vehicles 1..``vehicles`` at ``rate_hz`` each, in 10 groups staggered over a
    period; vehicles 1..``probes`` raise and clear alerts over and over (`_probe_cycle`, each at its own
    phase), the others hover with noise. It waits until the predictor subscribes (zenoh's matching
    status), publishes until the predictor serves every vehicle (its liveliness tokens) and
    ``warmup_s`` more, then measures ``window_s``: the samples k0 <= k < k1. Prints its counts as JSON
    and writes every send time of the window (``time.monotonic_ns``, one clock for all processes) to
    ``out``."""
    import orjson
    import zenoh

    from quav_sitl.tools import zenoh_io
    from quav_sitl.tools.process import stop_on_signals

    rng = np.random.default_rng(vehicles)
    ids = list(range(1, vehicles + 1))
    groups = [ids[g::10] for g in range(10)]
    cycle = _probe_cycle(lookback, clear_consecutive)
    with (
        stop_on_signals() as stop,
        zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session,
    ):
        if not session.wait_open(timeout_s=20):
            raise SystemExit("fleet-load: no router")
        z = session.zenoh
        pubs = {
            v: z.declare_publisher(zenoh_io.telemetry_key(v), congestion_control=zenoh.CongestionControl.DROP)
            for v in ids
        }
        deadline = time.monotonic() + 60
        while not all(p.matching_status.matching for p in pubs.values()):  # the predictor subscribed
            if stop.is_set() or time.monotonic() > deadline:
                raise SystemExit("fleet-load: the predictor did not subscribe within 60 s")
            time.sleep(0.01)
        served = threading.Event()

        def watch() -> None:  # liveliness queries off the publishing thread
            while not stop.is_set() and time.monotonic() < deadline + 60:
                if len(zenoh_io.alive_keys(session, "quav/*/alive/predictor", timeout_s=0.5)) >= vehicles:
                    served.set()
                    return
                time.sleep(0.1)

        threading.Thread(target=watch, daemon=True).start()
        dicts = {v: _sample_dict(v, 1000 + v) for v in ids}
        walk = np.zeros((vehicles, 3))
        phase = {v: (v * 17) % len(cycle) for v in ids[:probes]}
        k0 = k1 = None
        sent_ns: np.ndarray | None = None
        sent = failed = late = sent_window = 0
        start = time.perf_counter()
        k = 0
        while not stop.is_set() and (k1 is None or k < k1):
            if k0 is None and served.is_set():
                k0 = k + math.ceil(warmup_s * rate_hz)
                k1 = k0 + round(window_s * rate_hz)
                sent_ns = np.zeros((vehicles, k1 - k0), dtype=np.int64)
            if k0 is None and time.monotonic() > deadline + 60:
                raise SystemExit("fleet-load: the predictor did not serve every vehicle within 120 s")
            walk = 0.97 * walk + rng.normal(0.0, 0.004, walk.shape)
            noisy = (walk + rng.normal(0.0, 0.003, walk.shape)).tolist()
            t_us = DT_US * (k + 1)  # sample time: 50 Hz whatever the wall rate
            in_window = k0 is not None and k0 <= k < k1  # type: ignore[operator]
            for g, group in enumerate(groups):
                delay = start + (k + g / 10) / rate_hz - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.02:
                    late += 1
                for v in group:
                    d = dicts[v]
                    err = (cycle[(k + phase[v]) % len(cycle)], 0.0, 0.0) if v in phase else noisy[v - 1]
                    d["seq"], d["t_us"], d["t_s"] = k, t_us, t_us / 1e6
                    d["err_enu_m"] = err = list(err)
                    d["err_norm_m"] = math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
                    d["pos_enu_m"] = [err[0], err[1], 2.0 + err[2]]
                    payload = orjson.dumps(d)
                    now_ns = time.monotonic_ns()
                    try:
                        pubs[v].put(payload)
                    except zenoh.ZError:
                        failed += 1
                        continue
                    sent += 1
                    if in_window:
                        sent_ns[v - 1, k - k0] = now_ns  # type: ignore[index,operator]
                        sent_window += 1
            k += 1
        wall = time.perf_counter() - start
        for p in pubs.values():
            p.undeclare()
    if sent_ns is None:
        raise SystemExit("fleet-load: stopped before the measurement window")
    np.save(out, sent_ns)
    print(json.dumps({
        "vehicles": vehicles, "rate_hz": rate_hz, "probes": probes, "k0": k0, "k1": k1, "samples": k,
        "sent": sent, "failed": failed, "sent_window": sent_window, "late_groups": late, "wall_s": wall,
    }), flush=True)  # fmt: skip


def _run_fleet_count(endpoint: str, out: Path) -> None:
    """``--role fleet-count``: receives every forecast and alert until SIGINT, stamping each with
    ``time.monotonic_ns``; then writes them to ``out`` (.npz). Forecasts wait in a native zenoh FIFO
    (no Python on zenoh's receiving thread, which therefore never waits for this process's GIL and never
    backs up into the router) and are stamped when a reader thread takes them, so ``forecast_ms`` may
    include this process's own delay; alerts (rare, the latency that matters) are stamped in zenoh's
    callback, on arrival."""
    import array

    import orjson
    import zenoh

    from quav_sitl.tools import zenoh_io
    from quav_sitl.tools.process import stop_on_signals

    forecasts = array.array("q")  # vehicle, t_us, arrival, flattened
    alerts: list[tuple[int, int, int, int]] = []  # vehicle, t_us, raise (1) or clear (0), arrival
    vehicle_of: dict[str, int] = {}

    def read_forecasts(sub: Any) -> None:
        try:
            for sample in sub:  # until the subscriber is undeclared
                now = time.monotonic_ns()
                key = str(sample.key_expr)
                vehicle = vehicle_of.get(key)
                if vehicle is None:
                    vehicle = vehicle_of[key] = zenoh_io.vehicle_from_key(key) or 0
                match = _FORECAST_T_US.search(sample.payload.to_bytes())
                forecasts.extend((vehicle, int(match.group(1)) if match else -1, now))
        except zenoh.ZError:
            pass

    def on_alert(sample: Any) -> None:
        now = time.monotonic_ns()
        obj = orjson.loads(sample.payload.to_bytes())
        alerts.append((int(obj["vehicle"]), int(obj["t_us"]), int(obj["level"] != "clear"), now))

    with (
        stop_on_signals() as stop,
        zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as session,
    ):
        if not session.wait_open(timeout_s=20):
            raise SystemExit("fleet-count: no router")
        fsub = session.zenoh.declare_subscriber("quav/*/forecast", zenoh.handlers.FifoChannel(1 << 18))
        reader = threading.Thread(target=read_forecasts, args=(fsub,), daemon=True)
        reader.start()
        asub = session.zenoh.declare_subscriber("quav/*/alerts", on_alert)
        print("ready", flush=True)
        stop.wait()
        asub.undeclare()
        fsub.undeclare()
        reader.join(timeout=5.0)
    np.savez(
        out,
        forecasts=np.asarray(forecasts, dtype=np.int64).reshape(-1, 3),
        alerts=np.asarray(alerts, dtype=np.int64).reshape(-1, 4),
    )


def _fleet_size(
    tmp: Path, endpoint: str, model: str | None, *, fleet: int, window_s: float, warmup_s: float
) -> dict[str, Any]:
    """One fleet size through a fresh predictor: offered (publisher), served (predictor), received
    (subscriber), dropped, and the sample-to-alert and sample-to-forecast latencies."""
    from predictor_service.service import PredictorConfig

    vehicles, rate_hz = _fleet_rate_hz(fleet)
    probes = max(1, vehicles // 10)
    lookback = _lookback(model)
    tag = f"fleet{fleet}"
    me = str(Path(__file__).resolve())
    procs: list[subprocess.Popen[bytes]] = []
    load_avg_start = [round(x, 2) for x in os.getloadavg()]
    try:
        recv = str(tmp / f"{tag}-recv.npz")
        counter = _spawn(
            [me, "--role", "fleet-count", "--endpoint", endpoint, "--out", recv], log=tmp / f"count-{tag}.log"
        )
        procs.append(counter)
        assert counter.stdout is not None
        if counter.stdout.readline().strip() != b"ready":
            raise SystemExit(f"the forecast counter did not start:\n{(tmp / f'count-{tag}.log').read_text()}")
        predictor = _predictor(endpoint, model, log=tmp / f"predictor-{tag}.log")
        procs.append(predictor)
        load = _spawn(
            [me, "--role", "fleet-load", "--endpoint", endpoint, "--load-vehicles", str(vehicles),
             "--rate-hz", str(rate_hz), "--probes", str(probes), "--lookback", str(lookback),
             "--clear-consecutive", str(PredictorConfig().clear_consecutive), "--warmup-s", str(warmup_s),
             "--window-s", str(window_s), "--out", str(tmp / f"{tag}-sent.npy")],
            log=tmp / f"load-{tag}.log",
        )  # fmt: skip
        procs.append(load)
        out, _ = load.communicate(timeout=warmup_s + window_s + 240)
        if load.returncode != 0:
            raise SystemExit(f"the fleet load failed:\n{(tmp / f'load-{tag}.log').read_text()[-3000:]}")
        deadline = time.monotonic() + 1.0  # forecasts still in flight; any later one counts as dropped
        while time.monotonic() < deadline:
            time.sleep(0.05)
        _stop(counter)
        _stop(predictor)
    finally:
        for proc in reversed(procs):
            _stop(proc)
    report = json.loads(out.decode().strip().splitlines()[-1])
    sent_ns = np.load(tmp / f"{tag}-sent.npy")
    received = np.load(tmp / f"{tag}-recv.npz")
    k0, k1 = int(report["k0"]), int(report["k1"])
    t_lo, t_hi = DT_US * (k0 + 1), DT_US * k1  # the window's samples, k0 <= k < k1
    f = received["forecasts"]
    f = f[(f[:, 0] >= 1) & (f[:, 0] <= vehicles)]
    in_window = f[(f[:, 1] >= t_lo) & (f[:, 1] <= t_hi)]
    # one forecast per (vehicle, sample): a repeat would be a bug, not a forecast served twice
    keys = np.unique(in_window[:, 0] * (1 << 40) + in_window[:, 1])
    k_of = in_window[:, 1] // DT_US - 1 - k0
    sent_at = sent_ns[in_window[:, 0] - 1, k_of]
    forecast_ms = ((in_window[:, 2] - sent_at) / 1e6)[sent_at > 0]
    a = received["alerts"]
    a = a[(a[:, 0] >= 1) & (a[:, 0] <= vehicles) & (a[:, 1] >= t_lo) & (a[:, 1] <= t_hi)]
    a_sent = sent_ns[a[:, 0] - 1, a[:, 1] // DT_US - 1 - k0]
    alert_ms = ((a[:, 3] - a_sent) / 1e6)[a_sent > 0]
    raise_ms = ((a[:, 3] - a_sent) / 1e6)[(a_sent > 0) & (a[:, 2] == 1)]
    summary = _predictor_summary(tmp / f"predictor-{tag}.log")
    offered = int(report["sent_window"])
    received_n = len(keys)
    offered_total = report["sent"] - vehicles * (lookback - 1)  # every sample that completes a window
    result: dict[str, Any] = {
        "fleet": fleet, "vehicles": vehicles, "rate_hz": round(rate_hz, 3), "probe_vehicles": probes,
        "window_s": window_s,
        "offered": offered, "received": received_n, "dropped": offered - received_n,
        "repeated": len(in_window) - received_n,
        "offered_per_s": round(offered / window_s, 1),
        "forecast_vehicles_per_s": round(received_n / window_s, 1),
        **_percentiles(alert_ms.tolist(), "alert_ms"),
        **_percentiles(raise_ms.tolist(), "raise_ms"),
        **_percentiles(forecast_ms.tolist(), "forecast_ms"),
        "whole_run": {
            "offered": offered_total, "served": summary["forecasts"],
            "received": len(f), "dropped": offered_total - len(f),
            # where: samples that never reached the predictor (zenoh drops on the way), samples it
            # could not forecast, forecasts that never reached the subscriber
            "lost_before_predictor": offered_total - summary["forecasts"] - summary["subscriber_dropped"]
            - (summary["skipped_behind_backlog"] or 0),
            "not_forecast": summary["subscriber_dropped"] + (summary["skipped_behind_backlog"] or 0),
            "lost_after_predictor": summary["forecasts"] - len(f),
            "served_per_s": round(summary["forecasts"] / summary["span_s"], 1) if summary["span_s"] else None,
        },
        "predictor": summary,
        "load": {k: report[k] for k in ("sent", "failed", "late_groups", "wall_s")},
        "load_average_start": load_avg_start,
        "load_average_end": [round(x, 2) for x in os.getloadavg()],
    }  # fmt: skip
    return result


def _fleet(
    tmp: Path, model: str | None, *, sizes: list[int], ceiling_max: int, step: int, window_s: float,
    warmup_s: float, budget_s: float,
) -> dict[str, Any]:  # fmt: skip
    """The fleet sizes asked for, then the ceiling: sizes ``step`` apart above the largest, while the
    last was served with none dropped (up to ``ceiling_max`` vehicles and ``budget_s`` wall seconds)."""
    runs: dict[int, dict[str, Any]] = {}
    started = time.monotonic()
    with _router(tmp) as endpoint:
        for fleet in sizes:
            runs[fleet] = _fleet_size(tmp, endpoint, model, fleet=fleet, window_s=window_s, warmup_s=warmup_s)
        fleet = max(sizes)
        while (
            runs[fleet]["dropped"] == 0
            and fleet + step <= ceiling_max
            and time.monotonic() - started < budget_s
        ):
            fleet += step
            runs[fleet] = _fleet_size(tmp, endpoint, model, fleet=fleet, window_s=window_s, warmup_s=warmup_s)
    clean = [n for n, r in sorted(runs.items()) if r["dropped"] == 0]
    ceiling = None
    for n in sorted(runs):  # the largest size such that it and every smaller one lost nothing
        if runs[n]["dropped"] != 0:
            break
        ceiling = n
    return {"runs": runs, "ceiling": ceiling, "clean": clean, "searched_to": max(runs)}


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
         skip: set[str], keep: str | None, fleet_window_s: float = 10.0, fleet_max: int = 1000,
         fleet_budget_s: float = 150.0) -> dict[str, Any]:  # fmt: skip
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
        if not {"load", "fleet"} & skip:
            sizes = sorted({load_vehicles, 100, 200})
            fleet = _fleet(
                tmp, model, sizes=sizes, ceiling_max=fleet_max, step=100, window_s=fleet_window_s,
                warmup_s=2.0, budget_s=fleet_budget_s,
            )  # fmt: skip
            runs = fleet["runs"]
            for n in sizes:
                result[f"sample_to_alert_ms_p99_{n}vehicles"] = runs[n].get("alert_ms_p99")
            ceiling = fleet["ceiling"]
            at = runs[ceiling] if ceiling is not None else None
            # served with none dropped: the subscriber's count over the window, at the ceiling
            result["forecast_vehicles_per_s"] = at["forecast_vehicles_per_s"] if at else None
            result["forecast_vehicles_per_s_whole_run"] = at["whole_run"]["served_per_s"] if at else None
            result["fleet_ceiling_vehicles"] = ceiling
            result["fleet_searched_to_vehicles"] = fleet["searched_to"]
            result["fleet"] = [
                {k: r[k] for k in ("fleet", "rate_hz", "offered", "received", "dropped", "alert_ms_p99",
                                   "forecast_ms_p99", "forecast_vehicles_per_s") if k in r}
                for _, r in sorted(runs.items())
            ]  # fmt: skip
            for n, r in sorted(runs.items()):
                result[f"latency_{n}vehicles"] = r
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
        "--fleet-window-s", type=float, default=10.0, help="wall seconds measured per fleet size (10)"
    )
    parser.add_argument(
        "--fleet-max", type=int, default=1000, help="the largest fleet the ceiling search tries (1000)"
    )
    parser.add_argument(
        "--fleet-budget-s", type=float, default=150.0,
        help="wall seconds after which the ceiling search tries no larger fleet (150)",
    )  # fmt: skip
    parser.add_argument(
        "--skip", default="",
        help="comma-separated phases to skip: latency,load (also: fleet),lead,steps,lockstep",
    )  # fmt: skip
    parser.add_argument(
        "--keep", metavar="DIR", default=None, help="keep the process logs and recording in DIR"
    )
    parser.add_argument(
        "--role", choices=("load", "plant", "fleet-load", "fleet-count"), help=argparse.SUPPRESS
    )
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--first-vehicle", type=int, default=2, help=argparse.SUPPRESS)
    parser.add_argument("--max-s", type=float, default=60.0, help=argparse.SUPPRESS)
    parser.add_argument("--rate-hz", type=float, default=RATE_HZ, help=argparse.SUPPRESS)
    parser.add_argument("--probes", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--lookback", type=int, default=32, help=argparse.SUPPRESS)
    parser.add_argument("--clear-consecutive", type=int, default=25, help=argparse.SUPPRESS)
    parser.add_argument("--warmup-s", type=float, default=2.0, help=argparse.SUPPRESS)
    parser.add_argument("--window-s", type=float, default=10.0, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    ns = parser.parse_args()
    if ns.role == "load":
        _run_load(ns.endpoint, ns.first_vehicle, ns.load_vehicles, ns.max_s)
    elif ns.role == "plant":
        _run_plant([a for a in ns.rest if a != "--"])
    elif ns.role == "fleet-load":
        _run_fleet_load(
            ns.endpoint, vehicles=ns.load_vehicles, rate_hz=ns.rate_hz, probes=ns.probes,
            lookback=ns.lookback, clear_consecutive=ns.clear_consecutive,
            warmup_s=ns.warmup_s, window_s=ns.window_s, out=ns.out,
        )  # fmt: skip
    elif ns.role == "fleet-count":
        _run_fleet_count(ns.endpoint, ns.out)
    else:
        print(json.dumps(main(
            model=ns.model, latency_s=ns.latency_s, load_vehicles=ns.load_vehicles,
            lockstep_duration=ns.lockstep_duration, skip={s for s in ns.skip.split(",") if s}, keep=ns.keep,
            fleet_window_s=ns.fleet_window_s, fleet_max=ns.fleet_max, fleet_budget_s=ns.fleet_budget_s,
        )))  # fmt: skip
