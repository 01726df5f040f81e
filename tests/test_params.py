"""Parameter and scenario files: every shipped file loads; every bad file fails with its exact message."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from quav_sitl.contracts import params
from quav_sitl.contracts.config import (
    ConfigError,
    overrides_to_mapping,
    parse_override,
    read_toml,
    to_mapping,
)

DATA = Path(params.__file__).parents[1] / "data"


@pytest.mark.parametrize("name", params.shipped("scenarios"))
def test_every_shipped_scenario_loads_with_its_files(name: str) -> None:
    setup = params.load_setup(name)
    assert setup.scenario.name == name
    assert setup.scenario.mode in ("paper", "realistic")
    assert setup.scenario.rates.physics_hz % setup.scenario.rates.control_hz == 0


def test_the_scenarios_of_design_section_4_ship() -> None:
    wanted = {
        "paper-time-varying",
        "paper-constant",
        "paper-constant-infeasible",
        "sitl-time-varying",
        "sitl-constant",
        "hover",
        "interactive",
        "alert-ramp",
    }
    assert wanted <= set(params.shipped("scenarios"))
    modes = {n: params.load_scenario(n).mode for n in wanted}
    assert {n for n, m in modes.items() if m == "paper"} == {
        "paper-time-varying",
        "paper-constant",
        "paper-constant-infeasible",
    }


@pytest.mark.parametrize("kind", ["vehicles", "gains", "noise"])
def test_every_shipped_parameter_file_loads(kind: str) -> None:
    loader = {"vehicles": params.load_vehicle, "gains": params.load_gains, "noise": params.load_noise}[kind]
    names = params.shipped(kind)
    assert names
    for name in names:
        loader(name)


def test_paper_vehicle_is_the_plus_frame_of_eq_11() -> None:
    vehicle = params.load_vehicle("paper-plus")
    b = vehicle.motor.thrust_coeff_n_per_rad2_s2
    c = vehicle.motor.drag_coeff_nm_per_rad2_s2
    length = 0.5
    # eq. 10–11 maps ω_i² to [U1, Uφ, Uθ, Uψ]; the allocation maps thrusts F_i = b ω_i².
    eq11 = np.array(
        [
            [b, b, b, b],
            [0, b * length, 0, -b * length],
            [-b * length, 0, b * length, 0],
            [-c, c, -c, c],
        ]
    )
    np.testing.assert_allclose(vehicle.allocation_matrix() * b, eq11, rtol=1e-12, atol=1e-18)
    assert vehicle.inertia_kg_m2 == (0.0038, 0.0038, 0.008)


@pytest.mark.parametrize("name", params.shipped("vehicles"))
def test_allocation_inverse_is_the_pseudo_inverse_in_scalar_python(name: str) -> None:
    vehicle = params.load_vehicle(name)
    a = vehicle.allocation_matrix()
    inverse = np.array(vehicle.allocation_inverse())
    np.testing.assert_allclose(inverse, np.linalg.pinv(a), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a @ inverse, np.eye(4), atol=1e-12)
    assert all(type(v) is float for row in vehicle.allocation_inverse() for v in row)


def test_paper_vehicle_motor_constants_are_within_design_bounds() -> None:
    vehicle = params.load_vehicle("paper-plus")
    motor = vehicle.motor
    hover_speed = math.sqrt(3.5 * vehicle.gravity_mps2 / 4 / motor.thrust_coeff_n_per_rad2_s2)
    assert 0.015 <= motor.time_constant_s(hover_speed) <= 0.040
    assert 0.016 <= motor.yaw_coeff_m <= 0.06
    total = 4 * motor.thrust_max_n
    assert total == pytest.approx(2 * 3.5 * vehicle.gravity_mps2, rel=0.05)
    # the steady state of eq. 8 at full voltage reaches (about) the speed limit
    damping = motor.torque_constant_nm_per_a**2 / motor.resistance_ohm
    drive = motor.torque_constant_nm_per_a / motor.resistance_ohm * motor.voltage_max_v
    w = motor.speed_max_rad_s
    assert drive == pytest.approx(damping * w + motor.drag_coeff_nm_per_rad2_s2 * w**2, rel=0.01)


def test_px4_quadx_is_a_parameter_file_with_px4_motor_order() -> None:
    vehicle = params.load_vehicle("px4-quadx")
    x = [r.position_m[0] for r in vehicle.rotors]
    y = [r.position_m[1] for r in vehicle.rotors]
    spins = [r.spin for r in vehicle.rotors]
    # 1 front-right, 2 rear-left, 3 front-left, 4 rear-right; 1 and 2 counter-clockwise
    assert [s > 0 for s in x] == [True, False, True, False]
    assert [s > 0 for s in y] == [False, True, True, False]
    assert spins == ["ccw", "ccw", "cw", "cw"]


def test_paper_scenario_reads_eq_60_and_errata() -> None:
    s = params.load_scenario("paper-time-varying")
    assert s.reference.kind == "spiral"
    assert s.reference.yaw_rad == pytest.approx(math.pi / 3)
    assert s.mass.times_s == (0.0, 20.0, 40.0)  # erratum 10: steps at 20 s and 40 s
    assert [s.mass.mass_at(t) for t in (0.0, 19.999, 20.0, 39.9, 40.0, 60.0)] == [
        3.5,
        3.5,
        1.8,
        1.8,
        0.9,
        0.9,
    ]
    gains = params.load_gains(s.gains).smc
    assert (gains.c1, gains.gamma1, gains.gamma2, gains.c2, gains.eta2) == (4.0, 0.55, 0.15, 15.0, 0.25)
    assert gains.lambda1 == (3.0, 3.0, 3.0) and gains.lambda2 == (30.0, 30.0, 30.0)  # erratum 9
    assert gains.boundary_layer == 0.30
    assert 0 < gains.mass_min_kg < 0.9 and gains.mass_max_kg > 3.5  # erratum 7
    constant = params.load_scenario("paper-constant").disturbance.force_n
    assert constant.value == (0.35, 0.35, 0.45)  # erratum 11
    assert params.load_scenario("paper-constant-infeasible").disturbance.force_n.value[2] == 45.0


def test_round_trip_through_to_mapping() -> None:
    setup = params.load_setup("sitl-time-varying")
    again = params.from_mapping(params.Scenario, to_mapping(setup.scenario), source="x")
    assert again == setup.scenario


# ------------------------------------------------------------------------------------ bad files


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _vehicle_text(**replace: str) -> str:
    text = (DATA / "vehicles" / "paper-plus.toml").read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text


def _error(tmp_path: Path, kind: str, text: str, name: str = "bad.toml") -> str:
    path = _write(tmp_path, name, text)
    loader = {"vehicles": params.load_vehicle, "scenarios": params.load_scenario}[kind]
    with pytest.raises(ConfigError) as info:
        loader(str(path))
    return str(info.value)


def test_negative_mass_names_file_and_key(tmp_path: Path) -> None:
    msg = _error(tmp_path, "vehicles", _vehicle_text(**{"mass_kg = 3.5": "mass_kg = -1.0"}))
    assert msg == "bad.toml: key 'mass_kg': must be > 0, got -1.0"


def test_unknown_key(tmp_path: Path) -> None:
    msg = _error(tmp_path, "vehicles", _vehicle_text(**{"mass_kg = 3.5": "mass_kg = 3.5\nmas_kg = 3"}))
    assert msg.startswith("bad.toml: unknown key 'mas_kg' (expected one of: name, mass_kg, inertia_kg_m2,")


def test_unknown_nested_key(tmp_path: Path) -> None:
    text = _vehicle_text(**{"resistance_ohm = 0.1": "resistance_ohm = 0.1\nresistance = 3"})
    msg = _error(tmp_path, "vehicles", text)
    assert msg.startswith("bad.toml: unknown key 'motor.resistance' (expected one of: thrust_coeff")


def test_missing_key(tmp_path: Path) -> None:
    msg = _error(tmp_path, "vehicles", _vehicle_text(**{"mass_kg = 3.5\n": ""}))
    assert msg == "bad.toml: missing key 'mass_kg'"


def test_missing_nested_key(tmp_path: Path) -> None:
    msg = _error(tmp_path, "vehicles", _vehicle_text(**{"resistance_ohm = 0.1\n": ""}))
    assert msg == "bad.toml: missing key 'motor.resistance_ohm'"


def test_wrong_type(tmp_path: Path) -> None:
    msg = _error(tmp_path, "vehicles", _vehicle_text(**{"mass_kg = 3.5": 'mass_kg = "heavy"'}))
    assert msg == "bad.toml: key 'mass_kg': must be a number, got string"


def test_boolean_is_not_a_number(tmp_path: Path) -> None:
    msg = _error(tmp_path, "vehicles", _vehicle_text(**{"mass_kg = 3.5": "mass_kg = true"}))
    assert msg == "bad.toml: key 'mass_kg': must be a number, got boolean"


def test_wrong_vector_length(tmp_path: Path) -> None:
    text = _vehicle_text(**{"inertia_kg_m2 = [0.0038, 0.0038, 0.008]": "inertia_kg_m2 = [0.0038, 0.0038]"})
    msg = _error(tmp_path, "vehicles", text)
    assert msg == "bad.toml: key 'inertia_kg_m2': must have 3 elements, got 2"


def test_bad_element_inside_array_of_tables(tmp_path: Path) -> None:
    text = _vehicle_text(**{'spin = "cw"': 'spin = "sideways"'})
    msg = _error(tmp_path, "vehicles", text)
    assert msg == "bad.toml: key 'rotors[1].spin': must be one of 'ccw', 'cw', got 'sideways'"


def test_singular_rotor_layout(tmp_path: Path) -> None:
    # every rotor on the x axis: no roll authority
    text = _vehicle_text(**{"position_m = [0.0, 0.5, 0.0]": "position_m = [0.25, 0.0, 0.0]"}).replace(
        "position_m = [0.0, -0.5, 0.0]", "position_m = [-0.25, 0.0, 0.0]"
    )
    msg = _error(tmp_path, "vehicles", text)
    assert msg == (
        "bad.toml: key 'rotors': the rotor layout is singular: thrust, roll, pitch and yaw are not independent"
    )


def test_motor_order_must_be_a_permutation(tmp_path: Path) -> None:
    text = _vehicle_text(**{"motor_order = [0, 1, 2, 3]": "motor_order = [0, 1, 1, 3]"})
    msg = _error(tmp_path, "vehicles", text)
    assert msg == "bad.toml: key 'actuators.motor_order': must be a permutation of 0..3, got [0, 1, 1, 3]"


def _scenario_text(**replace: str) -> str:
    text = (DATA / "scenarios" / "sitl-time-varying.toml").read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text


def test_rate_that_does_not_divide_the_physics_rate(tmp_path: Path) -> None:
    msg = _error(tmp_path, "scenarios", _scenario_text(**{"control_hz = 250": "control_hz = 300"}))
    assert msg == "bad.toml: key 'rates.control_hz': 300 Hz does not divide physics_hz (1000 Hz)"


def test_unknown_mode(tmp_path: Path) -> None:
    msg = _error(tmp_path, "scenarios", _scenario_text(**{'mode = "realistic"': 'mode = "fast"'}))
    assert msg == "bad.toml: key 'mode': must be one of 'paper', 'realistic', got 'fast'"


def test_unknown_disturbance_kind(tmp_path: Path) -> None:
    text = _scenario_text(**{'kind = "sinusoid"\namplitude = [0.15': 'kind = "storm"\namplitude = [0.15'})
    msg = _error(tmp_path, "scenarios", text)
    assert msg == (
        "bad.toml: key 'disturbance.force_n.kind': must be one of 'none', 'constant', 'sinusoid', "
        "'ramp', 'gust', got 'storm'"
    )


def test_mass_schedule_must_start_at_zero_and_increase(tmp_path: Path) -> None:
    msg = _error(
        tmp_path,
        "scenarios",
        _scenario_text(**{"times_s = [0.0, 20.0, 40.0]": "times_s = [0.0, 40.0, 20.0]"}),
    )
    assert msg == "bad.toml: key 'mass.times_s': must be strictly increasing"
    msg = _error(
        tmp_path,
        "scenarios",
        _scenario_text(**{"times_s = [0.0, 20.0, 40.0]": "times_s = [1.0, 20.0, 40.0]"}),
    )
    assert msg == "bad.toml: key 'mass.times_s': must start at 0, got 1.0"
    msg = _error(
        tmp_path,
        "scenarios",
        _scenario_text(**{"values_kg = [3.5, 1.8, 0.9]": "values_kg = [3.5, -1.8, 0.9]"}),
    )
    assert msg == "bad.toml: key 'mass.values_kg[1]': must be > 0, got -1.8"


def test_invalid_toml_syntax_and_missing_file(tmp_path: Path) -> None:
    msg = _error(tmp_path, "scenarios", "name = ")
    assert msg.startswith(f"{tmp_path / 'bad.toml'}: invalid TOML: ")
    with pytest.raises(ConfigError) as info:
        read_toml(tmp_path / "absent.toml")
    assert str(info.value) == f"{tmp_path / 'absent.toml'}: no such file"


def test_unknown_shipped_name() -> None:
    with pytest.raises(ConfigError) as info:
        params.load_scenario("no-such-scenario")
    assert str(info.value).startswith(
        "unknown scenario 'no-such-scenario' (shipped: alert-ramp, external, hover,"
    )


def test_scenario_path_resolves_its_files_relative_to_itself(tmp_path: Path) -> None:
    (tmp_path / "my-vehicle.toml").write_text(_vehicle_text(**{"mass_kg = 3.5": "mass_kg = 2.0"}))
    _write(tmp_path, "mine.toml", _scenario_text(**{'vehicle = "paper-plus"': 'vehicle = "my-vehicle.toml"'}))
    setup = params.load_setup(str(tmp_path / "mine.toml"))
    assert setup.vehicle.mass_kg == 2.0


# ------------------------------------------------------------------------------------ overrides


def test_set_overrides_reach_scenario_and_its_files() -> None:
    overrides = overrides_to_mapping(
        ["duration_s=5", "rates.telemetry_hz=25", "gains.smc.c1=5.5", "vehicle.mass_kg=2", "noise=none"]
    )
    setup = params.load_setup("sitl-time-varying", overrides=overrides)
    assert setup.scenario.duration_s == 5.0
    assert setup.scenario.rates.telemetry_hz == 25
    assert setup.gains.smc.c1 == 5.5
    assert setup.vehicle.mass_kg == 2.0
    assert setup.noise.name == "none"


def test_bad_override_is_reported_like_a_bad_file() -> None:
    with pytest.raises(ConfigError) as info:
        params.load_setup("hover", overrides=overrides_to_mapping(["rates.control_hz=7"]))
    assert str(info.value) == "hover.toml: key 'rates.control_hz': 7 Hz does not divide physics_hz (1000 Hz)"


def test_parse_override_values() -> None:
    assert parse_override("a.b=10") == ("a.b", 10)
    assert parse_override("x=1.5") == ("x", 1.5)
    assert parse_override("flag=true") == ("flag", True)
    assert parse_override("v=[1, 2]") == ("v", [1, 2])
    assert parse_override("mode=peer") == ("mode", "peer")
    assert parse_override('s="quoted text"') == ("s", "quoted text")
    with pytest.raises(ConfigError, match=r"expected key=value"):
        parse_override("novalue")
    with pytest.raises(ConfigError, match=r"the key has an empty part"):
        parse_override("a..b=1")


def test_set_can_change_a_tagged_tables_kind() -> None:
    overrides = overrides_to_mapping(["disturbance.force_n.kind=none"])
    setup = params.load_setup("sitl-time-varying", overrides=overrides)
    assert setup.scenario.disturbance.force_n == params.NoDisturbance()
    overrides = overrides_to_mapping(
        ["disturbance.force_n.kind=constant", "disturbance.force_n.value=[1, 2, 3]"]
    )
    setup = params.load_setup("sitl-time-varying", overrides=overrides)
    assert setup.scenario.disturbance.force_n.value == (1.0, 2.0, 3.0)


def test_physics_rate_must_give_whole_microsecond_steps(tmp_path: Path) -> None:
    text = _scenario_text(
        **{"physics_hz = 1000": "physics_hz = 3000", "control_hz = 250": "control_hz = 300"}
    )
    msg = _error(tmp_path, "scenarios", text)
    assert (
        msg == "bad.toml: key 'rates.physics_hz': 3000 Hz does not divide 1000000 (sim time counts whole µs)"
    )
