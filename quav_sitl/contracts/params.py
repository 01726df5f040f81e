"""Parameter and scenario files: frozen, validated dataclasses loaded from TOML.

Four kinds of file ship in ``quav_sitl/data/``, each loaded by name or by path:

- ``vehicles/<name>.toml`` → `Vehicle`: mass, inertia, motor constants (eqs. 8–9), rotor geometry;
- ``gains/<name>.toml`` → `ControllerGains`: the controllers' gains;
- ``noise/<name>.toml`` → `NoiseProfile`: sensor noise;
- ``scenarios/<name>.toml`` → `Scenario`: a run — mode, files above, rates, initial state, mass
  schedule, disturbances, reference, duration, seed.

`load_setup` loads a scenario together with the vehicle, gains and noise files it names, applying
``--set`` overrides. All errors are `ConfigError`s naming the file and the key (see
`quav_sitl.contracts.config`).
Frames: ENU world, FLU body (docs/design.md §2). Units are in the field names.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from quav_sitl.contracts.config import ConfigError, InvalidValue, from_mapping, merge, read_toml

Vec3 = tuple[float, float, float]


class FidelityMode(enum.StrEnum):
    """A scenario's fidelity (docs/design.md §4); equal to its string (``FidelityMode.PAPER == "paper"``)."""

    PAPER = "paper"  # ideal wrench, the exact state handed to the controller
    REALISTIC = "realistic"  # rotors, sensors, the estimator, MAVLink in between


class StateSource(enum.StrEnum):
    """What a realistic-mode controller flies on: the estimator's output or the plant's truth."""

    ESTIMATE = "estimate"  # the estimator on HIL_SENSOR / HIL_GPS
    TRUTH = "truth"  # the plant's truth (ODOMETRY, or the exact state in process)


KINDS = ("vehicles", "gains", "noise", "scenarios")


def _positive(key: str, value: float) -> None:
    if not value > 0:
        raise InvalidValue(key, f"must be > 0, got {value!r}")


def _non_negative(key: str, value: float) -> None:
    if not value >= 0:
        raise InvalidValue(key, f"must be >= 0, got {value!r}")


def _positive_vec(key: str, values: tuple[float, ...]) -> None:
    for i, v in enumerate(values):
        if not v > 0:
            raise InvalidValue(f"{key}[{i}]", f"must be > 0, got {v!r}")


def _non_negative_vec(key: str, values: tuple[float, ...]) -> None:
    for i, v in enumerate(values):
        if not v >= 0:
            raise InvalidValue(f"{key}[{i}]", f"must be >= 0, got {v!r}")


# --------------------------------------------------------------------------------------------- vehicle


@dataclass(frozen=True)
class Rotor:
    """One rotor: hub position in the body frame (FLU, m) and its spin direction seen from above."""

    position_m: Vec3
    spin: Literal["ccw", "cw"]

    @property
    def yaw_sign(self) -> float:
        """Sign of the reaction (drag) torque about body z: a CCW rotor yaws the body clockwise."""
        return -1.0 if self.spin == "ccw" else 1.0


@dataclass(frozen=True)
class Motor:
    """The DC motor and propeller of eqs. 8–9, the same for every rotor.

    Jr·ω̇ = −(kr²/ρ)·ω − c·ω² + (kr/ρ)·u (eq. 8 with the load τd = c·ω²); thrust F = b·ω² (eq. 9).
    """

    thrust_coeff_n_per_rad2_s2: float  # b
    drag_coeff_nm_per_rad2_s2: float  # c
    rotor_inertia_kg_m2: float  # Jr
    torque_constant_nm_per_a: float  # kr (also the back-EMF constant, V·s/rad)
    resistance_ohm: float  # ρ
    voltage_max_v: float
    speed_min_rad_s: float
    speed_max_rad_s: float

    def __post_init__(self) -> None:
        for name in (
            "thrust_coeff_n_per_rad2_s2",
            "drag_coeff_nm_per_rad2_s2",
            "rotor_inertia_kg_m2",
            "torque_constant_nm_per_a",
            "resistance_ohm",
            "voltage_max_v",
            "speed_max_rad_s",
        ):
            _positive(name, getattr(self, name))
        _non_negative("speed_min_rad_s", self.speed_min_rad_s)
        if not self.speed_min_rad_s < self.speed_max_rad_s:
            raise InvalidValue(
                "speed_min_rad_s",
                f"must be < speed_max_rad_s ({self.speed_max_rad_s!r}), got {self.speed_min_rad_s!r}",
            )

    @property
    def yaw_coeff_m(self) -> float:
        """κ = c/b: reaction torque per newton of thrust."""
        return self.drag_coeff_nm_per_rad2_s2 / self.thrust_coeff_n_per_rad2_s2

    @property
    def thrust_max_n(self) -> float:
        return self.thrust_coeff_n_per_rad2_s2 * self.speed_max_rad_s**2

    def time_constant_s(self, speed_rad_s: float) -> float:
        """Time constant of eq. 8 linearised at ``speed_rad_s``: Jr / (kr²/ρ + 2·c·ω)."""
        damping = self.torque_constant_nm_per_a**2 / self.resistance_ohm
        return self.rotor_inertia_kg_m2 / (damping + 2.0 * self.drag_coeff_nm_per_rad2_s2 * speed_rad_s)


