"""`quav simulate` and its Python API: paper and realistic runs, identical inputs, files, CLI."""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys

import numpy as np
import pytest

from firmware_bridge.harness import simulate as sim
from firmware_bridge.harness.metrics import tracking_metrics
from firmware_bridge.harness.simulate import RunStatus, SimResult, simulate
from quav_sitl.contracts.params import load_gains
from quav_sitl.tools.options import add_common_arguments, build_config


def _finite(result: SimResult) -> bool:
    return all(np.all(np.isfinite(a)) for k, a in result.arrays.items() if a.dtype.kind == "f" and k != "mass_hat_kg"
               and k != "d_hat_f_n") and result.status is RunStatus.COMPLETED  # fmt: skip


@pytest.mark.slow
def test_paper_time_varying_smc_steady_state() -> None:
    """docs/design.md §4 paper mode, the paper's gains: steady-state RMS per mass segment, m̂ bounded.

    Measured: 0.39 / 0.68 / 1.18 cm (3.5 / 1.8 / 0.9 kg). The last segment cannot reach 1 cm with the
    paper's outer-loop gains: with an exact inner loop and m̂ = m, the point-mass loop alone gives
    1.34 cm there (d_F of eq. 62 is 0.15 N ≈ 0.17 m/s² at 0.9 kg, rejected only through
    s/(s² + c1·s + γ1/m) and 1/(s + λ1)); see firmware_bridge/control/README.md.
    """
    result = simulate("paper-time-varying", controller="smc")
    assert _finite(result)
    gains = load_gains("paper").smc
    assert np.all((result.mass_hat_kg >= gains.mass_min_kg) & (result.mass_hat_kg <= gains.mass_max_kg))
    segments = tracking_metrics(result)["segments"]
    assert [s["mass_kg"] for s in segments] == [3.5, 1.8, 0.9]
    assert segments[0]["rms_m"] <= 0.01
    assert segments[1]["rms_m"] <= 0.01
    assert segments[2]["rms_m"] <= 0.013
    t = result.t_s
    for t0 in (5.0, 25.0, 45.0):  # per axis every segment is within 1 cm
        mask = (t >= t0) & (t < t0 + 15.0)
        assert np.all(np.sqrt(np.mean(result.err_enu_m[mask] ** 2, axis=0)) <= 0.01)


@pytest.mark.slow
def test_sitl_time_varying_smc_tracks_the_spiral() -> None:
    """Realistic mode, truth state, re-tuned gains: measured 1.1 / 1.1 / 1.6 cm per segment."""
    result = simulate("sitl-time-varying", controller="smc", state_source="truth")
    assert _finite(result)
    rows = tracking_metrics(result)
    assert all(s["rms_m"] <= 0.025 for s in rows["segments"])
    assert rows["max_after_5s_m"] < 0.35
    assert np.all((result.motor_cmd >= 0.0) & (result.motor_cmd <= 1.0))


def test_controllers_scored_on_identical_inputs() -> None:
    runs = {c: simulate("paper-time-varying", controller=c, duration_s=1.0) for c in ("smc", "pid", "se3")}
    base = runs["smc"]
    for name, run in runs.items():
        assert run.metadata["controller"] == name
        assert _finite(run)
        for key in ("scenario", "seed", "mode", "vehicle", "physics_hz", "control_hz", "duration_s", "ticks"):
            assert run.metadata[key] == base.metadata[key], key
        np.testing.assert_array_equal(run.t_us, base.t_us)
        np.testing.assert_array_equal(run.ref_enu_m, base.ref_enu_m)
        np.testing.assert_array_equal(run.true_d_f_n, base.true_d_f_n)
        np.testing.assert_array_equal(run.true_mass_kg, base.true_mass_kg)
        assert run.pos_enu_m[0].tolist() == base.pos_enu_m[0].tolist()  # the same initial state


@pytest.mark.parametrize("vehicle", ["paper-plus", "px4-quadx"])
def test_realistic_short_run(vehicle: str) -> None:
    result = simulate(
        "sitl-time-varying",
        controller="smc",
        duration_s=3.0,
        overrides=[f"vehicle={vehicle}"],
        state_source="truth",
    )
    assert result.metadata["vehicle"] == vehicle
    assert _finite(result)
    assert result.metadata["state_source"] == "truth"
    assert result.motor_cmd.shape == (len(result.t_s), 4)
    assert np.all((result.motor_cmd >= 0.0) & (result.motor_cmd <= 1.0))
    assert result.err_norm_m[result.t_s > 2.0].max() < 0.1
    assert result.metadata["control_hz"] == 250 and result.metadata["record_every"] == 1


def test_infeasible_case_is_reported_not_crashed() -> None:
    result = simulate("paper-constant-infeasible", controller="smc", duration_s=3.0)
    assert _finite(result)
    row = tracking_metrics(result)
    assert not row["feasible"]
    assert row["saturated_ticks_controller"] > 0.9 * row["ticks"]


def test_result_files_round_trip(tmp_path) -> None:
    result = simulate("paper-constant", controller="pid", duration_s=0.2, record_every=40)
    for name in ("run.npz", "run.csv"):
        path = result.save(tmp_path / name)
        back = SimResult.load(path)
        assert set(back.arrays) >= set(result.arrays) - {"motor_cmd"}
        for key, arr in result.arrays.items():
            if key == "motor_cmd":
                continue
            np.testing.assert_array_equal(np.asarray(back.arrays[key], dtype=arr.dtype), arr, err_msg=key)
        assert back.metadata["controller"] == "pid"
    with pytest.raises(ValueError, match=r"output must end in \.npz or \.csv, got 'run\.txt'"):
        result.save(tmp_path / "run.txt")


