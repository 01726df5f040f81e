"""Bad zenoh payloads, socket-level, into running consumers: the predictor (`python -m predictor_service`),
`quav alerts` and `quav record`, each a real process behind a real `quav router` on a free loopback port
(multicast scouting off: `zenoh_io.build_config`).

The test publishes, with a blocking publisher (so that nothing is lost on the test's side), junk of every
kind -- random bytes, non-UTF-8, non-JSON, JSON that is not an object, no or another schema, each field
missing, each field of a wrong type, NaN and infinity tokens, a 1 MB payload, a payload for another
vehicle -- interleaved with valid samples, then a flood. It asserts that the process stays up and exits 0
on SIGINT, that the valid samples were still served (a forecast and alerts arrive, lines are printed,
rows are written), that every rejection is counted by kind and each kind logged once, and that what
was served is finite. Waits are conditions with deadlines (a sentinel sample after the junk), never
sleeps. Bugs in files this suite does not own are `xfail(strict=True)` with the fix in the reason.
"""

from __future__ import annotations

import ast
import json
import logging
import math
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import samples
import zenoh

from quav_sitl.contracts import schema
from quav_sitl.contracts.recording import read_csv_recording
from quav_sitl.tools import zenoh_io

REPO = Path(__file__).resolve().parents[1]
# Each test starts processes; those with the predictor (which imports torch) are marked slow. Readiness
# deadlines are generous: on a shared machine under load a process can take tens of seconds to start; a
# missed deadline is still a failure.
pytestmark = pytest.mark.timeout(300)
READY_S = 120.0


# ---------------------------------------------------------------------------------------------------------
# Processes and sessions


_free_port = samples.free_port


_until = samples.wait_until


