"""The estimator contract: its inputs (HIL_SENSOR / HIL_GPS fields), its output and the `Estimator` Protocol.

Inputs mirror the MAVLink messages field for field (names, units, frames: FRD body, NED velocity,
degE7, mm, cm/s), so a decoded pymavlink message, an `ImuSample`/`GpsSample` of the plant or a test's
hand-made tuple all arrive the same way: plain Python floats and ints (HIL_SENSOR's fields are float32
on the wire; HIL_GPS's are integers). The adapters below build them.

The output is ENU/FLU (docs/design.md §2): ``pos_enu_m``, ``vel_enu_mps``, ``q_wxyz`` (body FLU → world ENU),
``euler_rad`` (ZYX: roll, pitch, yaw), ``omega_body_rad_s`` (FLU, gyro bias removed) and Θ̇ = W⁻¹·ω.
"""

from __future__ import annotations

import math
import operator
import struct
from typing import Any, NamedTuple, Protocol, runtime_checkable

from quav_sitl.contracts.frames import GeoPoint
from quav_sitl.lockstep.codec import FIELDS_ALL  # HIL_SENSOR's groups are defined once, in the codec

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class ImuInput(NamedTuple):
    """One HIL_SENSOR (#107): FRD body axes, m/s² specific force, rad/s, gauss, hPa, m AMSL, °C."""

    time_usec: int
    xacc: float
    yacc: float
    zacc: float
    xgyro: float
    ygyro: float
    zgyro: float
    xmag: float = 0.0
    ymag: float = 0.0
    zmag: float = 0.0
    abs_pressure: float = 0.0
    diff_pressure: float = 0.0
    pressure_alt: float = 0.0
    temperature: float = 0.0
    fields_updated: int = FIELDS_ALL


class GpsInput(NamedTuple):
    """One HIL_GPS (#113): degE7, mm AMSL, cm, cm/s NED (``vn``, ``ve``, ``vd``), cdeg."""

    time_usec: int
    lat: int
    lon: int
    alt: int
    vn: int
    ve: int
    vd: int
    fix_type: int = 3
    eph: int = 30
    epv: int = 60
    vel: int = 0
    cog: int = 65535
    satellites_visible: int = 10


class StateEstimate(NamedTuple):
    """What the estimator knows at ``t_us`` (ENU world, FLU body, ZYX Euler angles)."""

    t_us: int
    pos_enu_m: Vec3
    vel_enu_mps: Vec3
    q_wxyz: Quat
    euler_rad: Vec3  # roll φ, pitch θ, yaw ψ (ZYX)
    omega_body_rad_s: Vec3  # FLU body rates, gyro bias removed
    euler_rate_rad_s: Vec3  # Θ̇ = W⁻¹·ω
    initialised: bool  # attitude and position both initialised
    attitude_valid: bool
    position_valid: bool  # initialised and a GPS fix within the timeout
    gyro_bias_flu_rad_s: Vec3 = (0.0, 0.0, 0.0)
    accel_bias_enu_mps2: Vec3 = (0.0, 0.0, 0.0)
    rejected_imu: int = 0  # samples (or dt) with NaN/Inf/out-of-range values, ignored
    rejected_gps: int = 0  # fixes with NaN/Inf/out-of-range values, no 3-D fix, or failing the gate
    # (TruthEstimator: non-finite truth messages)


@runtime_checkable
class Estimator(Protocol):
    """A state estimator. Pure: no clocks, sockets, files or globals; time comes from the samples.

    Per control tick: ``update_imu(imu, dt_s)`` (then ``update_gps(gps)`` on ticks with a fix), then
    ``estimate()``. Bad input never raises and never reaches the state: it is counted and ignored.
    """

    name: str

    def reset(self, *, home: GeoPoint | None = None) -> None:
        """Forget everything. ``home``: a new local origin (None: keep the one given at construction;
        if that was None too, the first GPS fix becomes the origin)."""
        ...

    def update_imu(self, sample: ImuInput, dt_s: float) -> None: ...

    def update_gps(self, sample: GpsInput) -> None: ...

    def estimate(self) -> StateEstimate: ...

    @property
    def initialised(self) -> bool: ...


# --------------------------------------------------------------------------------------- adapters


def imu_input_from_sample(sample: Any, *, float32: bool = False) -> ImuInput:
    """An `ImuInput` from a plant `ImuSample` (``float32=True`` rounds as HIL_SENSOR's wire format does)."""
    a, g, m = sample.accel_frd_mps2, sample.gyro_frd_rad_s, sample.mag_frd_gauss
    values = (*a, *g, *m, sample.abs_pressure_hpa, sample.diff_pressure_hpa, sample.pressure_alt_m,
              sample.temperature_c)  # fmt: skip
    if float32:
        values = tuple(_f32(v) for v in values)
    return ImuInput(int(sample.t_us), *values, fields_updated=FIELDS_ALL)


def gps_input_from_sample(sample: Any) -> GpsInput:
    """A `GpsInput` from a plant `GpsSample`."""
    vn, ve, vd = sample.vel_ned_cm_s
    return GpsInput(
        time_usec=int(sample.t_us), lat=sample.lat_deg_e7, lon=sample.lon_deg_e7, alt=sample.alt_mm,
        vn=vn, ve=ve, vd=vd, fix_type=sample.fix_type, eph=sample.eph_cm, epv=sample.epv_cm,
        vel=sample.ground_speed_cm_s, cog=sample.cog_cdeg, satellites_visible=sample.satellites_visible,
    )  # fmt: skip


def imu_input_from_message(msg: Any) -> ImuInput:
    """An `ImuInput` from anything with HIL_SENSOR's attribute names (a decoded pymavlink message)."""
    return ImuInput(*_imu_attributes(msg))


def gps_input_from_message(msg: Any) -> GpsInput:
    """A `GpsInput` from anything with HIL_GPS's attribute names (a decoded pymavlink message)."""
    return GpsInput(*_gps_attributes(msg))


_imu_attributes = operator.attrgetter(*ImuInput._fields)  # one C call for the 16 fields, every tick
_gps_attributes = operator.attrgetter(*GpsInput._fields)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0] if math.isfinite(x) else x