def _args(*argv: str, module=sim) -> argparse.Namespace:  # type: ignore[no-untyped-def]
    """Parse as ``quav simulate`` / ``quav paper`` will: the common options plus the module's own."""
    parser = argparse.ArgumentParser()
    add_common_arguments(parser, zenoh=False)
    module.add_arguments(parser)
    return parser.parse_args(argv)


def test_cli_run_writes_output(tmp_path, caplog) -> None:
    out = tmp_path / "r.npz"
    code = sim.run(_args("--scenario", "hover", "--controller", "se3", "--duration", "0.5", "--out", str(out),
                         "--set", "seed=3"))  # fmt: skip
    assert code == 0
    back = SimResult.load(out)
    assert back.metadata["scenario"] == "hover" and back.metadata["seed"] == 3
    with caplog.at_level(logging.ERROR):
        assert sim.run(_args("--scenario", "no-such-scenario")) == 2
    assert "unknown scenario 'no-such-scenario'" in caplog.text
    with caplog.at_level(logging.ERROR):
        assert sim.run(_args("--controller", "lqr", "--duration", "0.1")) == 2
    assert "unknown controller 'lqr'" in caplog.text


def test_cli_config_file_and_scenario_overrides(tmp_path) -> None:
    """--config sets options, --set reaches inside the scenario (gains, seed) or sets an option."""
    conf = tmp_path / "sim.toml"
    conf.write_text('scenario = "hover"\ncontroller = "pid"\nduration_s = 0.3\n', encoding="utf-8")
    out = tmp_path / "r.csv"
    args = _args("--config", str(conf), "--set", "gains.pid.att_p=[5.0, 5.0, 2.0]", "--set", "seed=4",
                 "--out", str(out))  # fmt: skip
    config = build_config(sim.SimulateConfig, args)
    assert config.scenario == "hover" and config.controller == "pid" and config.duration_s == 0.3
    assert config.scenario_overrides == {"gains": {"pid": {"att_p": [5.0, 5.0, 2.0]}}, "seed": 4}
    assert sim.main(config) == 0
    assert SimResult.load(out).metadata["seed"] == 4


def test_paper_cli_writes_tables_and_figures(tmp_path) -> None:
    from quav_sitl.tools import paper

    out = tmp_path / "paper"
    args = _args("--out", str(out), "--scenarios", "paper-time-varying", "paper-constant-infeasible",
                 "--controllers", "smc", "se3", "--duration", "0.3", "--no-theory", "--no-prediction",
                 module=paper)  # fmt: skip
    assert paper.run(args) == 0
    rows = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert [(r["scenario"], r["controller"]) for r in rows] == [
        ("paper-time-varying", "smc"), ("paper-time-varying", "se3"),
        ("paper-constant-infeasible", "smc"), ("paper-constant-infeasible", "se3"),
    ]  # fmt: skip
    assert "INFEASIBLE" in (out / "metrics.md").read_text(encoding="utf-8")
    for suffix in ("track3d", "position_error", "attitude", "control", "mass", "disturbance"):
        assert (out / f"paper-time-varying_{suffix}.png").stat().st_size > 1000
    assert "was skipped (--no-prediction)" in (out / "claims.md").read_text(encoding="utf-8")


def test_plugin_controller_by_import_path() -> None:
    result = simulate("hover", controller="firmware_bridge.control.pid:CascadedPid", duration_s=0.2)
    assert result.metadata["controller"] == "firmware_bridge.control.pid:CascadedPid"
    assert _finite(result)


def test_paper_gains_diverge_above_half_a_millisecond() -> None:
    """docs/design.md §4: c2/J0 ≈ 3,950 s⁻¹, so the paper's inner loop diverges at a 1 ms step; the run
    stops with status "diverged" instead of raising or writing NaN."""
    result = simulate(
        "paper-time-varying", duration_s=1.0, overrides=["rates.physics_hz=1000", "rates.control_hz=1000"]
    )
    assert result.status is RunStatus.DIVERGED
    assert result.metadata["ticks"] < 100
    assert np.all(np.isfinite(result.pos_enu_m))


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["pid", "se3"])
def test_realistic_baselines_track_without_limit_cycles(controller: str) -> None:
    """The realistic baseline tunings (gains/realistic.toml): steady state within 1.5 cm per segment
    (measured PID 0.55 / 1.10 / 0.95, SE(3) 0.23 / 0.24 / 0.32 cm) and no limit cycle at 0.9 kg
    (the under-damped tunings rang there at 0.5–1.6 N·m RMS torque; measured now ≈ 0.09)."""
    result = simulate("sitl-time-varying", controller=controller, state_source="truth")
    assert _finite(result)
    row = tracking_metrics(result)
    assert all(s["rms_m"] <= 0.015 for s in row["segments"])
    assert row["effort_torque_rms_nm"] < 0.2


def test_a_realistic_run_in_a_fresh_process_says_it_loads_the_plants_kernels(tmp_path) -> None:
    """A first start compiles the plant's kernels for seconds: `quav simulate` says so, as `quav plant` does."""
    out = tmp_path / "r.npz"
    run = subprocess.run(
        [sys.executable, "-m", "quav_sitl.tools.cli", "simulate", "--scenario", "sitl-time-varying",
         "--duration", "0.2", "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    err = run.stderr
    loading = err.index("loading the plant's kernels (a first start compiles them: several seconds)")
    ready = err.index("plant's kernels ready in ")
    assert loading < ready < err.index(f"wrote {out}"), err