class Proc:
    """A child process whose stdout and stderr lines are collected as they come."""

    def __init__(self, args: list[str]) -> None:
        env = {k: v for k, v in os.environ.items() if k not in ("RUST_LOG", "ZENOH_CONFIG")}
        env["PYTHONUNBUFFERED"] = "1"
        self.proc = subprocess.Popen(
            [sys.executable, *args], cwd=REPO, env=env, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        self.out: list[str] = []
        self.err: list[str] = []
        self._pumps = [
            threading.Thread(target=self._pump, args=(self.proc.stdout, self.out), daemon=True),
            threading.Thread(target=self._pump, args=(self.proc.stderr, self.err), daemon=True),
        ]
        for pump in self._pumps:
            pump.start()

    @staticmethod
    def _pump(stream: Any, lines: list[str]) -> None:
        for line in stream:
            lines.append(line)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int:
        """SIGINT; the exit code (which must come within 5 s); the output is complete afterwards."""
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
        code = self.proc.wait(timeout=5)
        for pump in self._pumps:
            pump.join(timeout=5)
        return code

    def kill(self) -> None:
        if self.alive():
            self.proc.kill()
        self.proc.wait(timeout=5)

    def stderr(self) -> str:
        return "".join(self.err)


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    """A `quav router` on a free loopback port for the whole module."""
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = Proc(["-m", "quav_sitl.tools.router", "--listen", endpoint])

    def listening() -> bool:
        assert router.alive(), router.stderr()
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    try:
        _until(listening, timeout_s=20, what="the router")
        yield endpoint
    finally:
        router.kill()


@pytest.fixture
def session(endpoint: str) -> Iterator[zenoh.Session]:
    """The test's own zenoh session (client of the router, multicast scouting off)."""
    config = zenoh_io.build_config(zenoh_io.ZenohOptions(connect=(endpoint,)))
    s = zenoh.open(config)
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in started:
        p.kill()


class Collector:
    """Samples received by the test on some key expressions."""

    def __init__(self, session: zenoh.Session, *keys: str) -> None:
        self.records: list[schema.Record] = []  # decoded (so validated: finite) as they arrive
        self.invalid: list[Exception] = []
        self._subs = [session.declare_subscriber(k, self._on) for k in keys]

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            self.records.append(schema.decode(sample.payload.to_bytes()))
        except schema.SchemaError as exc:
            self.invalid.append(exc)

    def decoded(self, cls: type[Any]) -> list[Any]:
        assert not self.invalid, self.invalid[:3]
        return [r for r in list(self.records) if type(r) is cls]


def _publisher(session: zenoh.Session, key: str) -> Any:
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


# ---------------------------------------------------------------------------------------------------------
# Payloads


def telemetry(vehicle: int, run_id: int, k: int, err_m: float = 0.05, **changes: Any) -> dict[str, Any]:
    t_us = 20_000 * k
    obj: dict[str, Any] = {
        "schema": "quav.telemetry/1", "vehicle": vehicle, "run_id": run_id, "seq": k, "t_s": t_us / 1e6,
        "t_us": t_us, "pos_enu_m": [err_m, 0.0, 2.0], "vel_enu_mps": [0.0, 0.0, 0.0],
        "ref_enu_m": [0.0, 0.0, 2.0], "err_enu_m": [err_m, 0.0, 0.0], "err_norm_m": err_m,
        "euler_rad": [0.0, 0.0, 0.0], "euler_cmd_rad": [0.0, 0.0, 0.0], "u1_n": 17.6,
        "u2_nm": [0.0, 0.0, 0.0], "mass_hat_kg": 1.8, "d_hat_f_n": [0.0, 0.0, 0.0], "sigma1": None,
        "sigma2": None, "motor_cmd": [0.5, 0.5, 0.5, 0.5], "armed": True, "mode": "AUTO.MISSION",
        "state_source": "estimate",
    }  # fmt: skip
    obj.update(changes)
    return obj


def truth(vehicle: int, run_id: int, k: int) -> dict[str, Any]:
    t_us = 20_000 * k
    return {
        "schema": "quav.truth/1", "vehicle": vehicle, "run_id": run_id, "t_s": t_us / 1e6, "t_us": t_us,
        "pos_enu_m": [0.01, 0.0, 2.0], "vel_enu_mps": [0.0, 0.0, 0.0], "euler_rad": [0.0, 0.0, 0.0],
        "mass_kg": 1.8, "d_f_n": [0.0, 0.0, 0.0], "d_tau_nm": [0.0, 0.0, 0.0],
    }  # fmt: skip


def alert(vehicle: int, k: int, message: str = "fuzz") -> dict[str, Any]:
    t_us = 20_000 * k
    return {
        "schema": "quav.alert/1", "vehicle": vehicle, "run_id": 1, "t_s": t_us / 1e6, "t_us": t_us,
        "level": "warning", "peak_pred_m": 0.4, "threshold_m": 0.3, "horizon_s": 1.5, "message": message,
    }  # fmt: skip


def forecast(vehicle: int, k: int) -> dict[str, Any]:
    t_us = 20_000 * k
    return {
        "schema": "quav.forecast/1", "vehicle": vehicle, "run_id": 1, "t_s": t_us / 1e6, "t_us": t_us,
        "dt_s": 0.02, "horizon_s": 0.06, "err_norm_pred_m": [0.1, 0.2, 0.3], "model": "fuzz",
    }  # fmt: skip


def _enc(obj: Any) -> bytes:
    return json.dumps(obj, allow_nan=True).encode()


def junk_for(valid: dict[str, Any], other: dict[str, Any], rng: random.Random) -> list[bytes]:
    """Payloads that a consumer of `valid`'s schema (on `valid`'s vehicle's key) must all reject.

    `other` is a valid payload of another schema. Every field is dropped once, set to a wrong type
    once, and (numbers) set to NaN / Infinity once.
    """
    out: list[bytes] = [rng.randbytes(rng.randrange(0, 300)) for _ in range(100)]
    out += [b"\xff" + _enc(valid)[1:], b"\xc3\x28{}", _enc(valid).decode().encode("utf-16")]  # not UTF-8
    out += [b"", b"{not json", _enc(valid)[:-1], _enc(valid) + b"}", b"{'single': 'quotes'}"]  # not JSON
    out += [b"[1, 2]", b"3", b"null", b'"a string"', b"true", _enc([valid])]  # JSON, not objects
    out += [b"{}", _enc({**valid, "schema": 7}), _enc(other), _enc({**valid, "schema": "quav.telemetry/2"})]
    out += [b"[" * 1_000_000, rng.randbytes(1_000_000)]  # 1 MB
    out += [_enc({**valid, "vehicle": valid["vehicle"] % 255 + 1})]  # valid, but on another vehicle's key
    for key, value in valid.items():
        if key == "schema":
            continue
        out.append(_enc({k: v for k, v in valid.items() if k != key}))  # missing
        out.append(_enc({**valid, key: {"wrong": "type"}}))
        if isinstance(value, float) or (isinstance(value, list) and value and isinstance(value[0], float)):
            for token in ("NaN", "Infinity", "-Infinity"):
                text = _enc({**valid, key: "X"}).decode()
                out.append(text.replace('"X"', f"[{token}]" if isinstance(value, list) else token).encode())
    return out


def flood_for(valid: dict[str, Any], rng: random.Random, n: int) -> list[bytes]:
    """`n` junk payloads with distinct values (schema names, vehicles, enum values): few kinds."""
    out = []
    for i in range(n):
        pick = i % 4
        if pick == 0:
            out.append(_enc({**valid, "schema": f"quav.fuzz/{i}"}))
        elif pick == 1:
            out.append(_enc({**valid, "t_s": valid["t_s"] + (i + 1) * 1e-3}))  # t_s != t_us / 1e6
        elif pick == 2:
            out.append(rng.randbytes(rng.randrange(1, 64)))
        else:
            out.append(_enc({**valid, "run_id": -i - 1}))
    return out


def _final_counts(stderr: str, pattern: str) -> dict[str, int]:
    match = re.search(pattern, stderr)
    assert match is not None, stderr[-3000:]
    return ast.literal_eval(match.group(1))


def _assert_logged_once_per_kind(stderr: str, marker: str, counts: dict[str, int]) -> None:
    warnings = [line for line in stderr.splitlines() if marker in line]
    assert len(warnings) == len(counts), (len(warnings), counts)
    assert "Traceback" not in stderr, stderr[-3000:]


def _finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list | tuple):
        return all(_finite(v) for v in value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    return True


# ---------------------------------------------------------------------------------------------------------
# The predictor


@pytest.mark.slow
def test_predictor_survives_junk_and_floods_and_keeps_forecasting_and_alerting(
    endpoint: str, session: zenoh.Session, procs: list[Proc]
) -> None:
    rng = random.Random(10)
    predictor = Proc([
        "-m", "predictor_service", "--zenoh-connect", endpoint, "--vehicles", "1", "--consecutive", "1",
        "--warning", "0.3", "--critical", "1.0", "--clear", "0.2", "--vehicle-timeout", "60",
    ])  # fmt: skip
    procs.append(predictor)
    got = Collector(session, "quav/1/forecast", "quav/1/alerts")
    pub = _publisher(session, "quav/1/telemetry")
    k = 0

    def send_valid(err_m: float = 0.05, **changes: Any) -> int:
        nonlocal k
        pub.put(_enc(telemetry(1, 5, k, err_m, **changes)))
        k += 1
        return 20_000 * (k - 1)

    def forecast_for(t_us: int) -> Callable[[], bool]:
        def check() -> bool:
            assert predictor.alive(), predictor.stderr()[-3000:]
            return any(f.t_us == t_us for f in got.decoded(schema.Forecast))

        return check

    deadline = time.monotonic() + READY_S
    while not got.decoded(schema.Forecast):  # ready: the model is loaded and the window full
        assert predictor.alive() and time.monotonic() < deadline, predictor.stderr()[-3000:]
        send_valid()
        time.sleep(0.01)  # 100 Hz pacing of the readiness samples

    junk = junk_for(telemetry(1, 5, 0), truth(1, 5, 0), rng)
    sent = 0
    for payload in junk:  # each junk payload followed by a valid sample
        pub.put(payload)
        sent += 1
        last = send_valid(0.05, extra_field="x" * 1_000_000 if sent == 50 else None)  # one valid 1 MB sample
    _until(forecast_for(last), timeout_s=60, what="a forecast of the sample after the junk")

    for i in range(150):  # a ramp to 2 m, still interleaved with junk: warning, then critical
        pub.put(junk[i % len(junk)])
        sent += 1
        last = send_valid(0.05 + 2.0 * i / 149)
    _until(forecast_for(last), timeout_s=60, what="a forecast of the ramp's end")
    levels = [a.level for a in got.decoded(schema.Alert)]
    assert "critical" in levels, levels  # (a batched pass may go straight from ok to critical)

    flood = flood_for(telemetry(1, 5, k), rng, 3000)
    for payload in flood:
        pub.put(payload)
    sent += len(flood)
    last = send_valid(0.05)
    _until(forecast_for(last), timeout_s=60, what="a forecast after the flood")

    assert predictor.stop() == 0
    err = predictor.stderr()
    counts = _final_counts(err, r"malformed samples (\{.*?\}); subscriber dropped")
    dropped = int(re.search(r"subscriber dropped (\d+)", err).group(1))  # type: ignore[union-attr]
    assert sum(counts.values()) + dropped == sent, (counts, dropped, sent)
    _assert_logged_once_per_kind(err, "skipped a malformed sample", counts)
    forecasts = got.decoded(schema.Forecast)
    assert all(_finite(f.err_norm_pred_m) for f in forecasts)  # decode checked it; shown for the report
    print(
        f"\npredictor: {sent} junk payloads, {dropped} dropped, {len(forecasts)} forecasts, {len(counts)} kinds"
    )


@pytest.mark.slow
def test_predictor_logs_a_flood_of_distinct_schema_names_once(
    endpoint: str, session: zenoh.Session, tmp_path: Path
) -> None:
    """Rejections are counted by `SchemaError.kind`: 100 distinct schema names are one kind."""
    records = _serve_in_process(
        endpoint, session, lambda k: [_enc(telemetry(1, 9, k, schema=f"quav.fuzz/{i}")) for i in range(100)]
    )
    counts = _stopped_counters(records)
    assert (
        len(counts["malformed"]) == 1 and sum(counts["malformed"].values()) + counts["sub_dropped"] == 100
    ), counts
    assert len(_warnings(records)) <= 2, _warnings(records)[:5]


@pytest.mark.slow
def test_predictor_survives_a_valid_sample_beyond_float32(endpoint: str, session: zenoh.Session) -> None:
    """A schema-valid feature beyond float32 (the window's type) is refused on entry, not in the pass."""
    # the next samples of the same run, one beyond float32; the sentinel's window holds it
    records = _serve_in_process(
        endpoint,
        session,
        lambda k: [_enc(telemetry(1, 9, k + i, 1e39 if i == 2 else 0.05)) for i in range(5)],
    )  # (it returns once the sentinel after the sample is forecast: the predictor is alive and serving)
    counts = _stopped_counters(records)
    assert counts == {
        "malformed": {"quav.telemetry/1: a feature beyond float32": 1}, "sub_dropped": 0, "nonfinite": 0,
        "failed_passes": 0,
    }  # fmt: skip
    warnings = _warnings(records)
    assert len(warnings) == 1 and "a feature is beyond float32's range (1e+39)" in warnings[0], warnings


def _warnings(records: list[logging.LogRecord]) -> list[str]:
    return [r.getMessage() for r in records if r.levelno >= logging.WARNING]


def _stopped_counters(records: list[logging.LogRecord]) -> dict[str, Any]:
    """The counters of the predictor's last line, from the record's arguments (not its text)."""
    stopped = [r for r in records if r.msg.startswith("predictor stopped after")]
    assert len(stopped) == 1, [r.getMessage() for r in records]
    args = stopped[0].args
    assert isinstance(args, tuple) and len(args) == 9, args
    _wall, _forecasts, _passes, _span, malformed, sub_dropped, _pub_dropped, nonfinite, failed = args
    assert isinstance(malformed, dict), args
    return {
        "malformed": malformed,
        "sub_dropped": sub_dropped,
        "nonfinite": nonfinite,
        "failed_passes": failed,
    }


def _serve_in_process(
    endpoint: str, session: zenoh.Session, payloads: Callable[[int], list[bytes]]
) -> list[logging.LogRecord]:
    """`service.serve` (the predictor's loop) in a thread on a real session; publishes the readiness
    samples (run 9), then ``payloads(k)`` (k: the next sample number), then a sentinel (sample k + 10)
    whose forecast must arrive; returns the records logged (INFO and above), the loop's last line
    (its counters) among them. Raises what the loop raised."""
    from predictor_service import service
    from predictor_service.predictor import Predictor

    model = Predictor.load_default()
    config = service.PredictorConfig(vehicles=(1,), consecutive=1, vehicle_timeout_s=60.0)
    stop = threading.Event()
    failure: list[BaseException] = []
    records: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    handler = Keep(level=logging.INFO)
    log = logging.getLogger("quav.predictor")
    log.addHandler(handler)
    level = log.level
    log.setLevel(logging.INFO)

    def run() -> None:
        try:
            with zenoh_io.open_session(zenoh_io.ZenohOptions(connect=(endpoint,))) as own:
                service.serve(config, stop=stop, session=own, model=model)
        except BaseException as exc:
            failure.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    got = Collector(session, "quav/1/forecast")
    pub = _publisher(session, "quav/1/telemetry")
    try:
        k = 0
        deadline = time.monotonic() + READY_S
        while not got.decoded(schema.Forecast):
            assert not failure and time.monotonic() < deadline, failure
            pub.put(_enc(telemetry(1, 9, k)))
            k += 1
            time.sleep(0.01)
        for payload in payloads(k):
            pub.put(payload)
        sentinel = telemetry(1, 9, k + 10)
        pub.put(_enc(sentinel))

        def served() -> bool:
            if failure:
                raise failure[0]
            return any(f.t_us == sentinel["t_us"] for f in got.decoded(schema.Forecast))

        _until(served, timeout_s=60, what="the sentinel's forecast")
    finally:
        stop.set()
        thread.join(timeout=5)
        log.removeHandler(handler)
        log.setLevel(level)
    assert not thread.is_alive(), "the predictor's loop did not stop"
    return records


# ---------------------------------------------------------------------------------------------------------
# quav alerts


def test_quav_alerts_prints_only_valid_records_and_counts_the_rest_by_kind(
    endpoint: str, session: zenoh.Session, procs: list[Proc]
) -> None:
    rng = random.Random(11)
    printer = Proc([
        "-m", "quav_sitl.tools.alerts", "--zenoh-connect", endpoint, "--vehicle", "3", "--forecasts",
        "--log-level", "INFO",
    ])  # fmt: skip
    procs.append(printer)
    alerts_pub = _publisher(session, "quav/3/alerts")
    forecast_pub = _publisher(session, "quav/3/forecast")

    def printed() -> list[dict[str, Any]]:
        assert printer.alive(), printer.stderr()[-3000:]
        return [json.loads(line) for line in list(printer.out)]

    deadline = time.monotonic() + READY_S
    while not printed():
        assert time.monotonic() < deadline, printer.stderr()
        alerts_pub.put(_enc(alert(3, 0, "ready")))
        time.sleep(0.01)

    junk_alerts = junk_for(alert(3, 1), forecast(3, 1), rng)
    junk_forecasts = junk_for(forecast(3, 1), alert(3, 1), rng)
    valid = 0
    for i, payload in enumerate(junk_alerts):
        alerts_pub.put(payload)
        alerts_pub.put(_enc(alert(3, 10 + i, f"valid {i}")))
        valid += 1
    for i, payload in enumerate(junk_forecasts):
        forecast_pub.put(payload)
        forecast_pub.put(_enc({**forecast(3, 10 + i), "err_norm_pred_m": [1e308] * 20, "extra": [None]}))
        valid += 1
    flood = flood_for(alert(3, 2), rng, 3000)
    for payload in flood:
        alerts_pub.put(payload)
    alerts_pub.put(_enc(alert(3, 99_999, "sentinel")))
    valid += 1
    _until(lambda: any(m.get("message") == "sentinel" for m in printed()), timeout_s=60, what="the sentinel")

    lines = [m for m in printed() if m.get("message") != "ready"]
    assert len(lines) == valid
    assert all(_finite(m) and m["vehicle"] == 3 for m in lines)
    for m in lines:
        schema.decode(json.dumps(m), schema.Alert if m["schema"] == "quav.alert/1" else schema.Forecast)
    assert printer.stop() == 0
    err = printer.stderr()
    counts = _final_counts(err, r"printed \d+ messages, skipped \d+ (\{.*\})")
    assert sum(counts.values()) == len(junk_alerts) + len(junk_forecasts) + len(flood)
    _assert_logged_once_per_kind(err, "skipped a payload on", counts)
    assert len(counts) < 50  # distinct values in the flood are not distinct kinds
    print(f"\nquav alerts: {sum(counts.values())} junk payloads rejected in {len(counts)} kinds: {counts}")


# ---------------------------------------------------------------------------------------------------------
# quav record


def test_quav_record_writes_only_valid_rows_and_counts_the_rest_by_kind(
    endpoint: str, session: zenoh.Session, procs: list[Proc], tmp_path: Path
) -> None:
    rng = random.Random(12)
    out = tmp_path / "rec"
    recorder = Proc([
        "-m", "quav_sitl.tools.cli", "record", "--zenoh-connect", endpoint, "--out-dir", str(out),
        "--vehicle", "4", "--set", "flush_every=1", "--set", "join_window=50", "--log-level", "INFO",
    ])  # fmt: skip
    procs.append(recorder)
    tel_pub = _publisher(session, "quav/4/telemetry")
    tru_pub = _publisher(session, "quav/4/truth")
    path = out / "v4-run55.csv"

    def rows() -> int:
        assert recorder.alive(), recorder.stderr()[-3000:]
        return len(read_csv_recording(path)) if path.exists() else 0

    k = 0

    def send_pair(**changes: Any) -> None:
        nonlocal k
        tel_pub.put(_enc(telemetry(4, 55, k, **changes)))
        tru_pub.put(_enc(truth(4, 55, k)))
        k += 1

    deadline = time.monotonic() + READY_S
    while rows() == 0:
        assert time.monotonic() < deadline, recorder.stderr()
        send_pair()
        time.sleep(0.01)
    ready = k

    junk_tel = junk_for(telemetry(4, 55, 0), truth(4, 55, 0), rng)
    junk_tel.append(_enc(telemetry(4, 55, 0, motor_cmd=[0.5] * 6)))  # valid telemetry, not recordable
    junk_tru = junk_for(truth(4, 55, 0), telemetry(4, 55, 0), rng)
    for i in range(max(len(junk_tel), len(junk_tru))):
        if i < len(junk_tel):
            tel_pub.put(junk_tel[i])
        if i < len(junk_tru):
            tru_pub.put(junk_tru[i])
        send_pair(err_m=1e308 if i == 7 else 0.05)  # huge but finite: recorded as it is
    flood = flood_for(telemetry(4, 55, 0), rng, 3000)
    for payload in flood:
        tel_pub.put(payload)
    target = k  # the first pair after the flood: keep sending (the join window holds rows back) until
    deadline = time.monotonic() + 60  # it is written: then every sample before it has been handled

    def written(seq: int) -> bool:
        assert recorder.alive(), recorder.stderr()[-3000:]
        return path.exists() and seq in set(read_csv_recording(path).data["seq"])

    while not written(target):
        assert time.monotonic() < deadline, "the pair after the flood was not recorded within 60 s"
        send_pair()
        time.sleep(0.005)

    assert recorder.stop() == 0
    rec = read_csv_recording(path)
    # every valid sample written exactly once, nothing else: (a 1 MB payload on one topic can delay it past
    # the join window; then the late half goes to the run's late file, so both files are read)
    # (the readiness samples published before the recorder subscribed are not in the file)
    # (and the last ones, still queued at SIGINT, may not be)
    late_path = path.with_name(path.stem + ".late.csv")
    parts = [rec, read_csv_recording(late_path)] if late_path.exists() else [rec]
    seq = sorted(x for part in parts for x in part.data["seq"][~np.isnan(part.data["seq"])])
    assert seq[0] < ready and seq[-1] >= target and seq == list(range(int(seq[0]), int(seq[-1]) + 1))
    true_t_us = sorted(x for part in parts for x in part.data["t_us"][~np.isnan(part.data["true_mass_kg"])])
    assert true_t_us[0] < 20_000 * ready and true_t_us[-1] >= 20_000 * target
    assert true_t_us == list(range(int(true_t_us[0]), int(true_t_us[-1]) + 1, 20_000))
    assert sum(len(part) for part in parts) <= 2 * k
    assert not any(np.isinf(a).any() for part in parts for a in part.data.values() if a.dtype.kind == "f")
    err = recorder.stderr()
    counts = _final_counts(err, r"rejected samples: (\{.*\})")
    assert sum(counts.values()) == len(junk_tel) + len(junk_tru) + len(flood)
    _assert_logged_once_per_kind(err, "rejected a sample", counts)
    assert counts["not recordable"] == 1 and len(counts) < 80
    print(f"\nquav record: {sum(counts.values())} junk payloads rejected in {len(counts)} kinds: {counts}")


# ---------------------------------------------------------------------------------------------------------
# The consumers' checks on their own: what each rejects, with its message and kind


def test_record_and_alerts_check_the_key_schema_vehicle_and_recordability() -> None:
    from quav_sitl.tools import alerts, recorder

    def error(check: Callable[[str, bytes], Any], key: str, obj: Any) -> tuple[str, str]:
        with pytest.raises(schema.SchemaError) as caught:
            check(key, _enc(obj))
        return str(caught.value), caught.value.kind

    assert recorder.decode_sample("quav/4/truth", _enc(truth(4, 1, 0))).mass_kg == 1.8
    assert error(recorder.decode_sample, "quav/4/telemetry", truth(4, 1, 0)) == (
        "expected schema 'quav.telemetry/1', got 'quav.truth/1'",
        "expected schema 'quav.telemetry/1'",
    )
    assert error(recorder.decode_sample, "quav/5/telemetry", telemetry(4, 1, 0)) == (
        "payload vehicle 4 on key quav/5/telemetry",
        "payload vehicle differs from the key's",
    )
    assert error(recorder.decode_sample, "quav/4/telemetry", telemetry(4, 1, 0, motor_cmd=[0.5] * 6)) == (
        "quav.telemetry/1: not recordable: field 'motor_cmd' has 6 values; its recording columns hold at most 4",
        "not recordable",
    )
    line = alerts.check_payload("quav/3/alerts", _enc({**alert(3, 0), "added_later": 1}))
    assert json.loads(line)["added_later"] == 1  # printed as sent
    assert error(alerts.check_payload, "quav/3/forecast", alert(3, 0)) == (
        "expected schema 'quav.forecast/1', got 'quav.alert/1'",
        "expected schema 'quav.forecast/1'",
    )
    assert error(alerts.check_payload, "quav/3/alerts", {**alert(3, 0), "peak_pred_m": math.inf})[1] == (
        "quav.alert/1: field 'peak_pred_m'"
    )
    assert (
        error(alerts.check_payload, "quav/x/alerts", alert(3, 0))[1]
        == "payload vehicle differs from the key's"
    )
    with pytest.raises(ValueError, match="nested too deeply"):
        alerts.format_line(b"[" * 100_000)