@dataclass(frozen=True)
class Actuators:
    """How the simulator protocol's ``controls[i]`` in [0, 1] map onto this vehicle's rotors.

    ``motor_order[i]`` is the rotor (index into `Vehicle.rotors`) driven by ``controls[i]``.
    ``command`` says what a control value means: ``voltage`` (u = controls·voltage_max_v, eq. 8) or
    ``speed`` (ω = controls·speed_max_rad_s, as third-party PX4 simulators map it).
    """

    motor_order: tuple[int, ...] = (0, 1, 2, 3)
    command: Literal["voltage", "speed"] = "voltage"


@dataclass(frozen=True)
class Vehicle:
    """A multirotor: rigid body, motors and rotor geometry (ENU world, FLU body)."""

    name: str
    mass_kg: float  # nominal take-off mass; a scenario's mass schedule overrides it in flight
    inertia_kg_m2: Vec3  # principal moments about body x, y, z
    motor: Motor
    rotors: tuple[Rotor, ...]
    gravity_mps2: float = 9.81
    actuators: Actuators = field(default_factory=Actuators)
    description: str = ""

    def __post_init__(self) -> None:
        _positive("mass_kg", self.mass_kg)
        _positive_vec("inertia_kg_m2", self.inertia_kg_m2)
        _positive("gravity_mps2", self.gravity_mps2)
        # No triangle-inequality check: the paper's own inertia (0.0038 + 0.0038 < 0.008) violates it.
        if len(self.rotors) < 4:
            raise InvalidValue("rotors", f"needs at least 4 rotors, got {len(self.rotors)}")
        if np.linalg.matrix_rank(self.allocation_matrix()) < 4:
            raise InvalidValue(
                "rotors", "the rotor layout is singular: thrust, roll, pitch and yaw are not independent"
            )
        order = self.actuators.motor_order
        if sorted(order) != list(range(len(self.rotors))):
            raise InvalidValue(
                "actuators.motor_order",
                f"must be a permutation of 0..{len(self.rotors) - 1}, got {list(order)}",
            )

    def allocation_matrix(self) -> np.ndarray:
        """The 4×n matrix from rotor thrusts F_i to [U1, τx, τy, τz] (generalises eqs. 10–11).

        Column i: thrust 1, torque r_i × (0, 0, 1) = (y_i, −x_i) and reaction torque ±κ.
        """
        kappa = self.motor.yaw_coeff_m
        columns = [
            (1.0, rotor.position_m[1], -rotor.position_m[0], rotor.yaw_sign * kappa) for rotor in self.rotors
        ]
        return np.array(columns, dtype=float).T

    def allocation_inverse(self) -> tuple[tuple[float, float, float, float], ...]:
        """The n×4 least-norm (Moore–Penrose) inverse of `allocation_matrix`, row i for rotor i.

        A⁺ = Aᵀ(AAᵀ)⁻¹ (A has full row rank, checked above), in scalar Python: the same bits on every
        CPU. LAPACK's pinv is not: OpenBLAS picks its kernels by CPU, so an AVX-512 machine and an AVX2
        one get inverses that differ in the last bits, and a closed-loop flight from them lands tens of
        centimetres apart (the "bit for bit" of a run would hold only per CPU model).
        """
        kappa = self.motor.yaw_coeff_m
        cols = [(1.0, r.position_m[1], -r.position_m[0], r.yaw_sign * kappa) for r in self.rotors]
        # [AAᵀ | I] → [I | (AAᵀ)⁻¹] by Gauss–Jordan with partial pivoting
        m = [[math.fsum(c[i] * c[j] for c in cols) for j in range(4)] + [float(i == j) for j in range(4)]
             for i in range(4)]  # fmt: skip
        for k in range(4):
            p = max(range(k, 4), key=lambda r: abs(m[r][k]))
            m[k], m[p] = m[p], m[k]
            pivot = m[k][k]
            m[k] = [v / pivot for v in m[k]]
            for r in range(4):
                f = m[r][k]
                if r != k and f != 0.0:
                    m[r] = [a - f * b for a, b in zip(m[r], m[k], strict=True)]
        inv = [row[4:] for row in m]
        return tuple(
            (
                math.fsum(c[j] * inv[j][0] for j in range(4)),
                math.fsum(c[j] * inv[j][1] for j in range(4)),
                math.fsum(c[j] * inv[j][2] for j in range(4)),
                math.fsum(c[j] * inv[j][3] for j in range(4)),
            )
            for c in cols
        )


