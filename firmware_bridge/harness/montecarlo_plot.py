"""`quav montecarlo`'s figure: error percentile bands over time, and the distribution of the steady-state
RMS error per mass segment (matplotlib, Agg, written whole or not at all)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from firmware_bridge.harness.montecarlo_stats import PERCENTILES


def plot(
    path: Path,
    *,
    band_t_s: np.ndarray,
    band_err_m: np.ndarray,
    segment_rms_m: np.ndarray,
    segment_labels: Sequence[str],
    step_times_s: Sequence[float],
    title: str,
) -> Path:
    """Write the PNG: left, ‖P − P_d‖'s 5–95 % and 25–75 % bands and median over the runs (cm); right, a
    violin of each mass segment's steady-state RMS over the runs (cm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [2, 1]})
    try:
        cm = 100.0 * band_err_m
        lo, q1, med, q3, hi = (cm[PERCENTILES.index(p)] for p in PERCENTILES)
        ax1.fill_between(band_t_s, lo, hi, alpha=0.25, color="C0", lw=0, label="5–95 %")
        ax1.fill_between(band_t_s, q1, q3, alpha=0.45, color="C0", lw=0, label="25–75 %")
        ax1.plot(band_t_s, med, color="C0", lw=1.2, label="median")
        for t in step_times_s:
            ax1.axvline(t, color="0.5", lw=0.8, ls="--")
        ax1.set_xlabel("t (s)")
        ax1.set_ylabel("‖P − P_d‖ (cm)")
        ax1.set_title("tracking error over the runs")
        ax1.legend(loc="upper right", fontsize=8)
        ax1.grid(alpha=0.3)
        data, labels = [], []
        for k, label in enumerate(segment_labels):
            v = 100.0 * segment_rms_m[:, k]
            v = v[np.isfinite(v)]
            if len(v):
                data.append(v)
                labels.append(label)
        if data:
            positions = list(range(1, len(data) + 1))
            ax2.violinplot(data, positions=positions, showmedians=True, showextrema=True)
            ax2.set_xticks(positions, labels, fontsize=8)
        ax2.set_ylabel("steady-state RMS (cm)")
        ax2.set_title("per mass segment")
        ax2.grid(alpha=0.3, axis="y")
        fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.png")
        try:
            fig.savefig(tmp, dpi=120)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    finally:
        plt.close(fig)
    return path
