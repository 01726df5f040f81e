"""Benchmark: how many vehicles one machine flies in real time under `quav up` (issue 22 item 2); one JSON.

    python benchmarks/vehicles.py [--sizes 4,8,12,16,20,24,28,32] [--duration 60] [--warmup 5]
                                  [--stacks 1] [--instance 100] [--scenario sitl-time-varying] [--quick]

For each N in ``--sizes`` (increasing), it runs the stack as a user does, ``quav up --vehicles N --speed
1.0`` with its predictor, in a scratch directory, on a free router port (``--zenoh-listen
tcp/127.0.0.1:PORT``), plants on TCP 4560+i from ``--instance`` (checked free first), ground stations on
a UDP port this process holds. It waits until the stack is ready (its status table), lets ``--warmup``
wall seconds pass, and measures for ``--duration`` wall seconds; then it stops the stack (SIGINT) and
goes on to the next N, stopping at the first N that fails (``--keep-going``: measuring every N;
``sizes_real_time`` lists those that held).

What it measures, per vehicle, is the plant's own progress: its truth samples (``quav/{v}/truth``, 50 Hz
of sim time, published by the plant as it integrates), each stamped by the plant's own zenoh session as
it publishes it (the plants get a zenoh config file with client timestamping on, ``--zenoh-role-config
plant=...``: nothing else changes), so that neither the router's nor this process's scheduling counts
(a router stamps only what comes unstamped; with router stamps, one 180 ms hiccup of the router showed
as a stall of every vehicle at once). ``clock`` says whose stamps were used: ``plant`` (one stamping
session per vehicle), else ``router`` or ``subscriber`` (this process's receive time):

- ``sim_wall`` = (sim time of its last sample − of its first) / (router time of its last − of its
  first), over the samples stamped inside the window;
- ``stall_ms`` = the longest router-time gap between two consecutive samples (20 ms at real time);
- ``forecast_ratio`` = the share of those truth samples whose sample time (``t_us``) a forecast of that
  vehicle (``quav/{v}/forecast``, received until 1 s after the window) carries: the predictor served it
  (1.0: a forecast for every 50 Hz sample; less: it fell behind and forecast only each vehicle's newest
  sample, or a forecast was lost on the way).

N holds real time if every vehicle has ``sim_wall`` ≥ 0.98 and ``stall_ms`` ≤ 100, and the predictor
served every vehicle (``forecast_ratio`` ≥ 0.98). ``max_vehicles_real_time`` is the largest N that held
(0 if none did). The plants' own figure (``flew ... ticks/s``, logged at exit over their whole flight, the
warm-up included) is reported beside it as ``plant_ticks_per_s_min`` (250 = real time).

``--stacks S`` splits the N vehicles over S `quav up`, each with its own router meshed with the first's
(``--router-connect``), its own instances and its own predictor (``--predictor-vehicles own``): the
scale-out of docs/scale-out.md on one machine; this process listens on the first stack's router.
``--quick`` is a smoke run (N = 2, 10 s).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import itertools
import json
import os
import platform
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import orjson

from quav_sitl.tools import zenoh_io
from quav_sitl.tools.zenoh_io import ZenohOptions

SIM_WALL_MIN = 0.98
STALL_MAX_MS = 100.0
FORECAST_RATIO_MIN = 0.98
TRUTH_DT_S = 0.02  # 50 Hz
DEFAULT_SIZES = (4, 8, 12, 16, 20, 24, 28, 32)
READY_TIMEOUT_S = 300.0  # many controllers starting at once on 2 cores take a while
_PLANT_RE = re.compile(
    r"^\[plant-(\d+)\] .*flew (\d+) ticks in ([\d.]+) s of wall time \((\d+) ticks/s\)", re.M
)


def _free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _plant_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _die_with_us() -> None:
    """In the child (Linux): SIGTERM when this benchmark dies, so that no stack outlives it."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG


# the plants' zenoh sessions stamp what they publish (zenoh's timestamping, on for clients too)
PLANT_ZENOH_JSON5 = "{ timestamping: { enabled: { router: true, peer: true, client: true } } }\n"


@dataclass
class _Track:
    """One vehicle's samples in the window: (stamp, sim time) of its truth, whose stamps, forecast count."""

    truth: list[tuple[float, float, int]] = field(default_factory=list)  # stamp, t_s, t_us
    stampers: set[str] = field(default_factory=set)  # zenoh ids that stamped its truth ("" = unstamped)
    forecast_t_us: set[int] = field(default_factory=set)  # the sample times its forecasts carry


