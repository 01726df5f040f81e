"""`quav dataset`: randomised variants flown in process, one CSV recording in `quav record`'s format."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from firmware_bridge.harness import dataset as ds
from quav_sitl.contracts.params import load_setup
from quav_sitl.contracts.recording import CsvRecordingWriter, read_csv_recording
from quav_sitl.tools import cli, recorder

DURATION_S = 4.0
ROWS_PER_FLIGHT = 200  # 4 s at 50 Hz (t = 0 … 3.98 s)


def logged_error(capsys: pytest.CaptureFixture[str]) -> str:
    """The last ERROR message on stderr (`setup_logging` replaces the root handlers, so not caplog)."""
    lines = [line for line in capsys.readouterr().err.splitlines() if " ERROR " in line]
    return lines[-1].split(" ERROR ", 1)[1]


def quav(argv: list[str]) -> int:
    """`quav ...` through the real dispatcher, with `dataset` pointing at this module (wired or not)."""
    commands = tuple(
        dataclasses.replace(c, module="firmware_bridge.harness.dataset") if c.name == "dataset" else c
        for c in cli.SUBCOMMANDS
    )
    saved = cli.SUBCOMMANDS
    cli.SUBCOMMANDS = commands
    try:
        return cli.main(argv)
    finally:
        cli.SUBCOMMANDS = saved


def make_dataset(path: Path, *, seed: int = 3, scenario: str = "sitl-time-varying") -> int:
    return quav([
        "dataset", "--scenario", scenario, "--runs", "2", "--seed", str(seed), "--duration", str(DURATION_S),
        "--state-source", "truth", "--no-progress", "--out", str(path),
    ])  # fmt: skip


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("dataset") / "two.csv"
    assert make_dataset(path) == 0
    return path


# ------------------------------------------------------------------------------------- the file


def test_two_run_dataset_reads_back_in_the_shared_format(two_runs: Path) -> None:
    rec = read_csv_recording(two_runs)
    assert rec.columns == recorder.COLUMNS
    assert len(rec) == 2 * ROWS_PER_FLIGHT
    run_ids = rec.data["run_id"]
    assert sorted(set(run_ids.tolist())) == [1, 2]
    assert set(rec.data["vehicle"].tolist()) == {1}
    for run_id in (1, 2):
        rows = run_ids == run_id
        t_us = rec.data["t_us"][rows]
        assert len(t_us) == ROWS_PER_FLIGHT
        assert t_us[0] == 0
        assert np.all(np.diff(t_us) == 20_000)  # 50 Hz
    err = np.column_stack([rec.data[f"err_enu_m_{i}"] for i in range(3)])
    assert np.all(np.isfinite(rec.data["err_norm_m"]))
    np.testing.assert_allclose(rec.data["err_norm_m"], np.linalg.norm(err, axis=1), rtol=1e-12, atol=0)
    for column in ("true_mass_kg", "true_pos_enu_m_0", "true_d_f_n_2", "true_d_tau_nm_2"):
        assert np.all(np.isfinite(rec.data[column])), column
    assert set(rec.data["state_source"].tolist()) == {"truth"}


def test_metadata_names_the_scenarios_seed_and_variants(two_runs: Path) -> None:
    meta = read_csv_recording(two_runs).metadata
    assert meta["writer"] == "quav dataset"
    assert meta["scenarios"] == ["sitl-time-varying"]
    assert (meta["seed"], meta["runs"], meta["state_source"], meta["duration_s"]) == (
        3,
        2,
        "truth",
        DURATION_S,
    )
    flights = meta["flights"]
    assert [(f["run_id"], f["scenario"], f["variant"]) for f in flights] == [
        (1, "sitl-time-varying", 0),
        (2, "sitl-time-varying", 1),
    ]
    assert flights[0]["overrides"] == {"duration_s": DURATION_S}
    assert flights[0]["seed"] == load_setup("sitl-time-varying").scenario.seed
    assert flights[1]["overrides"]["seed"] == flights[1]["seed"]
    # the recorded overrides reproduce the flight's truth: its mass schedule is what the plant flew
    rec = read_csv_recording(two_runs)
    mass = flights[1]["overrides"]["mass"]
    rows = rec.data["run_id"] == 2
    schedule = load_setup("sitl-time-varying", overrides={"mass": mass}).scenario.mass
    expected = [schedule.mass_at(t) for t in rec.data["t_s"][rows]]
    np.testing.assert_allclose(rec.data["true_mass_kg"][rows], expected)


def test_same_seed_same_file_other_seed_other_variants(two_runs: Path, tmp_path: Path) -> None:
    again = tmp_path / "again.csv"
    assert make_dataset(again) == 0
    assert again.read_bytes() == two_runs.read_bytes()
    other = tmp_path / "other.csv"
    assert make_dataset(other, seed=4) == 0
    a, b = read_csv_recording(two_runs), read_csv_recording(other)
    assert a.metadata["flights"][0] == b.metadata["flights"][0]  # variant 0: as shipped
    assert a.metadata["flights"][1] != b.metadata["flights"][1]
    first = a.data["run_id"] == 1
    np.testing.assert_array_equal(a.data["err_norm_m"][first], b.data["err_norm_m"][first])
    assert not np.array_equal(a.data["err_norm_m"][~first], b.data["err_norm_m"][~first])


def test_rows_are_the_rows_quav_record_writes(tmp_path: Path) -> None:
    variant = ds.plan(ds.DatasetConfig(scenarios=("sitl-time-varying",), out="x.csv", duration_s=1.0))[0]
    run = ds.fly_variant(variant, run_id=9, state_source="truth")
    joiner = recorder.RecordingJoiner(tmp_path)
    truth = ds._truth_records(run, 1)
    for tel in run.telemetry:  # as they come off zenoh: telemetry and truth, interleaved
        joiner.add(tel)
        joiner.add(truth[tel.t_us])
    joiner.close()
    live = read_csv_recording(joiner.path_for(1, 9))
    out = tmp_path / "mine.csv"
    with CsvRecordingWriter(out, recorder.COLUMNS, metadata={}) as writer:
        for row in ds.flight_rows(run):
            writer.write_row(row)
    mine = read_csv_recording(out)
    assert mine.columns == live.columns
    for column in recorder.COLUMNS:
        np.testing.assert_array_equal(mine.data[column], live.data[column], err_msg=column)


# ------------------------------------------------------------------------------------- variants


@pytest.mark.parametrize(
    "scenario", ["sitl-time-varying", "sitl-constant", "sitl-gust", "hover", "alert-ramp"]
)
def test_variants_are_feasible_distinct_and_reproducible(scenario: str) -> None:
    ranges = ds.VariantRanges()
    variants = ds.draw_variants(scenario, runs=6, rng=np.random.default_rng(7), duration_s=30.0)
    same = ds.draw_variants(scenario, runs=6, rng=np.random.default_rng(7), duration_s=30.0)
    assert variants == same
    assert variants[0] == ds.Variant(scenario, 0, load_setup(scenario).scenario.seed, {"duration_s": 30.0})
    shipped = load_setup(scenario, overrides={"duration_s": 30.0}).scenario
    assert len({json_key(v) for v in variants}) == 6
    assert len({v.seed for v in variants}) == 6
    for v in variants[1:]:
        setup = v.setup()  # loads and validates
        sc = setup.scenario
        assert setup.gains.smc.mass_hat_initial_kg == sc.mass.values_kg[0]  # the take-off mass is known
        assert sc.seed == v.seed
        assert sc.disturbance.torque_scale == shipped.disturbance.torque_scale
        assert sc.duration_s == 30.0
        assert all(ranges.mass_min_kg <= m <= ranges.mass_max_kg for m in sc.mass.values_kg)
        assert all(0.15 * 30.0 <= t <= 0.85 * 30.0 for t in sc.mass.times_s[1:])
        assert len(sc.mass.times_s) <= 1 + ranges.max_mass_steps
        for channel in ("force_n", "torque_nm"):
            got, ref = getattr(sc.disturbance, channel), getattr(shipped.disturbance, channel)
            assert got.kind == ref.kind or (ref.kind, got.kind) == ("none", "gust")
            if got.kind == "sinusoid":
                assert all(0 <= p < 2 * math.pi for p in got.phase_rad)
                lo, hi = ranges.torque_factor if channel == "torque_nm" else ranges.force_factor
                for a, a0 in zip(got.amplitude, ref.amplitude, strict=True):
                    assert lo * a0 - 1e-6 <= a <= hi * a0 + 1e-6
            if got.kind == "ramp":
                assert 0 < got.start_s < got.stop_s <= 30.0


def json_key(v: ds.Variant) -> str:
    import json

    return json.dumps(v.as_json(), sort_keys=True)


def test_optional_gusts_fill_empty_channels_only() -> None:
    always = ds.VariantRanges(gust_probability=1.0)
    never = ds.VariantRanges(gust_probability=0.0)
    gusty = ds.draw_variant("hover", 1, np.random.default_rng(0), ranges=always)
    calm = ds.draw_variant("hover", 1, np.random.default_rng(0), ranges=never)
    assert gusty.overrides["disturbance"]["force_n"]["kind"] == "gust"
    assert gusty.overrides["disturbance"]["torque_nm"]["kind"] == "gust"
    assert "disturbance" not in calm.overrides
    ramp = ds.draw_variant("alert-ramp", 1, np.random.default_rng(0), ranges=always)
    assert ramp.overrides["disturbance"]["force_n"]["kind"] == "ramp"  # never replaced by a gust
    assert ramp.overrides["disturbance"]["torque_nm"]["kind"] == "gust"


# ------------------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            [],
            "quav dataset: error: command line: key 'scenarios': give at least one scenario (--scenario NAME)",
        ),
        (
            ["--scenario", "hover"],
            "quav dataset: error: command line: key 'out': give the output file (--out FILE.csv)",
        ),
        (
            ["--scenario", "hover", "--out", "d.npz"],
            "quav dataset: error: command line: key 'out': must end in .csv, got 'd.npz'",
        ),
        (
            ["--scenario", "hover", "--out", "d.csv", "--runs", "0"],
            "quav dataset: error: command line: key 'runs': must be >= 1, got 0",
        ),
        (
            ["--scenario", "hover", "--out", "d.csv", "--set", "ranges.mass_min_kg=4"],
            "quav dataset: error: command line: key 'ranges.mass_max_kg': need 0 < mass_min_kg < mass_max_kg, got 4.0, 3.5",
        ),
        (
            ["--scenario", "hover", "--out", "d.csv", "--state-source", "gps"],
            "quav dataset: error: argument --state-source: invalid choice: 'gps' (choose from 'estimate', 'truth')",
        ),
    ],
)
def test_bad_options_exit_2_with_a_message(
    args: list[str],
    message: str,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    try:
        rc = quav(["dataset", *args])
    except SystemExit as exc:  # argparse
        rc = exc.code
    assert rc == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == message
    assert not (tmp_path / "d.csv").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "nope"], "unknown scenario 'nope' (shipped: "),
        (
            ["--scenario", "paper-time-varying"],
            "scenario 'paper-time-varying' is a paper-mode scenario; quav dataset flies realistic scenarios "
            "(through the loopback MAVLink link)",
        ),
        (
            ["--scenario", "hover", "--controller", "nope"],
            "unknown controller 'nope' (expected one of smc, pid, se3 or package.module:Class)",
        ),
    ],
)
def test_bad_scenarios_and_controllers_exit_2_before_writing(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "d.csv"
    assert quav(["dataset", *args, "--out", str(out), "--no-progress"]) == 2
    assert logged_error(capsys).startswith(message)
    assert not out.exists()


def test_existing_output_is_kept_unless_forced(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "d.csv"
    out.write_text("precious\n")
    argv = ["dataset", "--scenario", "hover", "--duration", "0.2", "--state-source", "truth", "--no-progress"]
    assert quav([*argv, "--out", str(out)]) == 2
    assert logged_error(capsys) == f"{out} exists (use --force to replace it)"
    assert out.read_text() == "precious\n"
    assert quav([*argv, "--out", str(out), "--force"]) == 0
    assert len(read_csv_recording(out)) == 10
    missing = tmp_path / "no" / "d.csv"
    assert quav([*argv, "--out", str(missing)]) == 2
    assert logged_error(capsys) == f"cannot write {missing}: directory {missing.parent} does not exist"


def test_a_crash_leaves_the_flights_flown_so_far(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    flown: list[int] = []
    real = ds.fly_variant

    def crash_on_second(variant: ds.Variant, **kwargs: object) -> object:
        if flown:
            raise RuntimeError("killed")
        flown.append(variant.index)
        return real(variant, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(ds, "fly_variant", crash_on_second)
    out = tmp_path / "d.csv"
    config = ds.DatasetConfig(
        scenarios=("hover",), out=str(out), runs=3, duration_s=1.0, state_source="truth", progress=False
    )
    with pytest.raises(RuntimeError, match="killed"):
        ds.main(config)
    rec = read_csv_recording(out)
    assert len(rec.metadata["flights"]) == 3  # the plan is in the metadata from the start
    assert rec.columns == recorder.COLUMNS
    assert set(rec.data["run_id"].tolist()) == {1}
    assert len(rec) == 50


def test_the_default_state_source_is_the_estimator(tmp_path: Path) -> None:
    out = tmp_path / "est.csv"
    assert (
        quav(["dataset", "--scenario", "hover", "--duration", "2", "--no-progress", "--out", str(out)]) == 0
    )
    rec = read_csv_recording(out)
    assert rec.metadata["state_source"] == "estimate"
    assert set(rec.data["state_source"].tolist()) == {"estimate"}
    assert len(rec) == 100
    err = np.column_stack([rec.data[f"err_enu_m_{i}"] for i in range(3)])
    np.testing.assert_allclose(rec.data["err_norm_m"], np.linalg.norm(err, axis=1), rtol=1e-12, atol=0)
    estimated = np.column_stack([rec.data[f"pos_enu_m_{i}"] for i in range(3)])
    true = np.column_stack([rec.data[f"true_pos_enu_m_{i}"] for i in range(3)])
    assert not np.array_equal(estimated, true)  # the target comes from the controller's estimate


def test_the_same_command_gives_the_same_sha256_in_estimate_mode(tmp_path: Path) -> None:
    """The shipped model's dataset is regenerated by its documented command: the same seed and versions
    give the same file, byte for byte, with the estimator in the loop (the default state source)."""
    import hashlib

    def digest(name: str) -> str:
        out = tmp_path / name
        argv = ["dataset", "--scenario", "alert-ramp", "--scenario", "hover", "--runs", "1", "--seed", "11",
                "--duration", "2", "--no-shipped", "--first-run-id", "101", "--no-progress", "--out", str(out)]  # fmt: skip
        assert quav(argv) == 0
        return hashlib.sha256(out.read_bytes()).hexdigest()

    assert digest("a.csv") == digest("b.csv")
