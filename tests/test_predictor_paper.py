"""The paper's prediction study from the paper's own flight (issue 19 item 4), and `quav train` on the
files `quav simulate` writes (CSV and NPZ)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from firmware_bridge.harness.simulate import simulate
from predictor_service import data, train
from predictor_service.paper_prediction import CAPTIONS, MODELS, run_paper_prediction


@pytest.fixture(scope="module")
def paper_flight(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("paper")
    result = simulate("paper-time-varying", controller="smc")
    return {"npz": result.save(root / "paper.npz"), "csv": result.save(root / "paper.csv")}


def test_simulate_csv_and_npz_load_as_the_same_one_flight(tmp_path: Path) -> None:
    result = simulate("paper-time-varying", controller="smc", duration_s=10.0)
    (a,), dt_a = data.load_flights([result.save(tmp_path / "short.npz")])
    (b,), dt_b = data.load_flights([result.save(tmp_path / "short.csv")])
    assert (a.vehicle, a.run_id, dt_a) == (b.vehicle, b.run_id, dt_b) == (0, 1, pytest.approx(0.002))
    assert a.columns.keys() == b.columns.keys() >= set(data.FEATURE_SETS["err_tilt"])
    for name in a.columns:
        np.testing.assert_array_equal(a.columns[name], b.columns[name])
    assert len(a) == 5000  # 10 s at 500 Hz


@pytest.mark.slow
def test_quav_train_takes_a_simulate_run(paper_flight: dict[str, Path], tmp_path: Path) -> None:
    config = train.TrainConfig(
        data=(str(paper_flight["npz"]),), out=str(tmp_path / "run"), particles=2, iterations=1, epochs_max=2,
        horizon_s=0.05, windows_per_epoch=32, progress=False, plots=False,
    )  # fmt: skip
    assert train.main(config) == 0
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert (report["dataset"]["flights"], report["dataset"]["files"], report["horizon"]) == (
        1,
        ["paper.npz"],
        25,
    )
    assert [s["name"] for s in report["splits"]] == ["paper"]


@pytest.mark.slow
def test_the_paper_study_quick(paper_flight: dict[str, Path], tmp_path: Path) -> None:
    start = time.monotonic()
    result = run_paper_prediction(paper_flight["npz"], tmp_path, seed=0, quick=True)
    assert time.monotonic() - start < 30
    assert list(result) == list(MODELS) == ["linear", "lstm", "pso-lstm", "persistence"]
    for scores in result.values():
        assert set(scores) == {"mae", "mape", "rmse"} and all(np.isfinite(list(scores.values())))
    for n in range(17, 22):
        assert (tmp_path / f"fig{n}.png").stat().st_size > 0
    document = json.loads((tmp_path / "prediction_metrics.json").read_text())
    assert document["metrics"]["test"] == result
    assert document["run"]["train_samples"] == 2100 and document["run"]["test_samples"] == 900
    titles = {int(k): v for k, v in document["figure_titles"].items()}
    assert sorted(titles) == [17, 18, 19, 20, 21]
    for n, title in titles.items():
        assert title.startswith(f"Fig. {n}. {CAPTIONS[n]}\n")
    md = (tmp_path / "prediction_metrics.md").read_text()
    # the RMSEs quoted in the titles are the table's
    all_linear = f"{document['metrics']['all']['linear']['rmse']:.4g}"
    assert f"RMSE over all scored samples {all_linear} m" in titles[17]
    assert "| linear | all | " in md and f"| {all_linear} |" in md
    for part, numbers in (("train", (18, 19)), ("test", (20, 21))):
        for name in ("lstm", "pso-lstm"):
            value = f"{document['metrics'][part][name]['rmse']:.4g}"
            assert all(f"{name.upper()} RMSE {value} m" in titles[n] for n in numbers)
            assert f"| {name} | {part} |" in md and f"| {value} |" in md
    # the same recording and seed give the same figures
    again = run_paper_prediction(paper_flight["csv"], tmp_path / "again", seed=0, quick=True)
    assert again == result


def test_the_paper_study_refuses_another_flight(tmp_path: Path) -> None:
    path = simulate("paper-constant", controller="smc", duration_s=2.0).save(tmp_path / "other.npz")
    with pytest.raises(ValueError) as info:
        run_paper_prediction(path, tmp_path / "out", quick=True)
    assert str(info.value) == (
        f"{path}: a 'paper-constant' flight; the paper's prediction study reads the 'paper-time-varying' "
        "flight (quav simulate --scenario paper-time-varying --controller smc --out X.npz)"
    )