# --------------------------------------------------------------------------------------------- gains


@dataclass(frozen=True)
class SmcGains:
    """Gains of the dual-loop adaptive sliding-mode controller (eqs. 22–26, 34–35, 50–53, 59)."""

    c1: float
    lambda1: Vec3
    gamma1: float
    gamma2: float
    c2: float
    eta2: float
    lambda2: Vec3
    boundary_layer: float  # Φ of sat(σ2/Φ)
    mass_min_kg: float  # eq. 35's lower bound (docs/design.md §3 item 7: positive)
    mass_max_kg: float
    mass_hat_initial_kg: float
    d_hat_max_n: Vec3  # box bound on d̂_F
    tilt_max_rad: float
    differentiator_eps_s: float  # ε of eq. 59
    nominal_inertia_kg_m2: Vec3  # the controller's own I0, from which J0 and C0 are built
    # "absolute": eq. 53 as printed (c2, η2 in N·m per unit σ2); "inertia": c2, η2 are rates (s⁻¹)
    # multiplied by J0 (acceleration-level gains, docs/design.md §4's realistic tuning).
    attitude_gain_scaling: Literal["absolute", "inertia"] = "absolute"

    def __post_init__(self) -> None:
        for name in ("c1", "gamma1", "gamma2", "c2", "boundary_layer", "differentiator_eps_s"):
            _positive(name, getattr(self, name))
        _non_negative("eta2", self.eta2)
        _positive_vec("lambda1", self.lambda1)
        _positive_vec("lambda2", self.lambda2)
        _positive_vec("nominal_inertia_kg_m2", self.nominal_inertia_kg_m2)
        _non_negative_vec("d_hat_max_n", self.d_hat_max_n)
        _positive("mass_min_kg", self.mass_min_kg)
        if not self.mass_min_kg < self.mass_max_kg:
            raise InvalidValue("mass_max_kg", f"must be > mass_min_kg ({self.mass_min_kg!r})")
        if not self.mass_min_kg <= self.mass_hat_initial_kg <= self.mass_max_kg:
            raise InvalidValue(
                "mass_hat_initial_kg",
                f"must lie in [mass_min_kg, mass_max_kg] = [{self.mass_min_kg!r}, {self.mass_max_kg!r}]",
            )
        if not 0 < self.tilt_max_rad < math.pi / 2:
            raise InvalidValue("tilt_max_rad", f"must be in (0, pi/2), got {self.tilt_max_rad!r}")


