"""Datasets for the predictor: recordings → flights → splits → windows (docs/design.md §7, §8).

- A dataset is one or more recordings (or directories of them) in the shared column schema: CSV
  (`quav dataset`, `quav record`, `quav simulate --out X.csv`) or NPZ (`quav simulate --out X.npz`).
  One flight = one (vehicle, run_id); its rows are sorted by ``t_us``. A `quav simulate` run has no
  ``vehicle``/``run_id`` columns: it is one flight, vehicle 0, run_id = its file's place in the file
  list (1, 2, …). Rows whose target or any available
  feature column is not finite (e.g. a joined file's truth-only rows) are dropped, and a flight is cut
  into segments where samples are missing (a gap longer than 1.5 sample intervals), so a window never
  spans a gap. Every flight must share one sample interval (50 Hz for `quav dataset` and `quav record`).
  With ``max_target``, a flight ends at its first sample whose target exceeds it (the vehicle is lost:
  an ``alert-ramp`` flight's error grows to ~1 km, which would dominate every fit and every metric).
- The target is ``err_norm_m`` (‖P − P_d‖ from the controller's estimate); it is always input feature 0.
  Features are recording columns or derived from them (`features.DERIVED`, computed here when loading).
- Splits (`Split`): `paper_split` cuts every flight chronologically (first 70 % train, last 30 % test);
  `holdout_split` holds out whole flights. The training part never contains a test sample; a test part
  may carry the samples just before it as input context (``score_from``), as a forecaster running
  online has them, but only samples from ``score_from`` on are ever forecast targets.
- `validation_split` takes the last part of every training series (time-ordered) for the PSO fitness.
- `WindowSet` concatenates series and indexes windows by their origin t (the last input sample):
  inputs ``t-L+1 .. t`` and targets ``t+1 .. t+H`` always lie inside one series.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from predictor_service.features import DERIVED
from quav_sitl.contracts.recording import read_csv_recording, read_npz

__all__ = [
    "FEATURE_SETS",
    "MAX_LOOKBACK",
    "TARGET",
    "Flight",
    "Series",
    "Split",
    "WindowSet",
    "dataset_files",
    "dataset_hash",
    "derive_features",
    "holdout_split",
    "load_flights",
    "paper_split",
    "read_recording",
    "validation_split",
]

TARGET = "err_norm_m"
MAX_LOOKBACK = 100  # docs/design.md §8's upper bound; evaluation origins start here for every model
FEATURE_SETS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "err_norm": (TARGET,),
        "err": (TARGET, "err_enu_m_0", "err_enu_m_1", "err_enu_m_2"),
        "err_vel": (
            TARGET, "err_enu_m_0", "err_enu_m_1", "err_enu_m_2", "vel_enu_mps_0", "vel_enu_mps_1",
            "vel_enu_mps_2",
        ),
        "err_mass": (TARGET, "err_enu_m_0", "err_enu_m_1", "err_enu_m_2", "mass_hat_kg", "u1_n"),
        # the controller's internal state as well: the commanded tilt and the adaptive disturbance
        # estimate d̂_F grow for seconds before the tilt saturates and the error runs away (alert-ramp)
        "err_adaptive": (
            TARGET, "err_enu_m_0", "err_enu_m_1", "err_enu_m_2", "vel_enu_mps_0", "vel_enu_mps_1",
            "vel_enu_mps_2", "euler_cmd_rad_0", "euler_cmd_rad_1", "d_hat_f_n_0", "d_hat_f_n_1",
            "d_hat_f_n_2", "mass_hat_kg", "u1_n",
        ),
        # magnitudes that do not depend on the heading of a lateral disturbance, from fields every
        # controller publishes (the PID and SE(3) controllers have no mass_hat_kg or d_hat_f_n) ...
        "err_tilt": (
            TARGET, "err_h_m", "err_enu_m_2", "vel_h_mps", "vel_enu_mps_2", "tilt_cmd_rad", "u1_n",
        ),
        # ... and with the SMC's adaptive estimates as well
        "err_tilt_smc": (
            TARGET, "err_h_m", "err_enu_m_2", "vel_h_mps", "vel_enu_mps_2", "tilt_cmd_rad", "d_hat_f_h_n",
            "d_hat_f_n_2", "mass_hat_kg", "u1_n",
        ),
    }
)  # fmt: skip
_ALL_FEATURES = tuple(dict.fromkeys(c for cols in FEATURE_SETS.values() for c in cols))
_RAW_COLUMNS = tuple(
    dict.fromkeys(i for c in _ALL_FEATURES for i in (DERIVED[c].inputs if c in DERIVED else (c,)))
)


def derive_features(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``cols`` (recording columns as arrays; updated in place) plus every derived feature of the feature
    sets whose inputs it has."""
    for name, derived in DERIVED.items():
        if name in _ALL_FEATURES and all(i in cols for i in derived.inputs):
            cols[name] = derived.on_arrays(*(cols[i] for i in derived.inputs))
    return cols


