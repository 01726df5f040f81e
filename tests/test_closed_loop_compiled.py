"""The compiled closed loop of paper mode against the plain Python loop, bit for bit (STYLE.md lesson 7).

The plain loop flies when the controller is an instance (`run_setup`'s reference path: `Plant` with the
compiled physics, the Python controller); the compiled one when it is a built-in name. "Bit for bit":
every array has the same dtype, shape and bytes, and the metadata is the same but for ``wall_s``.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from firmware_bridge.control import make_controller
from firmware_bridge.harness import closed_loop
from firmware_bridge.harness.simulate import RunStatus, run_setup, simulate
from firmware_bridge.trajectories import Hover
from quav_sitl.contracts.params import load_setup
from quav_sitl.physics import backend

needs_numba = pytest.mark.skipif(not backend.compiled_available(), reason="numba is not installed")
pytestmark = needs_numba
CONTROLLERS = ("smc", "pid", "se3")


def plain(setup, controller: str, duration_s: float):
    ctrl = make_controller(
        controller, gains=setup.gains, vehicle=setup.vehicle, rate_hz=setup.scenario.rates.control_hz,
        mode=setup.scenario.mode,
    )  # fmt: skip
    return run_setup(setup, controller=ctrl, duration_s=duration_s)


def assert_same(compiled, reference) -> None:
    assert list(compiled.arrays) == list(reference.arrays)
    for name, a in reference.arrays.items():
        b = compiled.arrays[name]
        assert (b.dtype, b.shape) == (a.dtype, a.shape), name
        assert b.tobytes() == a.tobytes(), name
    meta_c, meta_r = dict(compiled.metadata), dict(reference.metadata)
    meta_c.pop("wall_s")
    meta_r.pop("wall_s")
    assert meta_c == meta_r


def fly_both(scenario: str, controller: str, duration_s: float, overrides: dict | None = None):
    setup = load_setup(scenario, overrides=overrides or {})
    assert closed_loop.why_not_compiled(setup, controller) is None
    return run_setup(setup, controller=controller, duration_s=duration_s), plain(
        setup, controller, duration_s
    )


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_a_short_flight_is_the_plain_loop_bit_for_bit(controller: str) -> None:
    compiled, reference = fly_both("paper-time-varying", controller, 1.5)
    assert_same(compiled, reference)
    assert compiled.status is RunStatus.COMPLETED


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_saturated_flights_are_the_same(controller: str) -> None:
    """docs/design.md §3 item 11: every controller saturates on the printed 45 N (the tilt limit and
    U_z floor, `py_hypot`, the adaptation frozen)."""
    compiled, reference = fly_both("paper-constant-infeasible", controller, 1.0)
    assert_same(compiled, reference)
    assert compiled.metadata["saturated_ticks_controller"] > 0


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_on_the_ground_disarmed_and_hover_are_the_same(controller: str) -> None:
    """A start on the ground (adaptation and integrators frozen, take-off), a hover reference, and a
    vehicle that never arms (the controllers' disarmed branch)."""
    on_ground = {"initial": {"pos_enu_m": [0.0, 0.0, 0.0], "on_ground": True},
                 "reference": {"kind": "hover", "pos_enu_m": [0.0, 0.0, 1.0], "yaw_rad": 0.3}}  # fmt: skip
    compiled, reference = fly_both("paper-constant", controller, 1.0, on_ground)
    assert_same(compiled, reference)
    compiled, reference = fly_both("paper-constant", controller, 0.2, {**on_ground, "autostart": False})
    assert_same(compiled, reference)
    assert not compiled.armed.any()


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_two_physics_steps_a_tick_and_inertia_scaled_gains_are_the_same(controller: str) -> None:
    """Control at 2 kHz under 4 kHz physics (two RK4 steps a tick, two differentiator sub-steps) with
    the SMC's acceleration-level attitude gains (``attitude_gain_scaling = "inertia"``)."""
    smc = {"attitude_gain_scaling": "inertia", "c2": 40.0, "eta2": 5.0, "lambda2": [20.0, 20.0, 20.0]}
    overrides = {"rates": {"control_hz": 2000}, "gains": {"smc": smc}}
    compiled, reference = fly_both("paper-time-varying", controller, 1.0, overrides)
    assert_same(compiled, reference)
    assert compiled.metadata["ticks"] == 2000


def test_a_diverging_run_stops_at_the_same_tick() -> None:
    """The paper's gains diverge at 1 kHz (docs/design.md §4): the same rows, ticks and status."""
    compiled, reference = fly_both(
        "paper-time-varying", "smc", 1.0, {"rates": {"physics_hz": 1000, "control_hz": 1000}}
    )
    assert_same(compiled, reference)
    assert compiled.status is RunStatus.DIVERGED


@pytest.mark.slow
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_a_whole_paper_flight_is_the_plain_loop_bit_for_bit(controller: str) -> None:
    """60 s of paper-time-varying: both mass steps, 240,000 ticks."""
    compiled, reference = fly_both("paper-time-varying", controller, 60.0)
    assert_same(compiled, reference)
    assert compiled.metadata["ticks"] == 240_000


def test_simulate_takes_the_compiled_loop_for_a_builtin_name(monkeypatch: pytest.MonkeyPatch) -> None:
    taken = []
    real = closed_loop.run_compiled
    monkeypatch.setattr(
        closed_loop, "run_compiled", lambda setup, **kw: taken.append(kw) or real(setup, **kw)
    )
    simulate("paper-time-varying", controller="pid", duration_s=0.01)
    assert taken == [{"controller": "pid", "duration_s": 0.01, "record_every": 8}]
    simulate("sitl-time-varying", controller="pid", duration_s=0.01)  # realistic: the loopback
    assert len(taken) == 1


def test_why_not_compiled(monkeypatch: pytest.MonkeyPatch) -> None:
    paper = load_setup("paper-time-varying")
    assert closed_loop.why_not_compiled(paper, "smc") is None
    assert closed_loop.why_not_compiled(load_setup("sitl-time-varying"), "smc") == (
        "realistic mode flies through the MAVLink loopback"
    )
    ctrl = make_controller(
        "smc", gains=paper.gains, vehicle=paper.vehicle, rate_hz=4000, mode=paper.scenario.mode
    )
    expected = "the controller is not one of the built-in ones given by name"
    assert closed_loop.why_not_compiled(paper, ctrl) == expected
    assert closed_loop.why_not_compiled(paper, "firmware_bridge.control.pid:CascadedPid") == expected
    assert closed_loop.why_not_compiled(paper, "smc", Hover((0.0, 0.0, 1.0))) == "an explicit trajectory"
    waypoints = load_setup("paper-time-varying", overrides={"reference": {
        "kind": "waypoints", "points_enu_m": [[0.0, 0.0, 2.0], [1.0, 0.0, 2.0]], "speed_mps": 1.0}})  # fmt: skip
    assert (
        closed_loop.why_not_compiled(waypoints, "smc")
        == "the reference is neither a spiral nor a hover point"
    )
    gusty = load_setup("paper-time-varying", overrides={"disturbance": {"force_n": {
        "kind": "gust", "sigma": [0.1, 0.1, 0.1], "correlation_time_s": 1.0}}})  # fmt: skip
    assert closed_loop.why_not_compiled(gusty, "smc") == "gusts"
    monkeypatch.setenv("QUAV_PHYSICS", "reference")
    assert closed_loop.why_not_compiled(paper, "smc") == "the reference physics backend"


def test_py_hypot_and_wrap_pi_are_pythons() -> None:
    """The two scalar functions whose C library namesakes differ from CPython's: math.hypot (CPython's
    own vector_norm) and float % (fmod, then the sign of the divisor)."""
    from numba import njit

    from firmware_bridge.control.kernels import py_hypot, wrap_pi

    @njit
    def both(a, b, h, w):  # pragma: no cover - compiled
        for i in range(a.shape[0]):
            h[i] = py_hypot(a[i], b[i])
            w[i] = wrap_pi(a[i])

    rng = np.random.default_rng(3)
    n = 200_000
    a = rng.standard_normal(n) * np.exp(rng.uniform(-30.0, 30.0, n))
    b = a * rng.uniform(0.3, 3.0, n)
    b[::2] = rng.standard_normal(n // 2) * np.exp(rng.uniform(-30.0, 30.0, n // 2))
    a[:8] = [0.0, -0.0, math.inf, math.nan, 5e-324, 3 * math.pi, -math.pi, math.pi]
    b[:8] = [0.0, 3.0, 1.0, 1.0, 1e-320, 0.0, -1e-300, math.nan]
    h, w = np.empty(n), np.empty(n)
    both(a, b, h, w)
    hyp = np.array([math.hypot(x, y) for x, y in zip(a.tolist(), b.tolist(), strict=True)])
    wrap = np.array([(x + math.pi) % (2.0 * math.pi) - math.pi for x in a.tolist()])
    assert h.tobytes() == hyp.tobytes()
    assert w.tobytes() == wrap.tobytes()


def test_nothing_compiles_or_imports_numba_at_import() -> None:
    code = (
        "import sys; import firmware_bridge.harness.simulate, firmware_bridge.harness.closed_loop, "
        "firmware_bridge.harness.montecarlo, firmware_bridge.control.packing; print('numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_flight_compiles_only_its_own_controller() -> None:
    code = (
        "from firmware_bridge.harness import closed_loop, simulate; "
        "simulate.simulate('paper-time-varying', controller='se3', duration_s=0.01); "
        "print(sorted(closed_loop._ready))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "['se3']"


def test_a_batch_of_one_is_a_single_flight() -> None:
    """`CompiledBatch` on its own: one thread or two give the same rows as `run_compiled`."""
    setup = load_setup("paper-time-varying")
    single = run_setup(setup, controller="se3", duration_s=0.5)
    for threads in (1, 2):
        batch = closed_loop.CompiledBatch([setup, setup], controller="se3", full=True)
        rec = batch.fly(2000, threads=threads, chunk_ticks=333)
        for i in range(2):
            arrays = closed_loop.result_arrays(rec[i, : batch.rows_recorded[i]])
            for name, a in single.arrays.items():
                assert arrays[name].tobytes() == a.tobytes(), name


def test_the_layout_names_the_plants_sensor_array_length() -> None:
    """`closed_loop_layout` imports no numba, so it restates the plant kernel's array length: held here."""
    from firmware_bridge.harness import closed_loop_layout
    from quav_sitl.physics import compiled

    assert closed_loop_layout.SENSOR_LEN == compiled._S_LEN


def test_a_paper_run_says_it_loads_its_closed_loop_kernel_and_how(tmp_path) -> None:
    """A first run compiles for 15-30 s: the log says so first, and afterwards whether it compiled."""
    out = tmp_path / "r.npz"
    run = subprocess.run(
        [sys.executable, "-m", "quav_sitl.tools.cli", "simulate", "--scenario", "paper-time-varying",
         "--controller", "se3", "--duration", "0.1", "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    err = run.stderr
    loading = err.index("loading the closed-loop kernel (se3) (a first run compiles it: 15-30 s)")
    ready = err.index("closed-loop kernel (se3) ready in ")
    assert loading < ready < err.index(f"wrote {out}"), err
    assert err[ready:].splitlines()[0].endswith(("s (compiled)", "s (from numba's cache)")), err