@dataclass(frozen=True)
class PidGains:
    """PX4-shaped cascade: position P → velocity PID (acceleration level) → attitude P → rate PID.

    Velocity-loop gains are in m/s² per m/s (PX4's MPC_*_VEL_*_ACC); rate-loop gains are angular
    accelerations per rad/s, multiplied by the controller's nominal inertia to give torque.
    """

    pos_p: Vec3 = (0.95, 0.95, 1.0)  # 1/s (MPC_XY_P, MPC_Z_P)
    vel_p: Vec3 = (1.8, 1.8, 4.0)  # 1/s (MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC)
    vel_i: Vec3 = (0.4, 0.4, 2.0)  # 1/s² (MPC_*_VEL_I_ACC)
    vel_d: Vec3 = (0.2, 0.2, 0.0)  # 1 (MPC_*_VEL_D_ACC)
    vel_max_mps: Vec3 = (12.0, 12.0, 3.0)
    vel_i_max_mps2: float = 9.81  # anti-windup bound on each velocity integrator
    att_p: Vec3 = (6.5, 6.5, 2.8)  # 1/s (MC_ROLL_P, MC_PITCH_P, MC_YAW_P)
    rate_max_rad_s: Vec3 = (3.8, 3.8, 3.5)
    rate_p: Vec3 = (25.0, 25.0, 10.0)  # 1/s
    rate_i: Vec3 = (50.0, 50.0, 10.0)  # 1/s²
    rate_d: Vec3 = (0.3, 0.3, 0.0)  # 1
    rate_i_max_rad_s2: float = 500.0
    tilt_max_rad: float = 0.6
    hover_mass_kg: float = 3.5  # the mass the thrust feed-forward assumes (PX4: MPC_THR_HOVER)
    nominal_inertia_kg_m2: Vec3 = (0.0038, 0.0038, 0.008)

    def __post_init__(self) -> None:
        for name in (
            "pos_p",
            "vel_p",
            "att_p",
            "rate_p",
            "rate_max_rad_s",
            "vel_max_mps",
            "nominal_inertia_kg_m2",
        ):
            _positive_vec(name, getattr(self, name))
        for name in ("vel_i", "vel_d", "rate_i", "rate_d"):
            _non_negative_vec(name, getattr(self, name))
        _positive("hover_mass_kg", self.hover_mass_kg)
        _non_negative("vel_i_max_mps2", self.vel_i_max_mps2)
        _non_negative("rate_i_max_rad_s2", self.rate_i_max_rad_s2)
        if not 0 < self.tilt_max_rad < math.pi / 2:
            raise InvalidValue("tilt_max_rad", f"must be in (0, pi/2), got {self.tilt_max_rad!r}")


@dataclass(frozen=True)
class Se3Gains:
    """Lee–Leok–McClamroch (2010) geometric tracking controller on SE(3), with integral action.

    k_x, k_v, k_i are accelerations per m, m/s, m·s (multiplied by ``mass_kg``); k_r, k_w, k_ri are
    angular accelerations (multiplied by the nominal inertia). The integral terms (position and
    attitude) are the usual robustification (Goodarzi, Lee & Lee 2013); set them to 0 for the
    2010 controller as published.
    """

    k_x: Vec3 = (16.0, 16.0, 16.0)
    k_v: Vec3 = (8.0, 8.0, 8.0)
    k_i: Vec3 = (4.0, 4.0, 4.0)
    i_max_mps2: float = 9.81
    k_r: Vec3 = (400.0, 400.0, 100.0)
    k_w: Vec3 = (40.0, 40.0, 20.0)
    k_ri: Vec3 = (400.0, 400.0, 100.0)
    ri_max_rad_s2: float = 500.0
    tilt_max_rad: float = 0.6
    mass_kg: float = 3.5
    nominal_inertia_kg_m2: Vec3 = (0.0038, 0.0038, 0.008)

    def __post_init__(self) -> None:
        for name in ("k_x", "k_v", "k_r", "k_w", "nominal_inertia_kg_m2"):
            _positive_vec(name, getattr(self, name))
        _non_negative_vec("k_i", self.k_i)
        _non_negative_vec("k_ri", self.k_ri)
        _positive("mass_kg", self.mass_kg)
        _non_negative("i_max_mps2", self.i_max_mps2)
        _non_negative("ri_max_rad_s2", self.ri_max_rad_s2)
        if not 0 < self.tilt_max_rad < math.pi / 2:
            raise InvalidValue("tilt_max_rad", f"must be in (0, pi/2), got {self.tilt_max_rad!r}")


@dataclass(frozen=True)
class ControllerGains:
    """A gains file: one table per controller (``smc``; the baselines' ``pid`` and ``se3``)."""

    smc: SmcGains
    pid: PidGains = field(default_factory=PidGains)
    se3: Se3Gains = field(default_factory=Se3Gains)
    description: str = ""


