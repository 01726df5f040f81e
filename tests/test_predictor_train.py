"""`quav train` end to end on tiny synthetic datasets, its configuration, its data checks and its
reproducibility (issues 19 and 23)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from predictor_service import train
from predictor_service.artifacts import load_artifact
from predictor_service.predictor import Predictor
from predictor_service.synthetic import write_synthetic_dataset
from quav_sitl.contracts.config import ConfigError
from quav_sitl.tools.options import add_common_arguments, build_config

TINY = ["--particles", "2", "--iterations", "1", "--epochs-max", "2", "--set", "horizon_s=0.2",
        "--set", "windows_per_epoch=64", "--no-progress"]  # fmt: skip


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quav train")
    add_common_arguments(parser, instance=False, duration=False, zenoh=False)
    train.add_arguments(parser)
    return parser


def _errors(capsys: pytest.CaptureFixture[str], level: str = "WARNING") -> list[str]:
    return [
        line.split(f" {level} ", 1)[1]
        for line in capsys.readouterr().err.splitlines()
        if f" {level} " in line
    ]


def test_command_line_builds_the_config(tmp_path: Path) -> None:
    args = _parser().parse_args(
        ["--data", "a.csv", "--data", "b", "--heldout", "h.csv", "--out", str(tmp_path), "--budget-s", "30",
         "--seed", "4", "--seeds", "5", "--particles", "3", "--iterations", "2", "--epochs-max", "12",
         "--final-epochs", "7", "--horizon-s", "0.5", "--max-error-m", "1.5", "--ship-split", "held-out",
         "--no-progress"]
    )  # fmt: skip
    config = build_config(train.TrainConfig, args)
    assert (config.data, config.heldout) == (("a.csv", "b"), ("h.csv",))
    assert (config.budget_s, config.seed, config.seeds, config.particles, config.iterations) == (
        30.0,
        4,
        5,
        3,
        2,
    )
    assert (config.epochs_max, config.final_epochs) == (12, 7)
    assert (config.horizon_s, config.max_error_m, config.ship_split, config.progress) == (
        0.5,
        1.5,
        "held-out",
        False,
    )
    assert config.highway is True  # the searched LSTMs have the AR highway unless told otherwise
    off = build_config(train.TrainConfig, _parser().parse_args(["--data", "a.csv", "--set", "highway=false"]))
    assert off.highway is False


def test_defaults_are_the_shipped_models_horizon_and_no_time_budget() -> None:
    config = build_config(train.TrainConfig, _parser().parse_args(["--data", "a.csv"]))
    assert (config.horizon_s, config.budget_s, config.seeds, config.max_error_m) == (1.5, None, 1, None)
    assert load_artifact(Path(train.__file__).parent / "models" / "default").card[
        "horizon"
    ] * 0.02 == pytest.approx(config.horizon_s)


def test_help_states_each_options_config_default_and_key() -> None:
    """As tests/test_help.py holds the documented commands: every option's help ends with the config's
    default and the key it sets, and states no default by hand elsewhere."""
    import re

    from quav_sitl.tools import cli, options

    notes = re.compile(
        r"(?:default: (?P<default>[^;()]*); )?config key: (?P<key>[\w.]+)(?: = (?P<sets>true|false))?\)$"
    )
    parser = cli.subcommand_parser("train")  # as `quav train --help` shows it
    seen = set()
    for action in parser._actions:
        if not action.option_strings or action.dest in ("help", "config", "overrides"):
            continue
        found = notes.search(action.help or "")
        assert found is not None, action.option_strings
        assert found["key"] == action.dest
        default = options.config_default(train.TrainConfig, found["key"])
        stated = options.render_default(default, found["key"])
        if action.nargs == 0:
            assert found["sets"] == options.render_default(action.const, "")
        elif stated is not None:
            assert found["default"] == stated, action.option_strings
        assert "default" not in (action.help or "")[: found.start()]
        seen.add(action.option_strings[0])
    assert {"--horizon-s", "--max-error-m", "--ship-split", "--heldout", "--seeds", "--epochs-max",
            "--final-epochs", "--budget-s", "--out"} <= seen  # fmt: skip
    text = " ".join(parser.format_help().split())
    assert "(default: 1.5 s; config key: horizon_s)" in text and "(config key: max_error_m)" in text
    assert "(default: paper; config key: ship_split)" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([], "command line: key 'data': give at least one recording (--data FILE)"),
        (["--data", "x", "--particles", "0"], "command line: key 'particles': must be >= 1, got 0"),
        (["--data", "x", "--seeds", "0"], "command line: key 'seeds': must be >= 1, got 0"),
        (["--data", "x", "--epochs-max", "1"], "command line: key 'epochs_max': must be in [2, 100], got 1"),
        (["--data", "x", "--budget-s", "0"], "command line: key 'budget_s': must be > 0, got 0.0"),
        (["--data", "x", "--max-error-m", "-1"], "command line: key 'max_error_m': must be > 0, got -1.0"),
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
    args = _parser().parse_args(["--data", str(data), "--out", str(out), "--seeds", "2", *TINY])
    assert train.run(args) == 0
    for name in ("report.json", "report.md", "card.json", "model.safetensors", "fig17_linear_fit.png",
                 "fig18_train_fit.png", "fig19_train_error.png", "fig20_test_fit.png", "fig21_test_error.png",
                 "search_convergence.png", "skill_by_horizon.png"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    report = json.loads((out / "report.json").read_text())
    assert [s["name"] for s in report["splits"]] == ["paper", "held-out"]
    assert report["seeds"] == [0, 1] and [r["seed"] for r in report["runs"]] == [0, 1]
    for split in report["splits"]:
        names = [m["name"] for m in split["models"]]
        assert names == ["persistence", "linear-ar", "ridge", "lstm-default", "pso-lstm", "random-lstm"]
        for model in split["models"]:
            for part in ("train", "test"):
                assert set(model[part]) >= {
                    "mae",
                    "rmse",
                    "mape",
                    "mase",
                    "n",
                    "rmse_by_step",
                    "mase_by_step",
                }
                assert len(model[part]["mape_by_step"]) == 10
    assert report["search"]["random"]["evaluations"] == report["search"]["pso"]["evaluations"] >= 1
    hyper = {
        m["name"]: m["hyper_parameters"]["highway"]
        for m in report["splits"][0]["models"]
        if "hyper_parameters" in m
    }
    assert hyper == {"lstm-default": False, "pso-lstm": True, "random-lstm": True}
    assert report["horizon"] == 10
    # the evaluation: mean and std over the seeds of each seed's test figures
    for k, split in enumerate(report["splits"]):
        ev = report["evaluation"][split["name"]]["models"]
        rmse = [next(m for m in r["splits"][k]["models"] if m["name"] == "pso-lstm")["test"]["rmse"]
                for r in report["runs"]]  # fmt: skip
        assert ev["pso-lstm"]["rmse"]["mean"] == pytest.approx(np.mean(rmse))
        assert ev["pso-lstm"]["rmse"]["std"] == pytest.approx(np.std(rmse))
        assert ev["persistence"]["skill_by_step"]["mean"] == [0.0] * 10
        assert ev["persistence"]["rmse_ratio_to_persistence"]["mean"] == 1.0
    md = (out / "report.md").read_text()
    assert "| pso-lstm | test |" in md and "## held-out split, seed 0" in md
    assert "## Evaluation: held-out split, test part, mean ± std over 2 seed(s)" in md
    # the artifact is where `quav predictor --model DIR` reads it
    artifact = load_artifact(out)
    assert Predictor.load(out).horizon == 10
    assert artifact.card["dataset"]["sha256"] == report["dataset"]["sha256"]
    assert artifact.card["dataset"]["training"]["safety_stop"] == {
        "budget_s": None,
        "fired": False,
        "cut_short": [],
    }
    assert artifact.card["metrics"]["test"]["paper"]["rmse"] == pytest.approx(
        next(m for m in report["splits"][0]["models"] if m["name"] == "pso-lstm")["test"]["rmse"]
    )


@pytest.mark.slow
def test_the_same_command_gives_the_same_card_byte_for_byte(tmp_path: Path) -> None:
    data = write_synthetic_dataset(tmp_path / "syn.csv", flights=3, duration_s=12.0, seed=1)
    cards = []
    for name in ("a", "b"):
        args = _parser().parse_args(
            ["--data", str(data), "--out", str(tmp_path / name), "--set", "plots=false", *TINY]
        )
        assert train.run(args) == 0
        cards.append(
            (
                (tmp_path / name / "card.json").read_bytes(),
                (tmp_path / name / "model.safetensors").read_bytes(),
            )
        )
    assert cards[0] == cards[1]
    other = tmp_path / "c"
    args = _parser().parse_args(
        ["--data", str(data), "--out", str(other), "--seed", "1", "--set", "plots=false", *TINY]
    )
    assert train.run(args) == 0
    assert (other / "model.safetensors").read_bytes() != cards[0][1]


@pytest.mark.slow
def test_the_safety_stop_is_flagged_in_the_report_and_the_card(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = write_synthetic_dataset(tmp_path / "syn.csv", flights=3, duration_s=12.0, seed=1)
    out = tmp_path / "run"
    args = _parser().parse_args(
        ["--data", str(data), "--out", str(out), "--budget-s", "0.001", "--set", "plots=false", *TINY]
    )
    assert train.run(args) == 0
    stop = load_artifact(out).card["dataset"]["training"]["safety_stop"]
    assert stop["fired"] is True and stop["budget_s"] == 0.001
    assert "seed 0: pso-lstm (paper)" in stop["cut_short"]
    assert "safety stop 0.001 s, **FIRED**" in (out / "report.md").read_text()
    assert any(line.startswith("the safety stop (--budget-s 0.001) fired:") for line in _errors(capsys))


def _with_runaway(src: Path, dst: Path, *, run_id: int, peak_m: float) -> Path:
    """``src`` with flight ``run_id``'s error growing linearly to ``peak_m`` over its last 2 s."""
    lines = src.read_text().splitlines()
    head = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    columns = lines[head].split(",")
    run_col, err_col = columns.index("run_id"), columns.index("err_norm_m")
    rows = [i for i in range(head + 1, len(lines)) if lines[i].split(",")[run_col] == str(run_id)]
    ramp = np.linspace(0.1, peak_m, 100)
    for k, i in enumerate(rows[-100:]):
        cells = lines[i].split(",")
        cells[err_col] = repr(float(ramp[k]))
        lines[i] = ",".join(cells)
    dst.write_text("\n".join(lines) + "\n")
    return dst


