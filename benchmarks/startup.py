"""Start-up: seconds from starting `quav plant` and `quav controller` to ready, cold and warm (JSON).

Ready is what `quav up` waits for (`quav_sitl.tools.up_plan`): the plant's "plant listening on tcp" log
line; the controller's "connected to the plant" line (its zenoh liveliness token is declared before it
connects, so the token is alive by then). The controller runs with telemetry on, connected to a
`quav router` of its own on a free loopback port, and connects to a plant that is already listening.

- ``*_cold_s``: numba's cache empty (``NUMBA_CACHE_DIR`` a new directory): every kernel compiles;
- ``*_warm_s``: the median of ``--repeats`` starts with that cache filled: the kernels load from it.

Usage: ``python benchmarks/startup.py [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time

PLANT_READY = "plant listening on tcp"
CONTROLLER_READY = "connected to the plant"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Child:
    """A process whose stderr is read line by line, to time a log line."""

    def __init__(self, argv: list[str], env: dict[str, str]) -> None:
        self.started = time.perf_counter()
        self.proc = subprocess.Popen(
            argv, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env
        )
        self.lines: list[tuple[float, str]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append((time.perf_counter(), line))

    def seconds_to(self, text: str, timeout_s: float = 120.0) -> float:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, line in self.lines:
                if text in line:
                    return t - self.started
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.005)
        tail = "".join(line for _, line in self.lines[-20:])
        raise SystemExit(f"no {text!r} from {self.proc.args[2:4]}:\n{tail}")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _quav(*args: str) -> list[str]:
    return [sys.executable, "-m", "quav_sitl.tools.cli", *args]


def _one_start(env: dict[str, str], router: str) -> tuple[float, float]:
    """(plant, controller) seconds to ready, the controller started once the plant listens."""
    port = str(_free_port())
    plant = _Child(_quav("plant", "--port", port, "--no-truth", "--speed", "1.0"), env)
    try:
        plant_s = plant.seconds_to(PLANT_READY)
        ctrl = _Child(_quav("controller", "--port", port, "--no-gcs", "--zenoh-connect", router), env)
        try:
            ctrl_s = ctrl.seconds_to(CONTROLLER_READY)
        finally:
            ctrl.stop()
    finally:
        plant.stop()
    return plant_s, ctrl_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="warm starts to take the median of (3)")
    args = parser.parse_args()
    router_port = _free_port()
    router_endpoint = f"tcp/127.0.0.1:{router_port}"
    with tempfile.TemporaryDirectory(prefix="quav-numba-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        router = _Child(_quav("router", "--zenoh-listen", router_endpoint), env)
        try:
            router.seconds_to("router listening")
            cold = _one_start(env, router_endpoint)
            warm = [_one_start(env, router_endpoint) for _ in range(args.repeats)]
        finally:
            router.stop()
    print(json.dumps({
        "plant_cold_s": round(cold[0], 3),
        "plant_warm_s": round(statistics.median(w[0] for w in warm), 3),
        "controller_cold_s": round(cold[1], 3),
        "controller_warm_s": round(statistics.median(w[1] for w in warm), 3),
        "warm_repeats": args.repeats,
        "numba_cpu_name": os.environ.get("NUMBA_CPU_NAME", ""),
        "python": platform.python_version(),
        "machine": f"{platform.platform()} ({os.cpu_count()} cpus)",
        "load_average_1min": round(os.getloadavg()[0], 2),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