@dataclass(frozen=True, eq=False)
class Flight:
    """One contiguous segment of one flight: equal-length numeric columns, sorted in time."""

    vehicle: int
    run_id: int
    segment: int
    source: str
    t_s: np.ndarray
    columns: Mapping[str, np.ndarray]
    # the data check: the flight's largest target before any cut, and the samples cut by max_target
    peak_target: float = math.nan
    cut_samples: int = 0
    # the flight's variant in its file's metadata (`quav dataset`: scenario, variant, seed, overrides)
    variant: Mapping[str, object] | None = None

    @property
    def name(self) -> str:
        return f"v{self.vehicle}/run{self.run_id}"

    @property
    def key(self) -> tuple[int, int, int]:
        return (self.vehicle, self.run_id, self.segment)

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True, eq=False)
class Series:
    """A stretch of one flight; windows forecast only targets at index >= ``score_from``."""

    key: tuple[int, int, int]
    columns: Mapping[str, np.ndarray]
    score_from: int = 0

    def __len__(self) -> int:
        return len(self.columns[TARGET])

    @property
    def target(self) -> np.ndarray:
        return self.columns[TARGET]

    @property
    def scored_target(self) -> np.ndarray:
        return self.columns[TARGET][self.score_from :]

    def matrix(self, features: Sequence[str]) -> np.ndarray:
        missing = [f for f in features if f not in self.columns]
        if missing:
            raise ValueError(f"flight {self.key}: the dataset has no column {', '.join(missing)}")
        return np.stack([self.columns[f] for f in features], axis=1)

    def sliced(self, stop: int, *, score_from: int = 0) -> Series:
        return Series(self.key, {k: v[:stop].copy() for k, v in self.columns.items()}, score_from)


@dataclass(frozen=True)
class Split:
    name: str
    train: tuple[Series, ...]
    test: tuple[Series, ...]
    description: str = ""


RECORDING_SUFFIXES = (".csv", ".npz")


def dataset_files(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """The recordings named by ``paths`` (directories expand to their ``*.csv`` and ``*.npz``, sorted)."""
    files: list[Path] = []
    for item in paths:
        path = Path(item)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.suffix in RECORDING_SUFFIXES and p.is_file())
            if not found:
                raise ValueError(f"{path}: no .csv or .npz recordings in this directory")
            files.extend(found)
        elif path.is_file():
            if path.suffix not in RECORDING_SUFFIXES:
                raise ValueError(f"{path}: not a recording (a .csv or .npz file)")
            files.append(path)
        else:
            raise ValueError(f"{path}: no such file or directory")
    if not files:
        raise ValueError("no dataset files given")
    return files


