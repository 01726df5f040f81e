"""`quav train` end to end on a tiny synthetic dataset, and its configuration."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from predictor_service import train
from predictor_service.artifacts import load_artifact
from predictor_service.synthetic import write_synthetic_dataset
from quav_sitl.contracts.config import ConfigError
from quav_sitl.tools.options import add_common_arguments, build_config


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quav train")
    add_common_arguments(parser, instance=False, duration=False, zenoh=False)
    train.add_arguments(parser)
    return parser


def test_command_line_builds_the_config(tmp_path: Path) -> None:
    args = _parser().parse_args(
        ["--data", "a.csv", "--data", "b", "--out", str(tmp_path), "--budget-s", "30", "--seed", "4",
         "--particles", "3", "--iterations", "2", "--set", "horizon_s=0.5", "--no-progress"]
    )  # fmt: skip
    config = build_config(train.TrainConfig, args)
    assert config.data == ("a.csv", "b")
    assert (config.budget_s, config.seed, config.particles, config.iterations) == (30.0, 4, 3, 2)
    assert (config.horizon_s, config.progress) == (0.5, False)
    assert config.highway is True  # the searched LSTMs have the AR highway unless told otherwise
    off = build_config(train.TrainConfig, _parser().parse_args(["--data", "a.csv", "--set", "highway=false"]))
    assert off.highway is False


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([], "command line: key 'data': give at least one recording (--data FILE)"),
        (["--data", "x", "--particles", "0"], "command line: key 'particles': must be >= 1, got 0"),
        (
            ["--data", "x", "--set", "feature_sets=['gps']"],
            "command line: key 'feature_sets[0]': must be one of err_norm, err, err_vel, err_mass, err_adaptive, err_tilt, err_tilt_smc, got 'gps'",
        ),
    ],
)
def test_bad_config_messages(argv: list[str], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        build_config(train.TrainConfig, _parser().parse_args(argv))
    assert str(info.value) == message


def test_bad_data_is_a_clean_failure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = train.TrainConfig(
        data=(str(tmp_path / "missing.csv"),), out=str(tmp_path / "out"), progress=False
    )
    assert train.main(config) == 1
    assert f"{tmp_path / 'missing.csv'}: no such file or directory" in capsys.readouterr().err


def test_importing_train_does_not_import_torch() -> None:
    code = "import sys, predictor_service.train; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.slow
def test_quav_train_end_to_end(tmp_path: Path) -> None:
    data = write_synthetic_dataset(tmp_path / "syn.csv", flights=3, duration_s=12.0, seed=1)
    out = tmp_path / "run"
    args = _parser().parse_args(
        ["--data", str(data), "--out", str(out), "--budget-s", "4", "--particles", "2", "--iterations", "2",
         "--set", "horizon_s=0.2", "--set", "windows_per_epoch=64", "--no-progress"]
    )  # fmt: skip
    assert train.run(args) == 0
    for name in ("report.json", "report.md", "model/card.json", "model/model.safetensors", "fig17_linear_fit.png",
                 "fig18_train_fit.png", "fig19_train_error.png", "fig20_test_fit.png", "fig21_test_error.png",
                 "search_convergence.png"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    report = json.loads((out / "report.json").read_text())
    assert [s["name"] for s in report["splits"]] == ["paper", "held-out"]
    for split in report["splits"]:
        names = [m["name"] for m in split["models"]]
        assert names == ["persistence", "linear-ar", "lstm-default", "pso-lstm", "random-lstm"]
        for model in split["models"]:
            for part in ("train", "test"):
                assert set(model[part]) >= {"mae", "rmse", "mape", "mase", "n"}
    assert report["search"]["random"]["evaluations"] == report["search"]["pso"]["evaluations"] >= 1
    hyper = {
        m["name"]: m["hyper_parameters"]["highway"]
        for m in report["splits"][0]["models"]
        if "hyper_parameters" in m
    }
    assert hyper == {"lstm-default": False, "pso-lstm": True, "random-lstm": True}
    assert report["horizon"] == 10
    md = (out / "report.md").read_text()
    assert "| pso-lstm | test |" in md and "## held-out split" in md
    artifact = load_artifact(out / "model")
    assert artifact.card["dataset"]["sha256"] == report["dataset"]["sha256"]
    assert artifact.card["metrics"]["test"]["paper"]["rmse"] == pytest.approx(
        next(m for m in report["splits"][0]["models"] if m["name"] == "pso-lstm")["test"]["rmse"]
    )


def test_too_short_flights_are_a_clean_failure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = write_synthetic_dataset(tmp_path / "short.csv", flights=2, duration_s=3.0, seed=0)
    config = train.TrainConfig(data=(str(data),), out=str(tmp_path / "out"), progress=False)
    assert train.main(config) == 1
    assert (
        "the flights are too short: the validation slice has no complete window (a window needs 100 samples "
        "of history and 50 samples ahead)"
    ) in capsys.readouterr().err


@pytest.mark.slow
def test_quav_train_on_a_single_flight_reports_the_paper_split_only(tmp_path: Path) -> None:
    data = write_synthetic_dataset(tmp_path / "one.csv", flights=1, duration_s=16.0, seed=2)
    config = train.TrainConfig(
        data=(str(data),), out=str(tmp_path / "run"), budget_s=2.0, particles=2, iterations=1, horizon_s=0.2,
        windows_per_epoch=32, progress=False, plots=False,
    )  # fmt: skip
    assert train.main(config) == 0
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert [s["name"] for s in report["splits"]] == ["paper"]
    assert list(report["targets"]) == ["paper"]
    assert not list((tmp_path / "run").glob("*.png"))
