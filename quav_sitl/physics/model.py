"""The plant's named state, its commands and its compiled model (constants ready for the integrator)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

from quav_sitl.contracts.frames import euler_to_quat
from quav_sitl.contracts.params import GustDisturbance, Scenario, Setup, Vehicle
from quav_sitl.physics.disturbances import Profile, make_profile

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Actuation = Literal["wrench", "rotors"]
N_BODY = 13  # pos(3) vel(3) q(4) omega(3); rotor speeds follow in the packed vector


class PlantState(NamedTuple):
    """The plant's state. World ENU, body FLU; ``q_wxyz`` takes body vectors to the world.

    ``rotor_speed_rad_s`` is one entry per rotor of `Vehicle.rotors` with rotor actuation, empty with the
    ideal wrench. ``on_ground``: resting on the ground plane z = 0 (held there until thrust lifts it).
    Immutable (a NamedTuple, cheap to create at every tick); use the field names, not indices.
    """

    pos_enu_m: Vec3
    vel_enu_mps: Vec3
    q_wxyz: Quat
    omega_body_rad_s: Vec3
    rotor_speed_rad_s: tuple[float, ...] = ()
    on_ground: bool = False

    def to_vector(self) -> tuple[float, ...]:
        """The packed vector: pos, vel, q, omega, rotor speeds (13 + n floats)."""
        return (
            *self.pos_enu_m,
            *self.vel_enu_mps,
            *self.q_wxyz,
            *self.omega_body_rad_s,
            *self.rotor_speed_rad_s,
        )

    @staticmethod
    def from_vector(x: tuple[float, ...] | list[float], *, on_ground: bool = False) -> PlantState:
        return PlantState(
            (x[0], x[1], x[2]), (x[3], x[4], x[5]), (x[6], x[7], x[8], x[9]), (x[10], x[11], x[12]),
            tuple(x[13:]), on_ground,
        )  # fmt: skip


@dataclass(frozen=True)
class WrenchCommand:
    """Ideal actuation (paper mode): thrust U1 along body z (N) and a body torque τ_body (N·m, FLU).

    τ_body is eq. 11's left side; a controller working in U2 coordinates sends W⁻ᵀ·U2 (docs/design.md §3.2).
    """

    thrust_n: float
    torque_body_nm: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RotorCommand:
    """Rotor actuation (realistic mode): the voltage u of eq. 8 per rotor, indexed as `Vehicle.rotors`."""

    voltage_v: tuple[float, ...]


Command = WrenchCommand | RotorCommand


@dataclass(frozen=True)
class PlantModel:
    """Everything the integrator needs, compiled once from a vehicle and a scenario.

    ``rotor_x_coeffs[i]``, ``rotor_y_coeffs[i]``, ``rotor_z_coeffs[i]`` are the torque per newton of
    rotor i's thrust about body x, y, z: row 2–4 of `Vehicle.allocation_matrix` (eqs. 10–11).
    """

    vehicle: Vehicle
    scenario: Scenario
    actuation: Actuation
    gravity_mps2: float
    inertia_kg_m2: Vec3
    n_rotors: int
    thrust_coeff: float  # b (eq. 9)
    drag_coeff: float  # c (τd = c·ω², eq. 8)
    back_emf_damping: float  # kr²/ρ (eq. 8)
    voltage_gain: float  # kr/ρ (eq. 8)
    inv_rotor_inertia: float  # 1/Jr
    speed_min_rad_s: float
    speed_max_rad_s: float
    voltage_max_v: float
    rotor_x_coeffs: tuple[float, ...]
    rotor_y_coeffs: tuple[float, ...]
    rotor_z_coeffs: tuple[float, ...]
    force_profile: Profile
    torque_profile: Profile
    force_gust: GustDisturbance | None
    torque_gust: GustDisturbance | None
    torque_scale: float
    physics_hz: int

    @property
    def dt_s(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def has_gust(self) -> bool:
        return self.force_gust is not None or self.torque_gust is not None

    def mass_at(self, t_s: float) -> float:
        """The mass (kg) of the scenario's schedule at ``t_s`` (eq. 61 for the paper scenarios)."""
        return self.scenario.mass.mass_at(t_s)


def build_model(setup: Setup, *, actuation: Actuation | None = None) -> PlantModel:
    """Compile a `Setup`; ``actuation`` defaults to the scenario's mode (paper: wrench, realistic: rotors)."""
    vehicle, scenario = setup.vehicle, setup.scenario
    if actuation is None:
        actuation = "wrench" if scenario.mode == "paper" else "rotors"
    motor = vehicle.motor
    alloc = vehicle.allocation_matrix()
    dist = scenario.disturbance
    return PlantModel(
        vehicle=vehicle,
        scenario=scenario,
        actuation=actuation,
        gravity_mps2=vehicle.gravity_mps2,
        inertia_kg_m2=vehicle.inertia_kg_m2,
        n_rotors=len(vehicle.rotors),
        thrust_coeff=motor.thrust_coeff_n_per_rad2_s2,
        drag_coeff=motor.drag_coeff_nm_per_rad2_s2,
        back_emf_damping=motor.torque_constant_nm_per_a**2 / motor.resistance_ohm,
        voltage_gain=motor.torque_constant_nm_per_a / motor.resistance_ohm,
        inv_rotor_inertia=1.0 / motor.rotor_inertia_kg_m2,
        speed_min_rad_s=motor.speed_min_rad_s,
        speed_max_rad_s=motor.speed_max_rad_s,
        voltage_max_v=motor.voltage_max_v,
        rotor_x_coeffs=tuple(float(v) for v in alloc[1]),
        rotor_y_coeffs=tuple(float(v) for v in alloc[2]),
        rotor_z_coeffs=tuple(float(v) for v in alloc[3]),
        force_profile=make_profile(dist.force_n),
        torque_profile=make_profile(dist.torque_nm, scale=dist.torque_scale),
        force_gust=dist.force_n if isinstance(dist.force_n, GustDisturbance) else None,
        torque_gust=dist.torque_nm if isinstance(dist.torque_nm, GustDisturbance) else None,
        torque_scale=dist.torque_scale,
        physics_hz=scenario.rates.physics_hz,
    )


