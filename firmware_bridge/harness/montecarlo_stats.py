"""`quav montecarlo`'s numbers: per-run tracking metrics, summary statistics and percentile bands.

`run_metrics` is the error part of `metrics.tracking_metrics` (the same masks and numpy reductions on the
same 500 Hz samples, so a batch run's figures equal a single flight's: tests/test_montecarlo.py):
RMS and max of ‖P − P_d‖ over the run and after ``settle_s``, and per mass segment the steady state
(from ``settle_s`` after the segment starts). Pure functions of arrays; no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware_bridge.harness.metrics import _max, _rms, schedule_segments

PERCENTILES = (5.0, 25.0, 50.0, 75.0, 95.0)
STATS = ("n", "mean", "std", "min", "p05", "p50", "p95", "max")


@dataclass(frozen=True)
class RunMetrics:
    """One run's error figures (m); segments as (start_s, end_s, mass_kg, rms_m, max_m)."""

    rms_m: float
    max_m: float
    rms_after_settle_m: float
    max_after_settle_m: float
    segments: tuple[tuple[float, float, float, float, float], ...]


def run_metrics(
    t_s: np.ndarray,
    err_m: np.ndarray,
    times_s: Sequence[float],
    values_kg: Sequence[float],
    *,
    settle_s: float,
) -> RunMetrics:
    """The figures of one run from its recorded samples (as `metrics.tracking_metrics` computes them)."""
    after = t_s >= settle_s
    t_end = float(t_s[-1]) if len(t_s) else 0.0
    segments = []
    for t0, t1, mass in schedule_segments(times_s, values_kg, t_end):
        mask = (t_s >= t0 + settle_s) & (t_s < t1)
        segments.append((t0, t1, mass, _rms(err_m[mask]), _max(err_m[mask])))
    return RunMetrics(_rms(err_m), _max(err_m), _rms(err_m[after]), _max(err_m[after]), tuple(segments))


def describe(values: np.ndarray) -> list[float]:
    """`STATS` of the finite values (NaN where there are none)."""
    v = values[np.isfinite(values)]
    if not len(v):
        return [0.0] + [math.nan] * (len(STATS) - 1)
    p05, p50, p95 = np.percentile(v, [5.0, 50.0, 95.0])
    return [float(len(v)), float(v.mean()), float(v.std()), float(v.min()), float(p05), float(p50),
            float(p95), float(v.max())]  # fmt: skip


def bands(err_m: np.ndarray) -> np.ndarray:
    """`PERCENTILES` of the error over the runs at every instant, (5, T); NaN (a diverged run's missing
    samples) left out, an instant with no sample at all NaN."""
    out = np.full((len(PERCENTILES), err_m.shape[1]), math.nan)
    have = np.isfinite(err_m).any(axis=0)
    if have.any():
        out[:, have] = np.nanpercentile(err_m[:, have], PERCENTILES, axis=0)
    return out