# --------------------------------------------------------------------------------------------- noise


@dataclass(frozen=True)
class SensorNoise:
    """White noise plus a first-order Gauss–Markov bias, per axis (the shape of PX4's Gazebo IMU)."""

    noise_density: float  # unit/√Hz; the white noise σ at rate f is noise_density·√f
    bias_random_walk: float  # unit/√s
    bias_correlation_time_s: float
    turn_on_bias_sigma: float  # σ of the bias at start

    def __post_init__(self) -> None:
        _non_negative("noise_density", self.noise_density)
        _non_negative("bias_random_walk", self.bias_random_walk)
        _positive("bias_correlation_time_s", self.bias_correlation_time_s)
        _non_negative("turn_on_bias_sigma", self.turn_on_bias_sigma)


@dataclass(frozen=True)
class GpsNoise:
    """GPS position and velocity noise (white, per sample) and a slow position random walk."""

    horizontal_sigma_m: float
    vertical_sigma_m: float
    velocity_sigma_mps: float
    position_random_walk_m_per_sqrt_s: float

    def __post_init__(self) -> None:
        for name in (
            "horizontal_sigma_m",
            "vertical_sigma_m",
            "velocity_sigma_mps",
            "position_random_walk_m_per_sqrt_s",
        ):
            _non_negative(name, getattr(self, name))


@dataclass(frozen=True)
class NoiseProfile:
    """Sensor noise for accelerometer (m/s²), gyro (rad/s), magnetometer (gauss), baro (hPa), GPS."""

    name: str
    accel: SensorNoise
    gyro: SensorNoise
    mag: SensorNoise
    baro: SensorNoise
    gps: GpsNoise
    description: str = ""


# --------------------------------------------------------------------------------------------- scenario


@dataclass(frozen=True)
class Rates:
    """Loop rates in sim time. The control rate is also the rate of HIL_SENSOR (one tick each)."""

    physics_hz: int
    control_hz: int
    telemetry_hz: int = 50
    gps_hz: int = 10

    def __post_init__(self) -> None:
        for name in ("physics_hz", "control_hz", "telemetry_hz", "gps_hz"):
            _positive(name, getattr(self, name))
        if 1_000_000 % self.physics_hz:
            raise InvalidValue(
                "physics_hz", f"{self.physics_hz} Hz does not divide 1000000 (sim time counts whole µs)"
            )
        pairs = (("control_hz", "physics_hz"), ("telemetry_hz", "control_hz"), ("gps_hz", "control_hz"))
        for small, big in pairs:
            a, b = getattr(self, small), getattr(self, big)
            if b % a:
                raise InvalidValue(small, f"{a} Hz does not divide {big} ({b} Hz)")

    @property
    def physics_steps_per_tick(self) -> int:
        return self.physics_hz // self.control_hz


@dataclass(frozen=True)
class InitialState:
    pos_enu_m: Vec3 = (0.0, 0.0, 0.0)
    vel_enu_mps: Vec3 = (0.0, 0.0, 0.0)
    euler_rad: Vec3 = (0.0, 0.0, 0.0)  # roll, pitch, yaw (ZYX)
    rates_rad_s: Vec3 = (0.0, 0.0, 0.0)  # body rates (FLU)
    on_ground: bool = False


@dataclass(frozen=True)
class MassSchedule:
    """A piecewise-constant mass: ``values_kg[k]`` from ``times_s[k]`` on (eq. 61)."""

    times_s: tuple[float, ...]
    values_kg: tuple[float, ...]

    def __post_init__(self) -> None:
        if not self.times_s:
            raise InvalidValue("times_s", "needs at least one entry")
        if len(self.times_s) != len(self.values_kg):
            raise InvalidValue(
                "values_kg", f"has {len(self.values_kg)} entries but times_s has {len(self.times_s)}"
            )
        if self.times_s[0] != 0.0:
            raise InvalidValue("times_s", f"must start at 0, got {self.times_s[0]!r}")
        for k in range(1, len(self.times_s)):
            if not self.times_s[k] > self.times_s[k - 1]:
                raise InvalidValue("times_s", "must be strictly increasing")
        _positive_vec("values_kg", self.values_kg)

    def mass_at(self, t_s: float) -> float:
        k = 0
        for i, t in enumerate(self.times_s):
            if t_s >= t:
                k = i
        return self.values_kg[k]