def _stamp(sample: Any) -> tuple[float, str]:
    """The timestamp of ``sample`` (Unix seconds) and the zenoh id that made it; unstamped: our clock, ""."""
    stamp = sample.timestamp
    if stamp is None:
        return time.time(), ""
    return stamp.get_time().timestamp(), str(stamp.get_id())


def _record(sample: Any, window: tuple[float, float], tracks: dict[int, _Track]) -> None:
    """Add a truth sample stamped inside ``window``, or any forecast, to its vehicle's track."""
    key = str(sample.key_expr)
    track = tracks[int(key.split("/")[1])]
    payload = orjson.loads(sample.payload.to_bytes())
    if key.endswith("/forecast"):
        track.forecast_t_us.add(payload["t_us"])
        return
    stamp, stamper = _stamp(sample)
    if window[0] <= stamp <= window[1]:
        track.truth.append((stamp, payload["t_s"], payload["t_us"]))
        track.stampers.add(stamper)


def _clock(tracks: dict[int, _Track]) -> str:
    """Whose stamps the truth carried: one session per vehicle (its plant's), a router's, or none."""
    stampers = [t.stampers for t in tracks.values()]
    if not stampers or any(len(s) != 1 for s in stampers):
        return "mixed"
    ids = [next(iter(s)) for s in stampers]
    if ids[0] == "":
        return "subscriber" if all(i == "" for i in ids) else "mixed"
    return "plant" if len(set(ids)) == len(ids) else "router"


def _vehicle_stats(track: _Track, window_s: float) -> dict[str, float]:
    samples = sorted(track.truth)
    if len(samples) < 2:
        # silent (or nearly) for the whole window: stalled for all of it
        return {"sim_wall": 0.0, "stall_ms": round(window_s * 1e3, 1), "stall_at_s": 0.0,
                "forecast_ratio": 0.0, "truth_samples": len(samples)}  # fmt: skip
    (w0, s0, _), (w1, s1, _) = samples[0], samples[-1]
    stall, at = max((b[0] - a[0], a[0]) for a, b in itertools.pairwise(samples))
    forecast = sum(1 for _, _, t_us in samples if t_us in track.forecast_t_us)
    return {
        "sim_wall": round((s1 - s0) / max(w1 - w0, 1e-9), 4),
        "stall_ms": round(stall * 1e3, 1),
        "stall_at_s": round(
            at - w0, 2
        ),  # into the window: one instant for every vehicle = the machine paused
        "forecast_ratio": round(forecast / len(samples), 4),
        "truth_samples": len(samples),
    }


@contextlib.contextmanager
def _stacks(
    *, n: int, stacks: int, first_instance: int, scenario: str, sim_duration_s: float, scratch: Path,
    gcs_port: int, plant_zenoh: Path,
) -> Iterator[tuple[list[subprocess.Popen[bytes]], list[Path], str]]:  # fmt: skip
    """``stacks`` `quav up` processes flying ``n`` vehicles between them; yields them, their logs and the
    first stack's router endpoint. Stops them all (SIGINT, then SIGKILL) on the way out."""
    per = [n // stacks + (1 if k < n % stacks else 0) for k in range(stacks)]
    routers = [f"tcp/127.0.0.1:{_free_port()}" for _ in range(stacks)]
    procs: list[subprocess.Popen[bytes]] = []
    logs: list[Path] = []
    instance = first_instance
    try:
        for k, count in enumerate(per):
            argv = [sys.executable, "-m", "quav_sitl.tools.cli", "up", "--vehicles", str(count),
                    "--instance", str(instance), "--speed", "1.0", "--scenario", scenario, "--duration",
                    str(sim_duration_s), "--zenoh-listen", routers[k], "--gcs",
                    f"udpout:127.0.0.1:{gcs_port}", "--ready-timeout", str(READY_TIMEOUT_S),
                    "--zenoh-role-config", f"plant={plant_zenoh}"]  # fmt: skip
            if k > 0:
                argv += ["--router-connect", routers[0]]
            log = scratch / f"up-{n}-{k}.log"
            logs.append(log)
            with log.open("wb") as out:
                procs.append(subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, cwd=scratch,
                                              preexec_fn=_die_with_us))  # fmt: skip
            instance += count
        yield procs, logs, routers[0]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in procs:
            try:
                proc.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _wait_ready(
    procs: Sequence[subprocess.Popen[bytes]], logs: Sequence[Path], deadline: float
) -> str | None:
    """None once every stack printed its status table; else why not."""
    while True:
        pending = [k for k, log in enumerate(logs) if "quav up: the stack is ready" not in log.read_text()]
        if not pending:
            return None
        for k in pending:
            if procs[k].poll() is not None:
                return f"stack {k} exited with code {procs[k].returncode} before it was ready"
        if time.monotonic() > deadline:
            return f"stacks {pending} not ready within {READY_TIMEOUT_S:.0f} s"
        time.sleep(0.2)


