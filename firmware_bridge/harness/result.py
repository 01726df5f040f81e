"""What an in-process run returns: `SimResult` (named arrays and metadata) and its `RunStatus`."""

from __future__ import annotations

import enum
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quav_sitl.contracts.recording import (
    CsvRecordingWriter,
    read_csv_recording,
    read_npz,
    remove_stale_temporaries,
    write_npz_atomic,
)


class RunStatus(enum.Enum):
    COMPLETED = "completed"
    DIVERGED = "diverged"  # the state became non-finite or left a 1000 km box


VECTOR_COLUMNS = frozenset({
    "pos_enu_m",
    "vel_enu_mps",
    "ref_enu_m",
    "err_enu_m",
    "euler_rad",
    "euler_cmd_rad",
    "u2_nm",
    "torque_flu_nm",
    "d_hat_f_n",
    "sigma1",
    "sigma2",
    "true_d_f_n",
    "true_d_tau_nm",
})  # fmt: skip


@dataclass(frozen=True)
class SimResult:
    """A run: named arrays (one row per recorded tick, vectors as (N, 3)) and metadata.

    Arrays: t_s, t_us, pos_enu_m, vel_enu_mps, ref_enu_m, err_enu_m, err_norm_m, euler_rad,
    euler_cmd_rad, u1_n, u2_nm, torque_flu_nm, mass_hat_kg, d_hat_f_n, sigma1, sigma2, motor_cmd (N, n;
    empty columns in paper mode), thrust_saturated, armed, true_mass_kg, true_d_f_n, true_d_tau_nm.
    Metadata: scenario, controller, mode, seed, rates, status, saturation counts, wall time …
    """

    arrays: Mapping[str, np.ndarray]
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __getattr__(self, name: str) -> np.ndarray:
        arrays = object.__getattribute__(self, "arrays")
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)

    @property
    def status(self) -> RunStatus:
        return RunStatus(self.metadata["status"])

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write ``.npz`` (atomic; docs/design.md §7) or ``.csv`` (vectors flattened as name_0, name_1, …)."""
        path = Path(path)
        if path.suffix == ".npz":
            write_npz_atomic(path, dict(self.arrays), dict(self.metadata))
        elif path.suffix == ".csv":
            columns: list[str] = []
            blocks: list[np.ndarray] = []
            for name, arr in self.arrays.items():
                if arr.ndim == 2:
                    columns.extend(f"{name}_{i}" for i in range(arr.shape[1]))
                    blocks.extend(arr[:, i] for i in range(arr.shape[1]))
                else:
                    columns.append(name)
                    blocks.append(arr)
            tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
            tmp.unlink(missing_ok=True)
            meta = json.loads(json.dumps(dict(self.metadata)))
            try:
                with CsvRecordingWriter(tmp, columns, metadata=meta, flush_every=5000) as writer:
                    for k in range(len(self.arrays["t_s"])):
                        writer.write_row([b[k].item() for b in blocks])
                os.replace(tmp, path)
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            remove_stale_temporaries(path)
        else:
            raise ValueError(f"output must end in .npz or .csv, got '{path.name}'")
        return path

    @staticmethod
    def load(path: str | os.PathLike[str]) -> SimResult:
        path = Path(path)
        if path.suffix == ".npz":
            arrays, meta = read_npz(path)
            return SimResult(arrays=arrays, metadata=meta)
        rec = read_csv_recording(path)
        cols = rec.data
        arrays: dict[str, np.ndarray] = {}
        for name in list(cols):
            base, _, idx = name.rpartition("_")
            if base and idx.isdigit() and f"{base}_0" in cols:
                if base not in arrays:
                    n = sum(
                        1 for c in cols if c.rpartition("_")[0] == base and c.rpartition("_")[2].isdigit()
                    )
                    arrays[base] = np.column_stack([cols[f"{base}_{i}"] for i in range(n)])
            else:
                arrays[name] = cols[name]
        return SimResult(arrays=arrays, metadata=dict(rec.metadata))