@dataclass(frozen=True)
class NoDisturbance:
    kind: Literal["none"] = "none"


@dataclass(frozen=True)
class ConstantDisturbance:
    kind: Literal["constant"]
    value: Vec3


@dataclass(frozen=True)
class SinusoidDisturbance:
    """Per axis: amplitude·sin(omega·t + phase) + offset (eqs. 62–63 use cos = sin(· + π/2))."""

    kind: Literal["sinusoid"]
    amplitude: Vec3
    omega_rad_s: Vec3
    phase_rad: Vec3 = (0.0, 0.0, 0.0)
    offset: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RampDisturbance:
    """Zero until ``start_s``, then growing at ``rate_per_s`` until ``stop_s``, then held."""

    kind: Literal["ramp"]
    start_s: float
    stop_s: float
    rate_per_s: Vec3

    def __post_init__(self) -> None:
        _non_negative("start_s", self.start_s)
        if not self.stop_s > self.start_s:
            raise InvalidValue("stop_s", f"must be > start_s ({self.start_s!r}), got {self.stop_s!r}")


@dataclass(frozen=True)
class GustDisturbance:
    """A seeded random gust: ``mean`` plus a first-order Gauss–Markov process of std ``sigma``."""

    kind: Literal["gust"]
    sigma: Vec3
    correlation_time_s: float
    mean: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _non_negative_vec("sigma", self.sigma)
        _positive("correlation_time_s", self.correlation_time_s)


Disturbance = NoDisturbance | ConstantDisturbance | SinusoidDisturbance | RampDisturbance | GustDisturbance


@dataclass(frozen=True)
class Disturbances:
    """d_F, a world-frame force (N), and d_Γ, a torque in the coordinates of U2 (N·m) (docs/design.md §3.13).

    ``torque_scale`` multiplies d_Γ: the realistic scenarios scale eq. 63 into the rotors' authority.
    """

    force_n: Disturbance = field(default_factory=NoDisturbance)
    torque_nm: Disturbance = field(default_factory=NoDisturbance)
    torque_scale: float = 1.0

    def __post_init__(self) -> None:
        _non_negative("torque_scale", self.torque_scale)


@dataclass(frozen=True)
class SpiralReference:
    """The spiral of eq. 60: centre + radius·(cos ωt, sin ωt, 0) + (0, 0, climb·t), constant yaw."""

    kind: Literal["spiral"]
    radius_m: float
    omega_rad_s: float
    center_enu_m: Vec3
    climb_mps: float
    yaw_rad: float
    anchor: Literal["home", "start"] = "home"  # see HoverReference

    def __post_init__(self) -> None:
        _non_negative("radius_m", self.radius_m)


@dataclass(frozen=True)
class HoverReference:
    kind: Literal["hover"]
    pos_enu_m: Vec3
    yaw_rad: float = 0.0
    # where the references are: "home" (the scenario's geodetic home) or "start" (the start point)
    anchor: Literal["home", "start"] = "home"


@dataclass(frozen=True)
class WaypointsReference:
    """A smooth trajectory through waypoints at a cruise speed (flown by the controller issue)."""

    kind: Literal["waypoints"]
    points_enu_m: tuple[Vec3, ...]
    speed_mps: float
    yaw_rad: float = 0.0
    anchor: Literal["home", "start"] = "home"  # see HoverReference

    def __post_init__(self) -> None:
        if len(self.points_enu_m) < 2:
            raise InvalidValue("points_enu_m", f"needs at least 2 points, got {len(self.points_enu_m)}")
        _positive("speed_mps", self.speed_mps)


Reference = SpiralReference | HoverReference | WaypointsReference


@dataclass(frozen=True)
class Scenario:
    """One run of the stack: what flies, against what, for how long (docs/design.md §4)."""

    name: str
    mode: FidelityMode
    vehicle: str  # a shipped vehicle name or a path (relative to the scenario file)
    gains: str
    noise: str
    duration_s: float
    rates: Rates
    reference: Reference
    mass: MassSchedule
    initial: InitialState = field(default_factory=InitialState)
    disturbance: Disturbances = field(default_factory=Disturbances)
    seed: int = 0
    autostart: bool = True  # arm and fly the reference at start; False: wait on the ground for commands
    description: str = ""

    def __post_init__(self) -> None:
        _positive("duration_s", self.duration_s)
        if not 0 <= self.seed < 2**63:
            raise InvalidValue("seed", f"must be in [0, 2**63), got {self.seed!r}")


