"""Helpers shared by the tests that run zenoh processes: sample records, a free loopback port, a wait."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

from quav_sitl.contracts import schema

TELEMETRY_STEP_US = 20_000  # 50 Hz


def telemetry(vehicle: int, run_id: int, k: int) -> schema.Telemetry:
    """The k-th telemetry sample of a run: error 0.1·k m along x."""
    t_us = k * TELEMETRY_STEP_US
    return schema.Telemetry(
        vehicle=vehicle, run_id=run_id, seq=k, t_s=t_us / 1e6, t_us=t_us,
        pos_enu_m=(0.1 * k, 0.0, 2.0), vel_enu_mps=(0.0, 0.0, 0.0), ref_enu_m=(0.0, 0.0, 2.0),
        err_enu_m=(0.1 * k, 0.0, 0.0), err_norm_m=0.1 * k, euler_rad=(0.0, 0.0, 0.0),
        euler_cmd_rad=(0.0, 0.0, 0.0), u1_n=34.3, u2_nm=(0.0, 0.0, 0.0), mass_hat_kg=3.5,
        d_hat_f_n=(0.0, 0.0, 0.0), sigma1=None, sigma2=None, motor_cmd=(0.5, 0.5, 0.5, 0.5),
        armed=True, mode="AUTO.MISSION", state_source="estimate",
    )  # fmt: skip


def truth(vehicle: int, run_id: int, k: int) -> schema.Truth:
    """The truth at the same instant as `telemetry(vehicle, run_id, k)`."""
    t_us = k * TELEMETRY_STEP_US
    return schema.Truth(
        vehicle=vehicle, run_id=run_id, t_s=t_us / 1e6, t_us=t_us, pos_enu_m=(0.1 * k + 0.01, 0.0, 2.0),
        vel_enu_mps=(0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0), mass_kg=3.5, d_f_n=(0.0, 0.0, 0.0),
        d_tau_nm=(0.0, 0.0, 0.0),
    )  # fmt: skip


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A loopback port free now (TCP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(condition: Callable[[], bool], what: str, timeout_s: float) -> None:
    """Poll `condition` every 20 ms; AssertionError naming `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.02)


def logged_counts(log: str, label: str) -> dict[str, int]:
    """The counters a process logged at exit as ``<label> {'kind': n, ...}`` (the last such line), parsed
    as numbers, so that a test asserts on counts rather than on the text of a dict's repr."""
    import ast

    start = log.rfind(label + " {")
    if start < 0:
        raise AssertionError(f"no {label!r} in the log: {log[-2000:]}")
    text = log[start + len(label) + 1 :]
    depth = 0
    for end, char in enumerate(text):
        depth += char == "{"
        depth -= char == "}"
        if depth == 0:
            counts = ast.literal_eval(text[: end + 1])
            assert isinstance(counts, dict), counts
            return {str(k): int(v) for k, v in counts.items()}
    raise AssertionError(f"unterminated {label!r} in the log")