def run_size(
    n: int,
    *,
    stacks: int,
    first_instance: int,
    scenario: str,
    warmup_s: float,
    duration_s: float,
    scratch: Path,
) -> dict[str, Any]:
    """Fly ``n`` vehicles, measure them over the window; the result for this N."""
    instances = range(first_instance, first_instance + n)
    busy = [4560 + i for i in instances if not _plant_port_free(4560 + i)]
    if busy:
        raise SystemExit(f"plant ports {busy} are in use: choose other instances (--instance)")
    vehicles = [i + 1 for i in instances]
    load_start = [round(x, 2) for x in os.getloadavg()]
    gcs_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the ground station: bound, never read
    gcs_sink.bind(("127.0.0.1", 0))
    # the plants fly until we stop them; --duration is only their bound should this process die
    sim_duration_s = READY_TIMEOUT_S + warmup_s + duration_s + 60.0
    tracks: dict[int, _Track] = defaultdict(_Track)
    plant_zenoh = scratch / "plant-timestamps.json5"
    plant_zenoh.write_text(PLANT_ZENOH_JSON5)
    started = time.monotonic()
    with _stacks(n=n, stacks=stacks, first_instance=first_instance, scenario=scenario,
                 sim_duration_s=sim_duration_s, scratch=scratch, gcs_port=gcs_sink.getsockname()[1],
                 plant_zenoh=plant_zenoh) as (
        procs, logs, router,
    ):  # fmt: skip
        with zenoh_io.open_session(ZenohOptions(connect=(router,))) as session:
            sub = zenoh_io.declare_subscriber_channels(
                session, ["quav/*/truth", "quav/*/forecast"], capacity=1 << 17
            )
            problem = _wait_ready(procs, logs, time.monotonic() + READY_TIMEOUT_S)
            ready_s = time.monotonic() - started
            if problem is None:
                window = (time.time() + warmup_s, time.time() + warmup_s + duration_s)
                checked = time.monotonic()
                while time.time() < window[1] + 1.0:  # what the routers stamped last is still on its way
                    sample = sub.recv(timeout_s=0.1)
                    if sample is not None:
                        _record(sample, window, tracks)
                    if time.monotonic() - checked > 0.5:
                        checked = time.monotonic()
                        if any(p.poll() is not None for p in procs):
                            problem = "a stack exited during the measurement"
                            break
                for sample in sub.drain():  # had we fallen behind
                    _record(sample, window, tracks)
            dropped = sub.dropped
    gcs_sink.close()
    text = "".join(log.read_text() for log in logs)
    plant_rates = [int(m[4]) for m in _PLANT_RE.finditer(text)]
    per_vehicle = {v: _vehicle_stats(tracks[v], duration_s) for v in vehicles}
    failing = sorted(
        v for v, s in per_vehicle.items()
        if s["sim_wall"] < SIM_WALL_MIN or s["stall_ms"] > STALL_MAX_MS
        or s["forecast_ratio"] < FORECAST_RATIO_MIN
    )  # fmt: skip
    served = all(s["forecast_ratio"] >= FORECAST_RATIO_MIN for s in per_vehicle.values())
    result: dict[str, Any] = {
        "vehicles": n,
        "stacks": stacks,
        "real_time": problem is None and not failing and dropped == 0,
        "sim_wall_min": min(s["sim_wall"] for s in per_vehicle.values()),
        "stall_ms_max": max(s["stall_ms"] for s in per_vehicle.values()),
        "forecast_ratio_min": min(s["forecast_ratio"] for s in per_vehicle.values()),
        "predictor_served": served,
        "failing_vehicles": failing,
        "plant_ticks_per_s_min": min(plant_rates) if plant_rates else None,
        "plant_ticks_per_s_max": max(plant_rates) if plant_rates else None,
        "ready_s": round(ready_s, 1),
        "clock": _clock({v: tracks[v] for v in vehicles}),
        "subscriber_dropped": dropped,
        "load_average_start": load_start,
        "load_average_end": [round(x, 2) for x in os.getloadavg()],
        "per_vehicle": per_vehicle,
    }
    if problem is not None:
        result["problem"] = problem
        result["log_tail"] = text[-2000:]
    return result