@dataclass(frozen=True)
class Setup:
    """A scenario with the vehicle, gains and noise profile it names, all loaded and validated."""

    scenario: Scenario
    vehicle: Vehicle
    gains: ControllerGains
    noise: NoiseProfile


# --------------------------------------------------------------------------------------------- loading


def shipped(kind: str) -> list[str]:
    """The names of the shipped files of one kind (``vehicles``, ``gains``, ``noise``, ``scenarios``)."""
    folder = resources.files("quav_sitl") / "data" / kind
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def _is_path(name: str) -> bool:
    return name.endswith(".toml") or "/" in name or "\\" in name


def resolve(kind: str, name: str, *, relative_to: Path | None = None) -> Path:
    """The file for ``name``: a shipped name, or a path (relative paths from ``relative_to``)."""
    if _is_path(name):
        path = Path(name).expanduser()
        if not path.is_absolute() and relative_to is not None:
            path = relative_to / path
        return path
    names = shipped(kind)
    if name not in names:
        raise ConfigError(f"unknown {kind.removesuffix('s')} '{name}' (shipped: {', '.join(names)})")
    return Path(str(resources.files("quav_sitl") / "data" / kind / f"{name}.toml"))


_CLASSES: dict[str, type] = {
    "vehicles": Vehicle,
    "gains": ControllerGains,
    "noise": NoiseProfile,
    "scenarios": Scenario,
}


def _load(kind: str, name: str, overrides: dict[str, Any] | None, relative_to: Path | None) -> Any:
    path = resolve(kind, name, relative_to=relative_to)
    data = read_toml(path)
    if overrides:
        data = merge(data, overrides)
    return from_mapping(_CLASSES[kind], data, source=path.name)


def load_vehicle(name: str, *, overrides: dict[str, Any] | None = None) -> Vehicle:
    return _load("vehicles", name, overrides, None)


def load_gains(name: str, *, overrides: dict[str, Any] | None = None) -> ControllerGains:
    return _load("gains", name, overrides, None)


def load_noise(name: str, *, overrides: dict[str, Any] | None = None) -> NoiseProfile:
    return _load("noise", name, overrides, None)


def load_scenario(name: str, *, overrides: dict[str, Any] | None = None) -> Scenario:
    return _load("scenarios", name, overrides, None)


def load_setup(name: str, *, overrides: dict[str, Any] | None = None) -> Setup:
    """Load a scenario and the files it names.

    ``overrides`` is a nested mapping (from ``--set``). Its ``vehicle``, ``gains`` and ``noise``
    entries, when they are tables, override inside those files (``--set vehicle.mass_kg=2``); as
    strings they choose another file (``--set vehicle=px4-quadx``). Everything else overrides the
    scenario (``--set duration_s=10``).
    """
    overrides = dict(overrides or {})
    inner = {k: overrides.pop(k) for k in ("vehicle", "gains", "noise") if isinstance(overrides.get(k), dict)}
    scenario_path = resolve("scenarios", name)
    scenario: Scenario = _load("scenarios", name, overrides, None)
    base = scenario_path.parent
    for kind, key in (("vehicles", "vehicle"), ("gains", "gains"), ("noise", "noise")):
        # a name or path that finds no file: say which file and key named it (the file's own errors
        # below name that file)
        try:
            path = resolve(kind, getattr(scenario, key), relative_to=base)
        except ConfigError as exc:
            raise ConfigError(f"{scenario_path.name}: key '{key}': {exc}") from None
        if not path.is_file():
            raise ConfigError(f"{scenario_path.name}: key '{key}': no such file {str(path)!r}")
    return Setup(
        scenario=scenario,
        vehicle=_load("vehicles", scenario.vehicle, inner.get("vehicle"), base),
        gains=_load("gains", scenario.gains, inner.get("gains"), base),
        noise=_load("noise", scenario.noise, inner.get("noise"), base),
    )