def dataset_hash(files: Sequence[Path]) -> str:
    """sha256 over the files' names and bytes, in the given order."""
    digest = hashlib.sha256()
    for path in files:
        digest.update(path.name.encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def _segments(t_us: np.ndarray, dt_us: float) -> list[slice]:
    breaks = np.nonzero(np.diff(t_us) > 1.5 * dt_us)[0] + 1
    edges = [0, *breaks.tolist(), len(t_us)]
    return [slice(a, b) for a, b in itertools.pairwise(edges)]


def read_recording(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """(columns, metadata) of a CSV or NPZ recording; an NPZ run's vectors become ``name_0, name_1, …``."""
    if path.suffix == ".npz":
        arrays, metadata = read_npz(path)
        cols: dict[str, np.ndarray] = {}
        for name, arr in arrays.items():
            if arr.ndim == 2:
                cols.update({f"{name}_{i}": arr[:, i] for i in range(arr.shape[1])})
            elif arr.ndim == 1:
                cols[name] = arr
        return cols, metadata
    rec = read_csv_recording(path)
    return dict(rec.data), dict(rec.metadata)


def _variants(metadata: Mapping) -> dict[tuple[int, int], dict]:
    """(vehicle, run_id) -> that flight's variant, from a `quav dataset` file's metadata."""
    out: dict[tuple[int, int], dict] = {}
    for entry in metadata.get("flights", []) if isinstance(metadata.get("flights"), list) else []:
        if isinstance(entry, dict) and "run_id" in entry:
            key = (int(entry.get("vehicle", 1)), int(entry["run_id"]))
            out[key] = {k: v for k, v in entry.items() if k not in ("run_id", "vehicle")}
    return out


def load_flights(
    paths: Iterable[str | os.PathLike[str]], *, min_samples: int = 2, max_target: float | None = None
) -> tuple[list[Flight], float]:
    """Read the recordings; returns the flight segments (in file order) and the sample interval in s.

    With ``max_target``, each flight is cut after its first sample whose target exceeds it.
    """
    if max_target is not None and not max_target > 0:
        raise ValueError(f"max_target must be > 0, got {max_target}")
    files = dataset_files(paths)
    raw: list[tuple[str, int, int, np.ndarray, dict[str, np.ndarray]]] = []
    variants: dict[tuple[str, int, int], dict] = {}
    shared: set[str] | None = None
    for place, path in enumerate(files, start=1):
        data, metadata = read_recording(path)
        for needed in ("t_us", TARGET):
            if needed not in data:
                raise ValueError(f"{path}: not a telemetry recording (no column '{needed}')")
        if "vehicle" not in data and "run_id" not in data:  # a `quav simulate` run: one flight
            n = len(data["t_us"])
            data["vehicle"] = np.zeros(n)
            data["run_id"] = np.full(n, float(place))
        for needed in ("vehicle", "run_id"):
            if needed not in data:
                raise ValueError(f"{path}: not a telemetry recording (no column '{needed}')")
        present = {c for c in _RAW_COLUMNS if c in data} | {TARGET}
        present |= {n for n, d in DERIVED.items() if n in _ALL_FEATURES and set(d.inputs) <= present}
        shared = present if shared is None else shared & present
        vehicle = np.asarray(data["vehicle"], dtype=np.float64)
        run_id = np.asarray(data["run_id"], dtype=np.float64)
        t_all = np.asarray(data["t_us"], dtype=np.float64)
        ok = np.isfinite(vehicle) & np.isfinite(run_id) & np.isfinite(t_all)
        file_variants = _variants(metadata)
        for v, r in sorted({(int(a), int(b)) for a, b in zip(vehicle[ok], run_id[ok], strict=True)}):
            rows = ok & (vehicle == v) & (run_id == r)
            cols = {c: np.asarray(data[c], dtype=np.float64)[rows] for c in present if c in data}
            cols = derive_features(cols)
            raw.append((str(path), v, r, t_all[rows], cols))
            if (v, r) in file_variants:
                variants[(str(path), v, r)] = file_variants[(v, r)]
    assert shared is not None
    for *_, cols in raw:  # a feature column is usable if finite wherever the target is
        has_target = np.isfinite(cols[TARGET])
        shared = {c for c in shared if np.all(np.isfinite(cols[c][has_target]))}
    seen: set[tuple[int, int]] = set()
    flights: list[Flight] = []
    intervals: list[float] = []
    staged: list[tuple[str, int, int, np.ndarray, dict[str, np.ndarray], float, int]] = []
    for source, v, r, t_us, cols in raw:
        if (v, r) in seen:
            raise ValueError(f"{source}: flight (vehicle {v}, run {r}) also appears in an earlier file")
        seen.add((v, r))
        cols = {c: cols[c] for c in sorted(shared)}
        finite = np.isfinite(cols[TARGET])
        order = np.argsort(t_us[finite], kind="stable")
        t_sorted = t_us[finite][order]
        if np.any(np.diff(t_sorted) == 0):
            raise ValueError(f"{source}: flight (vehicle {v}, run {r}) has two samples with the same t_us")
        cols = {c: a[finite][order] for c, a in cols.items()}
        peak = float(np.max(cols[TARGET])) if len(t_sorted) else math.nan
        cut = 0
        if max_target is not None and np.any(cols[TARGET] > max_target):
            end = int(np.argmax(cols[TARGET] > max_target)) + 1
            cut = len(t_sorted) - end
            t_sorted = t_sorted[:end]
            cols = {c: a[:end] for c, a in cols.items()}
        if len(t_sorted) >= 2:
            intervals.append(float(np.median(np.diff(t_sorted))))
        staged.append((source, v, r, t_sorted, cols, peak, cut))
    if not intervals:
        raise ValueError("the dataset has no flight with two or more valid samples")
    dt_us = float(np.median(intervals))
    for source, v, r, t_us, cols, peak, cut in staged:
        if len(t_us) >= 2 and abs(float(np.median(np.diff(t_us))) - dt_us) > 0.01 * dt_us:
            raise ValueError(
                f"{source}: flight (vehicle {v}, run {r}) is sampled every "
                f"{np.median(np.diff(t_us)) / 1e6:g} s, the others every {dt_us / 1e6:g} s"
            )
        for k, part in enumerate(_segments(t_us, dt_us)):
            if part.stop - part.start >= min_samples:
                flights.append(
                    Flight(
                        v, r, k, source, t_us[part] / 1e6, {c: a[part] for c, a in cols.items()},
                        peak_target=peak, cut_samples=cut, variant=variants.get((source, v, r)),
                    )
                )  # fmt: skip
    if not flights:
        raise ValueError(f"the dataset has no flight segment of at least {min_samples} samples")
    return flights, dt_us / 1e6


def _as_series(flight: Flight) -> Series:
    return Series(flight.key, dict(flight.columns), 0)


def paper_split(flights: Sequence[Flight], *, train_fraction: float = 0.7) -> Split:
    """Per flight, the first ``train_fraction`` trains and the rest tests (docs/design.md §3 item 15)."""
    if not 0 < train_fraction < 1:
        raise ValueError(f"train_fraction must be in (0, 1), got {train_fraction}")
    train: list[Series] = []
    test: list[Series] = []
    for flight in flights:
        n_train = round(train_fraction * len(flight))
        series = _as_series(flight)
        train.append(series.sliced(n_train))
        test.append(Series(flight.key, {k: v.copy() for k, v in flight.columns.items()}, n_train))
    return Split(
        "paper",
        tuple(train),
        tuple(test),
        f"every flight: first {train_fraction:.0%} train, last {1 - train_fraction:.0%} test",
    )


def holdout_split(
    flights: Sequence[Flight], *, holdout_fraction: float = 0.3, rng: np.random.Generator
) -> Split | None:
    """Whole flights held out (all segments of a flight together); None with fewer than two flights."""
    keys = sorted({(f.vehicle, f.run_id) for f in flights})
    if len(keys) < 2:
        return None
    if not 0 < holdout_fraction < 1:
        raise ValueError(f"holdout_fraction must be in (0, 1), got {holdout_fraction}")
    n_out = min(len(keys) - 1, max(1, round(holdout_fraction * len(keys))))
    held = {keys[i] for i in rng.permutation(len(keys))[:n_out]}
    train = tuple(_as_series(f) for f in flights if (f.vehicle, f.run_id) not in held)
    test = tuple(_as_series(f) for f in flights if (f.vehicle, f.run_id) in held)
    names = ", ".join(f"v{v}/run{r}" for v, r in sorted(held))
    return Split("held-out", train, test, f"{n_out} of {len(keys)} whole flights held out: {names}")


def validation_split(train: Sequence[Series], *, fraction: float = 0.2) -> tuple[list[Series], list[Series]]:
    """(fit, validation): per training series, the last ``fraction`` (in time) validates."""
    if not 0 < fraction < 1:
        raise ValueError(f"validation fraction must be in (0, 1), got {fraction}")
    fit: list[Series] = []
    val: list[Series] = []
    for series in train:
        n_fit = round((1 - fraction) * len(series))
        fit.append(series.sliced(n_fit))
        val.append(series.sliced(len(series), score_from=n_fit))
    return fit, val


@dataclass(frozen=True, eq=False)
class WindowSet:
    """Windows over several series, concatenated; ``origins`` index the last input sample of each."""

    features: np.ndarray  # (M, F) float32, the series one after another
    target: np.ndarray  # (M,) float64
    row_series: np.ndarray  # (M,) which series each row came from
    origins: np.ndarray  # (N,) int64 global row index of each window's origin
    lookback: int
    horizon: int
    feature_names: tuple[str, ...] = field(default=())

    @classmethod
    def build(
        cls,
        series: Sequence[Series],
        *,
        features: Sequence[str],
        lookback: int,
        horizon: int,
        min_origin: int = 0,
    ) -> WindowSet:
        """Every window whose inputs and targets lie in one series and whose targets are scored.

        Origins t satisfy ``t >= lookback-1``, ``t >= score_from-1``, ``t >= min_origin`` and
        ``t + horizon <= len-1``.
        """
        if lookback < 1 or horizon < 1:
            raise ValueError(f"lookback and horizon must be >= 1, got {lookback}, {horizon}")
        mats, targets, rows, origins = [], [], [], []
        offset = 0
        for k, s in enumerate(series):
            n = len(s)
            first = max(lookback - 1, s.score_from - 1, min_origin)
            last = n - 1 - horizon
            mats.append(s.matrix(features).astype(np.float32))
            targets.append(np.asarray(s.target, dtype=np.float64))
            rows.append(np.full(n, k, dtype=np.int64))
            if last >= first:
                origins.append(np.arange(first, last + 1, dtype=np.int64) + offset)
            offset += n
        if not mats:
            raise ValueError("no series to make windows from")
        return cls(
            np.concatenate(mats),
            np.concatenate(targets),
            np.concatenate(rows),
            np.concatenate(origins) if origins else np.zeros(0, dtype=np.int64),
            lookback,
            horizon,
            tuple(features),
        )

    def __len__(self) -> int:
        return len(self.origins)

    def input_rows(self, index: np.ndarray | None = None) -> np.ndarray:
        o = self.origins if index is None else self.origins[index]
        return o[:, None] + np.arange(-self.lookback + 1, 1)

    def target_rows(self, index: np.ndarray | None = None) -> np.ndarray:
        o = self.origins if index is None else self.origins[index]
        return o[:, None] + np.arange(1, self.horizon + 1)

    def x(self, index: np.ndarray | None = None) -> np.ndarray:
        """(N, lookback, F) float32 inputs."""
        return self.features[self.input_rows(index)]

    def y(self, index: np.ndarray | None = None) -> np.ndarray:
        """(N, horizon) float64 targets."""
        return self.target[self.target_rows(index)]
