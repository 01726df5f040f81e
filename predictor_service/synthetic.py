"""Synthetic tracking-error recordings for tests and benchmarks (not flight data).

Each flight's error vector is a sum of damped oscillations started by mass steps (as eq. 61's payload
drops at 20 s and 40 s), a slow sinusoidal disturbance response (as eq. 62's) and white noise; the
recording has every telemetry column at 50 Hz, with ``err_norm_m`` = ‖err_enu_m‖. Amplitudes, phases and
step times vary per flight with the generator, so flights differ as `quav dataset`'s variants do.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from quav_sitl.contracts import schema
from quav_sitl.contracts.params import StateSource
from quav_sitl.contracts.recording import CsvRecordingWriter

__all__ = ["flight_error", "write_synthetic_dataset"]


def flight_error(t_s: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(err_enu (n, 3), mass (n,)) for one synthetic flight."""
    duration = float(t_s[-1]) if len(t_s) else 0.0
    steps = sorted(rng.uniform(0.25, 0.45) * duration * k + rng.normal(0, 0.5) for k in (1, 2))
    masses = [3.5, rng.uniform(1.5, 2.2), rng.uniform(0.7, 1.1)]
    err = np.zeros((len(t_s), 3))
    mass = np.full(len(t_s), masses[0])
    for k, ts in enumerate(steps):
        after = t_s >= ts
        mass[after] = masses[k + 1]
        tau = t_s[after] - ts
        zeta, omega = rng.uniform(0.2, 0.5), rng.uniform(1.5, 4.0)
        amp = rng.normal(0, 0.15, 3) + np.array([0, 0, 0.4 * (masses[k] - masses[k + 1])])
        wd = omega * np.sqrt(1 - zeta**2)
        err[after] += amp * (np.exp(-zeta * omega * tau) * np.sin(wd * tau))[:, None]
    freq = rng.uniform(0.1, 0.4, 3)
    phase = rng.uniform(0, 2 * np.pi, 3)
    err += rng.uniform(0.02, 0.08, 3) * np.sin(2 * np.pi * freq * t_s[:, None] + phase)
    err += rng.normal(0, 0.004, err.shape)
    return err, mass


def write_synthetic_dataset(
    path: str | os.PathLike[str],
    *,
    flights: int = 4,
    duration_s: float = 60.0,
    rate_hz: float = 50.0,
    seed: int = 0,
    vehicle: int = 1,
) -> Path:
    """Write one CSV recording holding ``flights`` flights (run ids 1..flights) of ``vehicle``."""
    rng = np.random.default_rng(seed)
    columns = schema.columns(schema.Telemetry)
    out = Path(path)
    n = round(duration_s * rate_hz)
    t_us = (np.arange(n) * round(1e6 / rate_hz)).astype(np.int64)
    t_s = t_us / 1e6
    with CsvRecordingWriter(
        out, columns, metadata={"source": "synthetic", "seed": seed}, flush_every=5000
    ) as w:
        for run in range(1, flights + 1):
            err, mass = flight_error(t_s, rng)
            ref = np.stack([np.cos(0.2 * t_s), np.sin(0.2 * t_s), 1.0 + 0.1 * t_s], axis=1)
            pos = ref + err
            vel = np.gradient(pos, t_s, axis=0)
            norm = np.linalg.norm(err, axis=1)
            mass_hat = mass + 0.05 * rng.normal(size=n).cumsum() / np.sqrt(n)
            u1 = mass_hat * 9.81
            for i in range(n):
                values: dict[str, object] = {
                    "vehicle": vehicle, "run_id": run, "seq": i, "t_s": float(t_s[i]), "t_us": int(t_us[i]),
                    "err_norm_m": float(norm[i]), "u1_n": float(u1[i]), "mass_hat_kg": float(mass_hat[i]),
                    "armed": True, "mode": "AUTO.MISSION", "state_source": StateSource.ESTIMATE,
                }  # fmt: skip
                for k in range(3):
                    values[f"pos_enu_m_{k}"] = float(pos[i, k])
                    values[f"vel_enu_mps_{k}"] = float(vel[i, k])
                    values[f"ref_enu_m_{k}"] = float(ref[i, k])
                    values[f"err_enu_m_{k}"] = float(err[i, k])
                w.write_row([values.get(c, 0.0) for c in columns])
    return out
