"""Datasets: loading, splits, windows that never cross a flight, and a fitness that never reads the test part."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from predictor_service import data
from predictor_service.lstm import SearchedLstm
from predictor_service.model import HyperParams
from predictor_service.pso import Dimension, PsoOptions
from predictor_service.synthetic import write_synthetic_dataset
from quav_sitl.contracts import schema
from quav_sitl.contracts.recording import CsvRecordingWriter

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_dataset(
        tmp_path_factory.mktemp("d") / "syn.csv", flights=3, duration_s=12.0, seed=3
    )


def test_load_flights_one_per_run_sorted_at_50_hz(dataset: Path) -> None:
    flights, dt_s = data.load_flights([dataset])
    assert dt_s == pytest.approx(0.02)
    assert [f.key for f in flights] == [(1, 1, 0), (1, 2, 0), (1, 3, 0)]
    assert all(len(f) == 600 for f in flights)
    assert all(np.all(np.diff(f.t_s) > 0) for f in flights)
    assert set(data.FEATURE_SETS["err_vel"]) <= set(flights[0].columns)


def _write(path: Path, rows: list[dict]) -> Path:
    columns = schema.columns(schema.Telemetry)
    with CsvRecordingWriter(path, columns, metadata={}) as w:
        for r in rows:
            w.write_row([r.get(c) for c in columns])
    return path


def test_gaps_cut_segments_and_rows_without_target_are_dropped(tmp_path: Path) -> None:
    times = [*range(0, 10), *range(15, 25)]  # a gap of 5 samples
    rows = [{"vehicle": 2, "run_id": 9, "t_us": k * 20000, "err_norm_m": 0.1 * k} for k in times]
    rows.insert(3, {"vehicle": 2, "run_id": 9, "t_us": 999_999_999})  # a truth-only row: no target
    flights, _ = data.load_flights([_write(tmp_path / "g.csv", rows)])
    assert [(f.key, len(f)) for f in flights] == [((2, 9, 0), 10), ((2, 9, 1), 10)]


def test_a_file_with_another_rate_is_refused(tmp_path: Path) -> None:
    a = _write(
        tmp_path / "a.csv",
        [{"vehicle": 1, "run_id": 1, "t_us": k * 20000, "err_norm_m": 0.0} for k in range(9)],
    )
    b = _write(
        tmp_path / "b.csv",
        [{"vehicle": 1, "run_id": 2, "t_us": k * 10000, "err_norm_m": 0.0} for k in range(9)],
    )
    c = _write(
        tmp_path / "c.csv",
        [{"vehicle": 1, "run_id": 3, "t_us": k * 20000, "err_norm_m": 0.0} for k in range(9)],
    )
    with pytest.raises(ValueError) as info:
        data.load_flights([a, b, c])
    assert (
        str(info.value) == f"{b}: flight (vehicle 1, run 2) is sampled every 0.01 s, the others every 0.02 s"
    )


def test_missing_path_message(tmp_path: Path) -> None:
    with pytest.raises(ValueError) as info:
        data.load_flights([tmp_path / "nope.csv"])
    assert str(info.value) == f"{tmp_path / 'nope.csv'}: no such file or directory"


def test_paper_split_is_chronological_70_30_per_flight(dataset: Path) -> None:
    flights, _ = data.load_flights([dataset])
    split = data.paper_split(flights)
    for flight, train, test in zip(flights, split.train, split.test, strict=True):
        assert len(train) == 420 and test.score_from == 420
        np.testing.assert_array_equal(train.target, flight.columns["err_norm_m"][:420])
        np.testing.assert_array_equal(test.scored_target, flight.columns["err_norm_m"][420:])


def test_holdout_split_holds_out_whole_flights(dataset: Path) -> None:
    flights, _ = data.load_flights([dataset])
    split = data.holdout_split(flights, holdout_fraction=0.3, rng=np.random.default_rng(0))
    assert split is not None
    assert {s.key for s in split.train}.isdisjoint({s.key for s in split.test})
    assert len(split.test) == 1 and len(split.train) == 2
    assert all(s.score_from == 0 and len(s) == 600 for s in split.test)
    assert data.holdout_split(flights[:1], rng=np.random.default_rng(0)) is None


def test_validation_slice_is_the_time_ordered_end_of_training(dataset: Path) -> None:
    flights, _ = data.load_flights([dataset])
    train = data.paper_split(flights).train
    fit, val = data.validation_split(train, fraction=0.2)
    for t, f, v in zip(train, fit, val, strict=True):
        assert len(f) == 336 and v.score_from == 336 and len(v) == len(t) == 420


def test_no_window_crosses_a_flight_boundary(dataset: Path) -> None:
    flights, _ = data.load_flights([dataset])
    split = data.paper_split(flights)
    for series in (split.train, split.test):
        w = data.WindowSet.build(series, features=data.FEATURE_SETS["err"], lookback=40, horizon=25)
        assert len(w) > 0
        inputs, targets = w.input_rows(), w.target_rows()
        owner = w.row_series[w.origins]
        assert np.all(w.row_series[inputs] == owner[:, None])
        assert np.all(w.row_series[targets] == owner[:, None])
        starts = np.concatenate([[0], np.cumsum([len(s) for s in series])[:-1]])
        for k, s in enumerate(series):
            local = targets[owner == k] - starts[k]
            assert local.min() >= s.score_from  # targets only from the scored part
            assert local.max() == len(s) - 1  # and up to the end of the flight
    # every origin of the test part is present: 180 scored samples, horizon 25 -> 156 windows per flight
    w = data.WindowSet.build(split.test, features=("err_norm_m",), lookback=40, horizon=25)
    assert len(w) == 3 * (180 - 25 + 1)


def _with_nan_test_part(flights: list[data.Flight], train_fraction: float) -> list[data.Flight]:
    out = []
    for f in flights:
        n_train = round(train_fraction * len(f))
        cols = {k: v.copy() for k, v in f.columns.items()}
        for v in cols.values():
            v[n_train:] = np.nan
        out.append(data.Flight(f.vehicle, f.run_id, f.segment, f.source, f.t_s, cols))
    return out


@pytest.mark.parametrize("method", ["pso", "random"])
def test_fitness_never_reads_the_test_part(dataset: Path, method: str) -> None:
    flights, _ = data.load_flights([dataset])
    space = (
        Dimension("hidden_size", 8, 12, kind="int"),
        Dimension("lookback", 10, 30, kind="int"),
        Dimension("features", 0, 1, kind="int"),
    )
    base = HyperParams(epochs=2, windows_per_epoch=64, batch_size=32)

    def fitness_values(fl: list[data.Flight]) -> list[float]:
        split = data.paper_split(fl, train_fraction=0.7)
        searcher = SearchedLstm(
            method=method, rng=np.random.default_rng(5), options=PsoOptions(particles=2, iterations=2),
            candidates=3, feature_sets=("err_norm", "err"), base=base, space=space,
        )  # fmt: skip
        result = searcher.search(split.train, horizon=10)
        return [t.fitness for t in result.trials]

    clean = fitness_values(flights)
    poisoned = fitness_values(_with_nan_test_part(flights, 0.7))
    assert all(np.isfinite(clean))
    assert clean == poisoned