@pytest.mark.slow
def test_a_runaway_is_reported_and_excluded_by_max_error_m(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = _with_runaway(
        write_synthetic_dataset(tmp_path / "syn.csv", flights=3, duration_s=12.0, seed=1),
        tmp_path / "runaway.csv", run_id=2, peak_m=1289.0,
    )  # fmt: skip
    out = tmp_path / "kept"
    args = _parser().parse_args(["--data", str(data), "--out", str(out), "--set", "plots=false", *TINY])
    assert train.run(args) == 0
    assert (
        "v1/run2 (runaway.csv): err_norm_m reaches 1289 m, a likely runaway, and is trained on as it is; give "
        "--max-error-m M (config key max_error_m) to end flights where their error exceeds M"
    ) in _errors(capsys)
    report = json.loads((out / "report.json").read_text())
    assert report["data_checks"]["runaways_not_cut"] == [
        {"flight": "v1/run2", "source": "runaway.csv", "peak_m": 1289.0}
    ]
    assert "- **warning**: v1/run2 (runaway.csv) reaches 1289 m" in (out / "report.md").read_text()
    cut = tmp_path / "cut"
    args = _parser().parse_args(
        ["--data", str(data), "--out", str(cut), "--max-error-m", "1.5", "--set", "plots=false", *TINY]
    )
    assert train.run(args) == 0
    checks = json.loads((cut / "report.json").read_text())["data_checks"]
    assert checks["runaways_not_cut"] == []
    [entry] = checks["cut_at_max_error"]
    assert (entry["flight"], entry["peak_m"]) == ("v1/run2", 1289.0)
    assert 0 < entry["samples_excluded"] < 100
    assert (
        f"v1/run2 (runaway.csv): err_norm_m exceeds max_error_m = 1.5 m (peak 1289 m): its "
        f"{entry['samples_excluded']} samples after that are excluded"
    ) in _errors(capsys)


def test_too_short_flights_are_a_clean_failure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = write_synthetic_dataset(tmp_path / "short.csv", flights=2, duration_s=3.0, seed=0)
    config = train.TrainConfig(data=(str(data),), out=str(tmp_path / "out"), progress=False)
    assert train.main(config) == 1
    assert (
        "the flights are too short: the validation slice has no complete window (a window needs 100 samples "
        "of history and 75 samples ahead)"
    ) in capsys.readouterr().err


@pytest.mark.slow
def test_quav_train_on_a_single_flight_says_there_is_no_held_out_split(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = write_synthetic_dataset(tmp_path / "one.csv", flights=1, duration_s=16.0, seed=2)
    config = train.TrainConfig(
        data=(str(data),), out=str(tmp_path / "run"), particles=2, iterations=1, epochs_max=2, horizon_s=0.2,
        windows_per_epoch=32, progress=False, plots=False,
    )  # fmt: skip
    assert train.main(config) == 0
    why = (
        "one training flight (v1/run1) and no --heldout recording: no flight can be held out whole, so only "
        "the paper split is reported"
    )
    assert f"no held-out split: {why}" in _errors(capsys)
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert [s["name"] for s in report["splits"]] == ["paper"]
    assert report["splits_not_made"] == [{"split": "held-out", "why": why}]
    assert list(report["targets"]) == ["paper"]
    assert f"- **no held-out split**: {why}" in (tmp_path / "run" / "report.md").read_text()
    assert not list((tmp_path / "run").glob("*.png"))


@pytest.mark.slow
def test_a_fixed_held_out_recording_is_the_held_out_split(tmp_path: Path) -> None:
    data = write_synthetic_dataset(tmp_path / "train.csv", flights=2, duration_s=12.0, seed=1)
    held = write_synthetic_dataset(tmp_path / "held.csv", flights=2, duration_s=12.0, seed=7, vehicle=2)
    out = tmp_path / "run"
    args = _parser().parse_args(
        ["--data", str(data), "--heldout", str(held), "--out", str(out), "--ship-split", "held-out",
         "--set", "plots=false", *TINY]
    )  # fmt: skip
    assert train.run(args) == 0
    report = json.loads((out / "report.json").read_text())
    split = report["splits"][1]
    assert split["name"] == "held-out"
    assert split["description"].startswith(
        "the fixed held-out set: 2 flights of held.csv (v2/run1, v2/run2), never trained on; trained on all 2"
    )
    card = load_artifact(out).card
    assert card["dataset"]["heldout"]["files"] == ["held.csv"]
    assert card["dataset"]["trained_on"] == "the held-out split's training part"


def test_held_out_flights_must_not_be_training_flights(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = write_synthetic_dataset(tmp_path / "train.csv", flights=2, duration_s=12.0, seed=1)
    again = tmp_path / "again.csv"
    again.write_bytes(data.read_bytes())
    base = {"out": str(tmp_path / "out"), "progress": False, "plots": False}
    assert train.main(train.TrainConfig(data=(str(data),), heldout=(str(data),), **base)) == 1
    assert f"{data.resolve()}: given both as --data and as --heldout" in capsys.readouterr().err
    assert train.main(train.TrainConfig(data=(str(data),), heldout=(str(again),), **base)) == 1
    assert f"{again}: flight (vehicle 1, run 1) also appears in an earlier file" in capsys.readouterr().err


def _variant_flight(path: Path, *, run_id: int, seed: int) -> Path:
    """A synthetic flight (run ``run_id``) whose file metadata names it `hover` variant 1, plant seed 42."""
    from quav_sitl.contracts.recording import read_csv_recording

    write_synthetic_dataset(path, flights=1, duration_s=12.0, seed=seed)
    first, *lines = path.read_text().splitlines()
    flights = [
        {"run_id": run_id, "vehicle": 1, "scenario": "hover", "variant": 1, "seed": 42, "overrides": {}}
    ]
    header_at = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    run_col = lines[header_at].split(",").index("run_id")
    for i in range(header_at + 1, len(lines)):
        cells = lines[i].split(",")
        cells[run_col] = str(run_id)
        lines[i] = ",".join(cells)
    path.write_text("\n".join([first, "# flights: " + json.dumps(flights), *lines]) + "\n")
    assert read_csv_recording(path).metadata["flights"][0]["scenario"] == "hover"
    return path


def test_a_held_out_variant_also_in_training_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = _variant_flight(tmp_path / "a.csv", run_id=1, seed=1)
    b = _variant_flight(tmp_path / "b.csv", run_id=2, seed=2)
    config = train.TrainConfig(
        data=(str(a),), heldout=(str(b),), out=str(tmp_path / "o"), progress=False, plots=False
    )
    assert train.main(config) == 1
    assert (
        "held-out flight v1/run2 (b.csv: hover variant 1, seed 42) is also in the training data (v1/run1): a "
        "held-out set must be flights never trained on"
    ) in capsys.readouterr().err