# --------------------------------------------------------------------------------------- inverse models


def steady_voltage(model: PlantModel | Vehicle, speed_rad_s: float) -> float:
    """The voltage whose steady state of eq. 8 is ``speed_rad_s``: u = kr·ω + (ρ/kr)·c·ω²."""
    motor = model.vehicle.motor if isinstance(model, PlantModel) else model.motor
    kr, rho = motor.torque_constant_nm_per_a, motor.resistance_ohm
    return (
        kr * speed_rad_s + rho / kr * motor.drag_coeff_nm_per_rad2_s2 * speed_rad_s * speed_rad_s
    )  # (eq. 8)


def rotor_thrusts_for_wrench(vehicle: Vehicle, thrust_n: float, torque_body_nm: Vec3) -> tuple[float, ...]:
    """Rotor thrusts F_i giving [U1, τ] (the least-norm inverse of the allocation; eqs. 10–11)."""
    w = (thrust_n, *torque_body_nm)
    return tuple(
        math.fsum(a * b for a, b in zip(row, w, strict=True)) for row in vehicle.allocation_inverse()
    )


def rotor_command_for_wrench(vehicle: Vehicle, thrust_n: float, torque_body_nm: Vec3) -> RotorCommand:
    """The steady-state rotor voltages for a wrench (no clipping: a negative thrust raises ValueError)."""
    b = vehicle.motor.thrust_coeff_n_per_rad2_s2
    volts = []
    for f in rotor_thrusts_for_wrench(vehicle, thrust_n, torque_body_nm):
        if f < 0.0:
            raise ValueError(f"wrench needs a negative rotor thrust ({f!r} N)")
        volts.append(steady_voltage(vehicle, math.sqrt(f / b)))
    return RotorCommand(voltage_v=tuple(volts))


def rotor_command_from_controls(vehicle: Vehicle, controls: tuple[float, ...] | list[float]) -> RotorCommand:
    """Map the simulator protocol's ``controls[i]`` in [0, 1] onto rotor voltages (`Vehicle.actuators`).

    ``voltage``: u = c·voltage_max; ``speed``: the steady voltage of ω = c·speed_max (an ESC holding
    speed, still with eq. 8's lag). Values are clamped to [0, 1]; NaN counts as 0. Extra entries beyond
    the rotor count are ignored (HIL_ACTUATOR_CONTROLS has 16); too few raise ValueError.
    """
    actuators = vehicle.actuators
    order = actuators.motor_order
    n = len(vehicle.rotors)
    if len(controls) < n:
        raise ValueError(f"need {n} controls, got {len(controls)}")
    motor = vehicle.motor
    vmax = motor.voltage_max_v
    volts = [0.0] * n
    by_voltage = actuators.command == "voltage"
    for i in range(n):  # once per tick in SITL: lookups hoisted, min(c, 1.0) written as its comparison
        c = float(controls[i])
        c = 0.0 if not c > 0.0 else (1.0 if 1.0 < c else c)  # NaN → 0
        if by_voltage:
            volts[order[i]] = c * vmax
        else:
            volts[order[i]] = min(steady_voltage(vehicle, c * motor.speed_max_rad_s), vmax)
    return RotorCommand(voltage_v=tuple(volts))


def hover_speed(vehicle: Vehicle, mass_kg: float) -> float:
    """The rotor speed at which the rotors together carry ``mass_kg`` (equal shares)."""
    return math.sqrt(
        mass_kg * vehicle.gravity_mps2 / (len(vehicle.rotors) * vehicle.motor.thrust_coeff_n_per_rad2_s2)
    )


def initial_state(model: PlantModel) -> PlantState:
    """The scenario's initial state. Airborne rotors start at the hover speed of the initial mass
    (equal shares when that is the trim, as in the shipped symmetric airframes); on the ground, stopped.
    """
    init = model.scenario.initial
    on_ground = init.on_ground
    if model.actuation == "rotors":
        if on_ground:
            rotors = (0.0,) * model.n_rotors
        else:
            thrusts = rotor_thrusts_for_wrench(
                model.vehicle, model.mass_at(0.0) * model.gravity_mps2, (0.0, 0.0, 0.0)
            )
            b = model.thrust_coeff
            rotors = tuple(math.sqrt(max(f, 0.0) / b) for f in thrusts)
    else:
        rotors = ()
    return PlantState(
        pos_enu_m=init.pos_enu_m,
        vel_enu_mps=(0.0, 0.0, 0.0) if on_ground else init.vel_enu_mps,
        q_wxyz=euler_to_quat(init.euler_rad),
        omega_body_rad_s=(0.0, 0.0, 0.0) if on_ground else init.rates_rad_s,
        rotor_speed_rad_s=rotors,
        on_ground=on_ground,
    )
