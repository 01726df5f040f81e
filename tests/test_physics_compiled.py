"""The compiled plant (numba) against the pure-Python reference, bit for bit (STYLE.md lesson 7).

"Bit for bit" is checked with ``repr``: distinct floats have distinct reprs (−0.0 and 0.0 included), and
a numpy scalar where a Python float belongs would show too.
"""

from __future__ import annotations

import importlib.util
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quav_sitl.contracts.params import load_setup, shipped
from quav_sitl.physics import (
    Plant,
    RotorCommand,
    WrenchCommand,
    backend,
    build_model,
    dynamics,
    rotor_command_for_wrench,
)
from quav_sitl.physics.disturbances import GustProcess
from quav_sitl.physics.model import N_BODY
from quav_sitl.physics.sensors import BLOCK, SensorModel

COMPILED = backend.compiled_available()
needs_numba = pytest.mark.skipif(not COMPILED, reason="numba is not installed: the reference alone runs")
SCENARIOS = shipped("scenarios")
G = 9.81


def pair(name: str, **kwargs: object) -> tuple[Plant, Plant]:
    setup = load_setup(name)
    return Plant(setup, backend="compiled", **kwargs), Plant(setup, backend="reference", **kwargs)  # type: ignore[arg-type]


def same(a: object, b: object) -> None:
    assert repr(a) == repr(b)


def open_loop_commands(plant: Plant, ticks: int, seed: int) -> list[RotorCommand | WrenchCommand]:
    """A deterministic command sequence: the trim of the scheduled mass, jittered (the vehicle wanders,
    sometimes falls and lands); on the ground, a spin-up to take-off; a few invalid commands."""
    rng = np.random.default_rng(seed)
    model, vehicle = plant.model, plant.setup.vehicle
    dt = plant.steps_per_tick / model.physics_hz
    out: list[RotorCommand | WrenchCommand] = []
    for k in range(ticks):
        mass = model.mass_at(k * dt)
        lift = (0.0 if k < 50 else 1.15) if plant.state.on_ground and k < 200 else 1.0
        torque = tuple(float(v) for v in rng.normal(0.0, 2e-3, 3))
        if model.actuation == "rotors":
            if lift == 0.0:
                out.append(RotorCommand(voltage_v=(0.0,) * model.n_rotors))
                continue
            base = rotor_command_for_wrench(vehicle, lift * mass * G, torque).voltage_v  # type: ignore[arg-type]
            volts = [u * (1.0 + 0.02 * float(rng.normal())) for u in base]
            if k % 97 == 13:
                volts[k % len(volts)] = (math.nan, math.inf, -math.inf, -0.0, 99.0)[k % 5]
            out.append(RotorCommand(voltage_v=tuple(volts)))
        else:
            thrust = lift * mass * G * (1.0 + 0.01 * float(rng.normal()))
            if k % 997 == 13:
                thrust = math.nan
            out.append(WrenchCommand(thrust_n=thrust, torque_body_nm=torque))  # type: ignore[arg-type]
    return out


def fly_and_compare(a: Plant, b: Plant, commands: list[RotorCommand | WrenchCommand]) -> None:
    for k, cmd in enumerate(commands):
        same(a.advance_tick(cmd), b.advance_tick(cmd))
        same(a.sensors(), b.sensors())
        if a.gps_due:
            same(a.gps(), b.gps())
        if k % 25 == 0:
            same(a.truth(), b.truth())
    same(a.truth(), b.truth())
    same(a.sensor_model.biases, b.sensor_model.biases)
    assert (a.invalid_commands, a.t_us, a.state.on_ground) == (b.invalid_commands, b.t_us, b.state.on_ground)


# --------------------------------------------------------------------------------------- backend selection