def results_held(results: Sequence[dict[str, Any]]) -> int:
    """The largest N up to which every size measured held real time (0 if the first did not)."""
    best = 0
    for result in results:
        if not result["real_time"]:
            break
        best = result["vehicles"]
    return best


def main(
    *, sizes: Sequence[int], stacks: int, first_instance: int, scenario: str, warmup_s: float,
    duration_s: float, keep_logs: Path | None, keep_going: bool = False,
) -> dict[str, Any]:  # fmt: skip
    summary: dict[str, Any] = {
        "benchmark": "vehicles",
        "command": "quav up --vehicles N --speed 1.0 (with its predictor)",
        "criteria": {
            "sim_wall_min": SIM_WALL_MIN,
            "stall_ms_max": STALL_MAX_MS,
            "forecast_ratio_min": FORECAST_RATIO_MIN,
        },
        "scenario": scenario,
        "duration_s": duration_s,
        "warmup_s": warmup_s,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "load_average_start": [round(x, 2) for x in os.getloadavg()],
    }
    results: list[dict[str, Any]] = []
    with contextlib.ExitStack() as stack:
        scratch = keep_logs or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="quav-vehicles-")))
        scratch.mkdir(parents=True, exist_ok=True)
        for n in sorted(sizes):
            result = run_size(n, stacks=stacks, first_instance=first_instance, scenario=scenario,
                              warmup_s=warmup_s, duration_s=duration_s, scratch=scratch)  # fmt: skip
            results.append(result)
            print(
                json.dumps({k: v for k, v in result.items() if k != "per_vehicle"}),
                file=sys.stderr,
                flush=True,
            )
            if not result["real_time"] and not keep_going:
                break
    summary["max_vehicles_real_time"] = results_held(results)
    summary["sizes_real_time"] = [r["vehicles"] for r in results if r["real_time"]]
    summary["results"] = results
    summary["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    return summary


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--sizes", default=",".join(map(str, DEFAULT_SIZES)), help="vehicle counts N, increasing"
    )
    parser.add_argument("--duration", type=float, default=60.0, help="wall seconds measured per N (60)")
    parser.add_argument("--warmup", type=float, default=5.0, help="wall seconds after the stack is ready (5)")
    parser.add_argument(
        "--stacks", type=int, default=1, help="split each N over this many meshed quav up (1)"
    )
    parser.add_argument(
        "--instance", type=int, default=100, help="the first vehicle's instance (100: plants on 4660+)"
    )
    parser.add_argument("--scenario", default="sitl-time-varying", help="what every vehicle flies")
    parser.add_argument("--keep-logs", type=Path, metavar="DIR", help="keep each stack's log in DIR")
    parser.add_argument("--quick", action="store_true", help="a smoke run: N = 2, 10 s")
    parser.add_argument(
        "--keep-going", action="store_true",
        help="measure every size even after one fails (max_vehicles_real_time still ends at the first)",
    )  # fmt: skip
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    duration, warmup = args.duration, args.warmup
    if args.quick:
        sizes, duration, warmup = [2], 10.0, 2.0
    if args.stacks < 1 or any(n < args.stacks for n in sizes):
        parser.error("every N must be at least --stacks")
    if args.instance < 0 or args.instance + max(sizes) > 255:
        parser.error("instances must lie in 0..254 (vehicle ids are MAVLink sysids)")
    result = main(sizes=sizes, stacks=args.stacks, first_instance=args.instance, scenario=args.scenario,
                  warmup_s=warmup, duration_s=duration, keep_logs=args.keep_logs,
                  keep_going=args.keep_going)  # fmt: skip
    print(json.dumps(result))
