"""A scenario file (``scenarios/<name>.toml``) → `Scenario`: a run — mode, the vehicle, gains and noise
files it names, rates, initial state, mass schedule, disturbances, reference, duration, seed.

Frames: ENU world, FLU body (docs/design.md §2). Units are in the field names.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from quav_sitl.contracts.checks import Vec3, non_negative, non_negative_vec, positive, positive_vec
from quav_sitl.contracts.config import InvalidValue
from quav_sitl.contracts.modes import FidelityMode


@dataclass(frozen=True)
class Rates:
    """Loop rates in sim time. The control rate is also the rate of HIL_SENSOR (one tick each)."""

    physics_hz: int
    control_hz: int
    telemetry_hz: int = 50
    gps_hz: int = 10

    def __post_init__(self) -> None:
        for name in ("physics_hz", "control_hz", "telemetry_hz", "gps_hz"):
            positive(name, getattr(self, name))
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
        positive_vec("values_kg", self.values_kg)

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
        non_negative("start_s", self.start_s)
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
        non_negative_vec("sigma", self.sigma)
        positive("correlation_time_s", self.correlation_time_s)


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
        non_negative("torque_scale", self.torque_scale)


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
        non_negative("radius_m", self.radius_m)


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
        positive("speed_mps", self.speed_mps)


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
        positive("duration_s", self.duration_s)
        if not 0 <= self.seed < 2**63:
            raise InvalidValue("seed", f"must be in [0, 2**63), got {self.seed!r}")