def test_backend_parameter_and_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    setup = load_setup("hover")
    monkeypatch.setenv("QUAV_PHYSICS", "reference")
    assert Plant(setup).backend == "reference"
    monkeypatch.setenv("QUAV_PHYSICS", "fast")
    with pytest.raises(
        ValueError, match=r"^QUAV_PHYSICS must be one of 'auto', 'compiled', 'reference', got 'fast'$"
    ):
        Plant(setup)
    with pytest.raises(
        ValueError, match=r"^backend must be one of 'auto', 'compiled', 'reference', got 'numba'$"
    ):
        Plant(setup, backend="numba")
    assert Plant(setup, backend="reference").backend == "reference"  # the parameter wins
    monkeypatch.setenv("QUAV_PHYSICS", "")
    assert Plant(setup).backend == ("compiled" if COMPILED else "reference")


def test_auto_falls_back_and_compiled_explains(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("QUAV_PHYSICS", raising=False)
    monkeypatch.setattr(backend, "_load", lambda: (None, "ImportError: No module named 'numba'"))
    setup = load_setup("hover")
    assert Plant(setup).backend == "reference"
    with pytest.raises(
        RuntimeError, match=r"^backend 'compiled' needs numba: ImportError: No module named 'numba'$"
    ):
        Plant(setup, backend="compiled")


def test_without_numba_the_reference_flies() -> None:
    code = (
        "import sys\n"
        "sys.modules['numba'] = None  # as if it were not installed\n"
        "from quav_sitl.contracts.params import load_setup\n"
        "from quav_sitl.physics import Plant\n"
        "p = Plant(load_setup('hover'))\n"
        "p.advance_tick(p.last_command)\n"
        "print(p.backend, p.tick)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "QUAV_PHYSICS"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["reference", "1"]
    assert "compiled physics unavailable" in done.stderr and "using the pure-Python reference" in done.stderr


def test_compiled_is_used_when_numba_is_installed() -> None:
    if importlib.util.find_spec("numba") is None:
        pytest.skip("numba is not installed")
    assert COMPILED, backend._load()[1]  # e.g. no writable cache directory: say why
    assert Plant(load_setup("hover")).backend == "compiled"


@needs_numba
def test_no_writable_cache_directory_falls_back_to_the_reference(tmp_path: Path) -> None:
    import numba

    if not hasattr(numba.config, "CACHE_LOCATOR_CLASSES"):
        pytest.skip("this numba cannot be told which cache locators to try")
    blocker = tmp_path / "file"
    blocker.write_text("")  # a cache directory below a file cannot be created
    env = {k: v for k, v in os.environ.items() if k != "QUAV_PHYSICS"}
    env |= {
        "NUMBA_CACHE_LOCATOR_CLASSES": "UserProvidedCacheLocator",
        "NUMBA_CACHE_DIR": str(blocker / "cache"),
    }
    code = "from quav_sitl.contracts.params import load_setup\nfrom quav_sitl.physics import Plant\nprint(Plant(load_setup('hover')).backend)\n"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["reference"]
    assert "RuntimeError: cannot cache function" in done.stderr


@needs_numba
def test_kernels_are_cached_and_keep_ieee_semantics() -> None:
    from quav_sitl.physics import compiled

    for kernel in (compiled.advance, compiled.now, compiled.sense, compiled.imu, compiled._imu):
        assert kernel.stats.cache_path is not None  # @njit(cache=True)
        assert not kernel.targetoptions.get("fastmath")


# --------------------------------------------------------------------------------------- bit for bit: flights


@needs_numba
@pytest.mark.parametrize("name", SCENARIOS)
def test_open_loop_flight_equals_reference(name: str) -> None:
    a, b = pair(name, seed=5)
    seconds = 1.0 if a.model.actuation == "wrench" else 4.0  # 4000 and 1000 ticks
    ticks = round(seconds * a.setup.scenario.rates.control_hz)
    commands = open_loop_commands(b, ticks, seed=len(name))
    fly_and_compare(a, b, commands)


@needs_numba
@pytest.mark.parametrize("name", ["sitl-time-varying", "sitl-gust", "interactive", "paper-time-varying"])
def test_single_steps_resets_and_given_states_equal_reference(name: str) -> None:
    a, b = pair(name, seed=2)
    commands = open_loop_commands(b, 300, seed=9)
    for k, cmd in enumerate(commands[:100]):
        for p in (a, b):
            p.advance_tick(cmd)
            if k % 7 == 0:
                p.step_physics(cmd)
                p.step_physics()
        same(a.state, b.state)
        same(a.sensors(), b.sensors())
    same(a.truth(), b.truth())
    for p in (a, b):
        p.reset(seed=11)
    fly_and_compare(a, b, commands[100:200])
    state = b.state._replace(pos_enu_m=(1, 2, 3), vel_enu_mps=(0, 0, 0))  # ints, as a caller may give
    for p in (a, b):
        p.reset(state=state)
    same(a.truth(), b.truth())
    fly_and_compare(a, b, commands[200:])


@needs_numba
def test_gust_streams_and_given_generators_equal_reference() -> None:
    setup = load_setup("sitl-gust")
    plants = [
        Plant(
            setup, backend=kind, disturbance_rng=np.random.default_rng(1), sensor_rng=np.random.default_rng(2)
        )
        for kind in ("compiled", "reference")
    ]
    commands = open_loop_commands(plants[1], 500, seed=4)
    other = [np.random.default_rng(8), np.random.default_rng(8)]
    for k, cmd in enumerate(commands):
        for p, r in zip(plants, other, strict=True):
            p.advance_tick(cmd)
            if k % 50 == 49:
                p.sensors(r)  # a caller's generator for one call: a new block, then back
        same(plants[0].sensors(), plants[1].sensors())
        same(plants[0].truth(), plants[1].truth())
    same(plants[0].disturbance_rng.standard_normal(), plants[1].disturbance_rng.standard_normal())


@needs_numba
@pytest.mark.parametrize(
    ("name", "seconds"),
    [
        ("sitl-time-varying", 24.0),  # through the mass change at 20 s (eq. 61)
        ("paper-time-varying", 2.0),
        pytest.param("sitl-time-varying", 60.0, marks=pytest.mark.slow),
        pytest.param("sitl-gust", 30.0, marks=pytest.mark.slow),
    ],
)
def test_closed_loop_flight_equals_reference(
    name: str, seconds: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    from firmware_bridge.harness.simulate import run_setup

    setup = load_setup(name)
    results = []
    for kind in ("compiled", "reference"):
        monkeypatch.setenv("QUAV_PHYSICS", kind)
        results.append(run_setup(setup, duration_s=seconds))
    a, b = results
    assert a.metadata["status"] == "completed" and a.metadata["ticks"] == b.metadata["ticks"]
    assert a.arrays.keys() == b.arrays.keys()
    for key, col in a.arrays.items():
        other = b.arrays[key]
        assert col.dtype == other.dtype and col.shape == other.shape, key
        assert col.tobytes() == other.tobytes(), key


# --------------------------------------------------------------------------------------- bit for bit: one step


def _random_state(rng: np.random.Generator, n_rot: int, *, grounded: bool) -> list[float]:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    if grounded:
        yaw = rng.uniform(-math.pi, math.pi)
        x = [*rng.normal(size=2), 0.0, 0.0, 0.0, 0.0, math.cos(yaw), 0.0, 0.0, math.sin(yaw),
             0.0, 0.0, 0.0, *rng.uniform(0, 1000, n_rot)]  # fmt: skip
    else:
        x = [*rng.normal(size=6), *q, *rng.normal(0, 3, 3), *rng.uniform(-50, 1100, n_rot)]
    return [float(v) for v in x]


@needs_numba
@pytest.mark.parametrize("vehicle", ["paper-plus", "px4-quadx"])
@pytest.mark.parametrize("actuation", ["rotors", "wrench"])
@pytest.mark.parametrize("name", ["sitl-time-varying", "sitl-constant", "alert-ramp", "hover", "sitl-gust"])
def test_kernel_step_equals_dynamics_step_vector(name: str, actuation: str, vehicle: str) -> None:
    from quav_sitl.physics import compiled

    setup = load_setup(name, overrides={"vehicle": vehicle})
    model = build_model(setup, actuation=actuation)
    k = dynamics.constants(model)
    h = model.dt_s
    rng = np.random.default_rng(7)
    n_rot = model.n_rotors if actuation == "rotors" else 0
    for trial in range(300):
        gusts = []
        for gust, scale in ((model.force_gust, 1.0), (model.torque_gust, model.torque_scale)):
            if gust is None:
                gusts.append(None)
            else:
                start = GustProcess.start(gust, h, rng, scale=scale)
                gusts.append(GustProcess(start.mean, start.sigma, start.decay, start.drive, start.x))
        gf, gg = gusts
        grounded = trial % 3 == 0
        x = _random_state(rng, n_rot, grounded=grounded)
        if actuation == "rotors":
            act = tuple(float(u) for u in rng.uniform(0, 16.9, n_rot))
        else:
            act = (float(rng.uniform(0, 60)), *(float(v) for v in rng.normal(0, 0.2, 3)))
        step = int(rng.integers(0, 61 * model.physics_hz))
        if trial % 10 == 1:
            step = 20 * model.physics_hz - 1  # the step before the mass changes
        t = step / model.physics_hz
        dist = dynamics.disturbance_samples(
            model, t, h, None if gf is None else gf.value(), None if gg is None else gg.value()
        )
        ref, ref_ground = dynamics.step_vector(model, k, x, grounded, act, t, h, dist)
        m = compiled.pack_model(model, gf, gg)
        xa = compiled.state_array(x, gf, gg, 1)
        normals = rng.standard_normal(6)
        xa[N_BODY + n_rot + 6 :] = normals
        got_ground = compiled.advance(xa, act, m, step, 1, grounded)
        same((xa[: N_BODY + n_rot].tolist(), got_ground), (ref, ref_ground))
        col = 0
        for i, gust in enumerate(gusts):  # GustProcess.advance with the same normals
            if gust is not None:
                a, n = gust.decay, normals[col : col + 3].tolist()
                want = [a * gust.x[j] + gust.drive[j] * n[j] for j in range(3)]
                same(xa[N_BODY + n_rot + 3 * i : N_BODY + n_rot + 3 * i + 3].tolist(), want)
                col += 3


# --------------------------------------------------------------------------------------- bit for bit: sensors


@needs_numba
@pytest.mark.parametrize("noise", ["realistic", "none"])
def test_compiled_sensor_model_equals_reference(noise: str) -> None:
    from quav_sitl.physics.compiled import CompiledSensorModel

    setup = load_setup("hover", overrides={"noise": noise})
    models = [cls(setup.noise, imu_rate_hz=250, gps_rate_hz=10) for cls in (CompiledSensorModel, SensorModel)]
    rngs = [np.random.default_rng(3), np.random.default_rng(3)]
    others = [np.random.default_rng(4), np.random.default_rng(4)]
    for s, r in zip(models, rngs, strict=True):
        s.reset(r)
    same(models[0].biases, models[1].biases)
    inputs = np.random.default_rng(5)
    for k in range(2 * BLOCK + 10):  # across block boundaries, and a switch of generator
        q = inputs.normal(size=4)
        q /= np.linalg.norm(q)
        args = (k * 4000, tuple(inputs.normal(0, 50, 3).tolist()), tuple(q.tolist()),
                tuple(inputs.normal(size=3).tolist()), tuple(inputs.normal(0, 5, 3).tolist()))  # fmt: skip
        got = [s.imu(*args, others[i] if 100 <= k < 103 else rngs[i]) for i, s in enumerate(models)]
        same(*got)
    same(models[0].biases, models[1].biases)
    same(rngs[0].standard_normal(), rngs[1].standard_normal())


@needs_numba
def test_rotor_command_clamp_equals_actuation_of() -> None:
    a, b = pair("hover")
    vmax = a.model.voltage_max_v
    for u in (math.nan, math.inf, -math.inf, -0.0, 0.0, -1e-300, 5e-324, vmax, vmax * (1 + 1e-16), 1e9, 7):
        cmd = RotorCommand(voltage_v=(u, 3.0, 4.0, 5.0))
        for p in (a, b):
            before = p.last_command
            p.advance_tick(cmd)
            want = dynamics.actuation_of(p.model, cmd)
            if all(math.isfinite(v) for v in want):
                same(p.last_command.voltage_v, want)  # type: ignore[union-attr]
            else:
                assert p.last_command == before
        same(a.state, b.state)
    assert a.invalid_commands == b.invalid_commands == 1
