"""`quav montecarlo`: the batch against N single flights of the same variants, the draws, the files, the
errors (STYLE.md lessons 7 and 13)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from firmware_bridge.control import make_controller
from firmware_bridge.harness import montecarlo as mc
from firmware_bridge.harness.closed_loop import CompiledBatch
from firmware_bridge.harness.metrics import tracking_metrics
from firmware_bridge.harness.montecarlo_variants import ORDER, apply_overrides, draw_runs
from firmware_bridge.harness.simulate import run_setup
from quav_sitl.contracts.params import load_setup
from quav_sitl.contracts.recording import read_npz
from quav_sitl.physics import backend
from quav_sitl.tools import cli

pytestmark = pytest.mark.skipif(not backend.compiled_available(), reason="numba is not installed")
DURATION_S = 3.0
SETTLE_S = 0.5


def same(a: float, b: float) -> bool:
    """Equal floats, NaN included (a segment shorter than the settling time has no steady state)."""
    return repr(float(a)) == repr(float(b))


def quav(argv: list[str]) -> int:
    try:
        return cli.main(argv)
    except SystemExit as exc:  # argparse
        return int(exc.code or 0)


def single(setup, controller: str):
    """The variant flown alone by the plain Python loop (a controller instance forces it)."""
    ctrl = make_controller(
        controller, gains=setup.gains, vehicle=setup.vehicle, rate_hz=setup.scenario.rates.control_hz,
        mode=setup.scenario.mode,
    )  # fmt: skip
    return run_setup(setup, controller=ctrl)


@pytest.fixture(scope="module")
def variants():
    base = load_setup("paper-time-varying", overrides={"duration_s": DURATION_S})
    return base, draw_runs(base, ORDER, runs=3, seed=11)


def test_a_run_is_its_overrides(variants) -> None:
    """`apply_overrides` builds what load_setup builds from the overrides; each run has every key drawn."""
    base, runs = variants
    for overrides in runs:
        assert set(overrides) == {"mass", "gains", "disturbance"}
        assert set(overrides["disturbance"]["force_n"]) == {"amplitude", "offset", "omega_rad_s", "phase_rad"}
        again = load_setup("paper-time-varying", overrides={**overrides, "duration_s": DURATION_S})
        assert apply_overrides(base, overrides) == again
        times = overrides["mass"]["times_s"]
        assert times[0] == 0.0 and 0.15 * DURATION_S <= times[1] < times[2] <= 0.85 * DURATION_S
        assert all(0.9 <= m <= 3.5 for m in overrides["mass"]["values_kg"])
        assert overrides["gains"]["smc"]["mass_hat_initial_kg"] == overrides["mass"]["values_kg"][0]


def test_run_k_does_not_depend_on_the_number_of_runs(variants) -> None:
    base, runs = variants
    assert draw_runs(base, ORDER, runs=5, seed=11)[:3] == runs
    assert draw_runs(base, ORDER, runs=3, seed=12) != runs
    assert draw_runs(base, ("disturbance.phase",), runs=1, seed=0)[0].keys() == {"disturbance"}


@pytest.mark.parametrize("controller", ["smc", "pid", "se3"])
def test_the_batch_is_n_single_flights_bit_for_bit(variants, controller: str) -> None:
    """Every row of every vehicle of a batch equals its variant's single flight (plain loop), and the
    per-run metrics equal `tracking_metrics` of that flight exactly."""
    base, runs = variants
    setups = [apply_overrides(base, o) for o in runs]
    flights = [single(s, controller) for s in setups]
    batch = CompiledBatch(setups, controller=controller, record_every=8)
    rec = batch.fly(round(DURATION_S * 4000), chunk_ticks=1000)
    config = mc.MonteCarloConfig(controller=controller, runs=3, out="x.npz", settle_s=SETTLE_S, threads=1)
    arrays = mc.fly_runs(config, base, runs)
    for i, flight in enumerate(flights):
        assert rec[i, : batch.rows_recorded[i], 0].tobytes() == flight.err_norm_m.tobytes()
        assert batch.saturated_ticks[i] == flight.metadata["saturated_ticks_controller"]
        ref = tracking_metrics(flight, settle_s=SETTLE_S)
        assert same(arrays["rms_m"][i], ref["rms_m"])
        assert same(arrays["max_after_settle_m"][i], ref["max_after_5s_m"])
        assert same(arrays["rms_after_settle_m"][i], ref["rms_after_5s_m"])
        assert len(ref["segments"]) == 3
        for k, seg in enumerate(ref["segments"]):
            assert same(arrays["segment_rms_m"][i, k], seg["rms_m"])
            assert same(arrays["segment_max_m"][i, k], seg["max_m"])
            assert same(arrays["segment_mass_kg"][i, k], seg["mass_kg"])
        assert np.array_equal(arrays["err_norm_m"][i], flight.err_norm_m[::50])
        assert arrays["ticks"][i] == flight.metadata["ticks"]
    assert not arrays["diverged"].any()


def test_parallel_threads_give_the_same_numbers(variants) -> None:
    base, runs = variants
    one = mc.fly_runs(mc.MonteCarloConfig(runs=3, out="x.npz", threads=1, batch=2), base, runs)
    two = mc.fly_runs(mc.MonteCarloConfig(runs=3, out="x.npz", threads=2), base, runs)
    for name, a in one.items():
        assert a.tobytes() == two[name].tobytes(), name


def test_cli_writes_the_results_and_the_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mc.npz"
    rc = quav(["montecarlo", "--runs", "4", "--duration", "1", "--vary", "disturbance.phase,mass.values_kg",
               "--controller", "pid", "--seed", "3", "--out", str(out), "--no-progress", "--batch", "3"])  # fmt: skip
    assert rc == 0
    assert (tmp_path / "mc.png").stat().st_size > 10_000
    arrays, meta = read_npz(out)
    assert meta["format"] == "quav.montecarlo/1"
    assert (meta["runs"], meta["controller"], meta["vary"], meta["seed"]) == (
        4,
        "pid",
        ["mass.values_kg", "disturbance.phase"],
        3,
    )
    assert len(meta["overrides"]) == 4 and meta["diverged"] == 0
    assert arrays["rms_m"].shape == (4,) and arrays["segment_rms_m"].shape == (4, 3)
    assert arrays["band_err_m"].shape == (5, len(arrays["band_t_s"])) == (5, 10)
    assert list(arrays["summary_metric"][:4]) == [
        "rms_m",
        "max_m",
        "rms_after_settle_m",
        "max_after_settle_m",
    ]
    assert list(arrays["summary_stat"]) == ["n", "mean", "std", "min", "p05", "p50", "p95", "max"]
    assert arrays["summary"][0, 0] == 4 and math.isclose(arrays["summary"][0, 1], arrays["rms_m"].mean())
    assert np.all(np.diff(arrays["band_err_m"], axis=0) >= 0)  # the percentiles in order
    again = load_setup("paper-time-varying", overrides={**meta["overrides"][2], "duration_s": 1.0})
    flight = single(again, "pid")
    assert arrays["rms_m"][2] == tracking_metrics(flight)["rms_m"]
    assert "wrote" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--vary", "disturbance.phase,wind"],
         "quav montecarlo: error: command line: key 'vary': unknown key 'wind' (expected some of mass.times_s, "
         "mass.values_kg, disturbance.amplitude, disturbance.omega, disturbance.phase)"),
        (["--runs", "0"], "quav montecarlo: error: command line: key 'runs': must be >= 1, got 0"),
        (["--out", "mc.csv"], "quav montecarlo: error: command line: key 'out': must end in .npz, got 'mc.csv'"),
        (["--batch", "0"], "quav montecarlo: error: command line: key 'batch': must be >= 1, got 0"),
        (["--scenario", "sitl-time-varying"],
         "quav montecarlo: error: scenario 'sitl-time-varying' is a realistic-mode scenario; quav montecarlo "
         "flies paper-mode scenarios (the compiled closed loop)"),
        (["--scenario", "paper-constant", "--vary", "disturbance.phase"],
         "quav montecarlo: error: --vary disturbance.phase: scenario 'paper-constant' has no sinusoidal "
         "disturbance"),
        (["--set", "mass.times_s=[0.0]", "--set", "mass.values_kg=[2.0]", "--vary", "mass.times_s"],
         "quav montecarlo: error: --vary mass.times_s: scenario 'paper-time-varying' has no mass step to move"),
        (["--controller", "lqr"],
         "quav montecarlo: error: argument --controller: invalid choice: 'lqr' (choose from 'smc', 'pid', 'se3')"),
    ],
)  # fmt: skip
def test_bad_input_exits_2_with_one_line(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    monkeypatch.chdir(tmp_path)
    argv = ["montecarlo", "--out", "mc.npz", *args]
    assert quav(argv) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == message
    assert not (tmp_path / "mc.npz").exists()


def test_an_existing_file_needs_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mc.npz"
    out.write_bytes(b"keep")
    assert quav(["montecarlo", "--runs", "1", "--duration", "0.1", "--out", str(out), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"quav montecarlo: error: {out} exists (use --force to replace it)"
    )
    assert out.read_bytes() == b"keep"
    args = ["montecarlo", "--runs", "1", "--duration", "0.1", "--out", str(out), "--no-progress", "--no-plot"]
    assert quav([*args, "--force"]) == 0
    assert read_npz(out)[1]["runs"] == 1 and not out.with_suffix(".png").exists()


def test_the_config_is_checked_in_python_too() -> None:
    with pytest.raises(ValueError, match="key 'controller': must be one of smc, pid, se3, got 'lqr'"):
        mc.MonteCarloConfig(controller="lqr", out="x.npz")
    config = mc.MonteCarloConfig(out="x.npz")
    assert dataclasses.replace(config, runs=2).runs == 2


def test_help_names_every_vary_key(capsys: pytest.CaptureFixture[str]) -> None:
    assert quav(["montecarlo", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    for key in ORDER:
        assert f"{key}:" in out
    assert "middle 70 % of the flight" in out and "realistic scenarios are refused" in out
