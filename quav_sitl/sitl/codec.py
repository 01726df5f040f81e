"""PX4's simulator protocol as bytes: the MAVLink 2 messages between plant and controller (DESIGN.md §5).

Plant → controller: HIL_SENSOR (#107, FRD, every tick), HIL_GPS (#113), HIL_STATE_QUATERNION (#115,
truth, NED/FRD), ODOMETRY (#331, float truth, on request), NAMED_VALUE_INT ``RUN_ID``, COMMAND_ACK.
Controller → plant: HEARTBEAT, HIL_ACTUATOR_CONTROLS (#93), COMMAND_LONG SET_MESSAGE_INTERVAL.

Everything goes through pymavlink's generated classes (never hand-packed). The same `encode_*` and
`Parser` serve the TCP link and the in-process loopback link, so both deliver the same float32-rounded
values to the controller (DESIGN.md §5: an in-process run equals a SITL run bit for bit).

Frames: the plant's samples arrive in FRD/NED already (`ImuSample`, `GpsSample`); truth is converted from
ENU/FLU here with `quav_sitl.frames`, the one conversions module.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from quav_sitl import frames
from quav_sitl.physics.plant import Truth
from quav_sitl.physics.sensors import GpsSample, ImuSample

# HIL_SENSOR.fields_updated groups, as PX4's simulator_mavlink reads them
FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111 << 3
FIELDS_MAG = 0b111 << 6
FIELDS_BARO = 0b1101 << 9  # abs pressure, pressure altitude, temperature
FIELDS_ALL = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
FIELDS_RESET = 1 << 31

MSG_HIL_ACTUATOR_CONTROLS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
MSG_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR
MSG_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS
MSG_HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
MSG_ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY
MODE_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 129
MODE_DISARMED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
FLAG_LOCKSTEP = 1
RUN_ID_NAME = "RUN_ID"


def endpoint(side: str, *, system_id: int = 1) -> mavlink.MAVLink:
    """A pymavlink encoder for one side of the link (``plant`` or ``controller``), MAVLink 2."""
    component = 1 if side == "controller" else mavlink.MAV_COMP_ID_MISSIONPLANNER
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component)
    mav.robust_parsing = True
    return mav


# ------------------------------------------------------------------------------ plant → controller


def encode_sensor(
    mav: mavlink.MAVLink, imu: ImuSample, *, reset: bool = False, fields: int = FIELDS_ALL
) -> bytes:
    a, g, m = imu.accel_frd_mps2, imu.gyro_frd_rad_s, imu.mag_frd_gauss
    msg = mav.hil_sensor_encode(
        imu.t_us,
        a[0], a[1], a[2],
        g[0], g[1], g[2],
        m[0], m[1], m[2],
        imu.abs_pressure_hpa,
        imu.diff_pressure_hpa,
        imu.pressure_alt_m,
        imu.temperature_c,
        fields | (FIELDS_RESET if reset else 0),
        0,
    )  # fmt: skip
    return msg.pack(mav)


def encode_gps(mav: mavlink.MAVLink, gps: GpsSample) -> bytes:
    # HIL_GPS velocities are int16 cm/s (uint16 for the ground speed, 65535 = unknown): a vehicle faster
    # than 327 m/s (a runaway flight) saturates them instead of failing to encode
    vn, ve, vd = (_clamp_int(v, -32768, 32767) for v in gps.vel_ned_cm_s)
    speed = _clamp_int(gps.ground_speed_cm_s, 0, 65534)
    msg = mav.hil_gps_encode(
        gps.t_us, gps.fix_type, gps.lat_deg_e7, gps.lon_deg_e7, gps.alt_mm, gps.eph_cm, gps.epv_cm,
        speed, vn, ve, vd, gps.cog_cdeg, gps.satellites_visible, 0, 0,
    )  # fmt: skip
    return msg.pack(mav)


def _clamp_int(value: float, lo: int, hi: int) -> int:
    return max(lo, min(hi, round(value)))


def encode_state_quaternion(
    mav: mavlink.MAVLink, truth: Truth, home: frames.GeoPoint, *, gravity_mps2: float
) -> bytes:
    """HIL_STATE_QUATERNION: attitude NED→FRD, FRD rates, position degE7/mm, NED cm/s, FRD mG."""
    q = frames.q_enu_flu_to_ned_frd(truth.q_wxyz)
    p, q_, r = frames.flu_to_frd(truth.omega_body_rad_s)
    geo = frames.enu_to_geodetic(home, truth.pos_enu_m)
    vn, ve, vd = frames.enu_to_ned(truth.vel_enu_mps)
    ax, ay, az = truth.accel_enu_mps2
    specific_flu = frames.quat_rotate_inverse(truth.q_wxyz, (ax, ay, az + gravity_mps2))
    fx, fy, fz = frames.flu_to_frd(specific_flu)
    mg = 1000.0 / gravity_mps2
    speed = math.sqrt(vn * vn + ve * ve + vd * vd) * 100.0
    i16 = (-32768, 32767)
    msg = mav.hil_state_quaternion_encode(
        truth.t_us, list(q), p, q_, r,
        round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), round(geo.alt_m * 1000.0),
        _clamp_int(vn * 100, *i16), _clamp_int(ve * 100, *i16), _clamp_int(vd * 100, *i16),
        _clamp_int(speed, 0, 65535), _clamp_int(speed, 0, 65535),
        _clamp_int(fx * mg, *i16), _clamp_int(fy * mg, *i16), _clamp_int(fz * mg, *i16),
    )  # fmt: skip
    return msg.pack(mav)


_UNKNOWN_COVARIANCE = [math.nan] + [0.0] * 20


def encode_odometry(mav: mavlink.MAVLink, truth: Truth) -> bytes:
    """ODOMETRY: float truth, local NED about home, velocity in NED (child frame LOCAL_NED), FRD rates."""
    x, y, z = frames.enu_to_ned(truth.pos_enu_m)
    vx, vy, vz = frames.enu_to_ned(truth.vel_enu_mps)
    p, q_, r = frames.flu_to_frd(truth.omega_body_rad_s)
    q = frames.q_enu_flu_to_ned_frd(truth.q_wxyz)
    msg = mav.odometry_encode(
        truth.t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, x, y, z, list(q), vx, vy, vz,
        p, q_, r, _UNKNOWN_COVARIANCE, _UNKNOWN_COVARIANCE, 0, mavlink.MAV_ESTIMATOR_TYPE_NAIVE, 100,
    )  # fmt: skip
    return msg.pack(mav)


def encode_run_id(mav: mavlink.MAVLink, run_id: int, *, t_us: int) -> bytes:
    return mav.named_value_int_encode(t_us // 1000 & 0xFFFFFFFF, RUN_ID_NAME.encode(), run_id).pack(mav)


def encode_command_ack(mav: mavlink.MAVLink, command: int, result: int) -> bytes:
    return mav.command_ack_encode(command, result).pack(mav)


# ------------------------------------------------------------------------------ controller → plant


def encode_actuators(mav: mavlink.MAVLink, t_us: int, controls: tuple[float, ...], *, armed: bool) -> bytes:
    padded = list(controls) + [0.0] * (16 - len(controls))
    mode = MODE_ARMED if armed else MODE_DISARMED
    return mav.hil_actuator_controls_encode(t_us, padded, mode, FLAG_LOCKSTEP).pack(mav)


def encode_heartbeat(mav: mavlink.MAVLink) -> bytes:
    msg = mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavlink.MAV_STATE_ACTIVE
    )
    return msg.pack(mav)


def encode_message_interval(
    mav: mavlink.MAVLink, message_id: int, interval_us: int, *, target_system: int = 0
) -> bytes:
    """COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL as PX4's simulator_mavlink sends it for #115."""
    msg = mav.command_long_encode(
        target_system, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(message_id), float(interval_us),
        0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip
    return msg.pack(mav)


# ------------------------------------------------------------------------------ parsing


@dataclass
class Parser:
    """Frames MAVLink out of a byte stream; bad bytes and bad CRCs are counted, never raised.

    `feed(data)` returns the good messages in order. `rejected` counts what was dropped by kind
    (``bad_data`` for garbage and CRC failures, ``unknown`` for message ids outside the dialect).
    """

    mav: mavlink.MAVLink
    rejected: Counter[str]

    @classmethod
    def create(cls, *, rejected: Counter[str] | None = None) -> Parser:
        """A fresh parser; ``rejected`` carries the counts on from an earlier one."""
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True
        return cls(mav=mav, rejected=Counter() if rejected is None else rejected)

    def feed(self, data: bytes) -> list[Any]:
        good = []
        try:
            messages = self.mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed frames even when robust
            self.rejected["bad_data"] += 1
            return good
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = getattr(msg, "reason", "")
                self.rejected["unknown" if "unknown MAVLink message ID" in reason else "bad_data"] += 1
            else:
                good.append(msg)
        return good


# ------------------------------------------------------------------------------ decoding (controller)


@dataclass(frozen=True)
class TruthSample:
    """Ground truth as the controller receives it (ENU/FLU, converted back from NED/FRD)."""

    t_us: int
    pos_enu_m: tuple[float, float, float]
    vel_enu_mps: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    omega_body_rad_s: tuple[float, float, float]


def decode_odometry(msg: Any) -> TruthSample:
    return TruthSample(
        t_us=msg.time_usec,
        pos_enu_m=frames.ned_to_enu((msg.x, msg.y, msg.z)),
        vel_enu_mps=frames.ned_to_enu((msg.vx, msg.vy, msg.vz)),
        q_wxyz=frames.q_ned_frd_to_enu_flu(tuple(msg.q)),
        omega_body_rad_s=frames.frd_to_flu((msg.rollspeed, msg.pitchspeed, msg.yawspeed)),
    )


def decode_state_quaternion(msg: Any, home: frames.GeoPoint) -> TruthSample:
    """HIL_STATE_QUATERNION → truth; its integer position is coarse (≈ 1 cm), use ODOMETRY for precision."""
    pos = frames.geodetic_to_enu(home, frames.GeoPoint(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0))
    return TruthSample(
        t_us=msg.time_usec,
        pos_enu_m=pos,
        vel_enu_mps=frames.ned_to_enu((msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)),
        q_wxyz=frames.q_ned_frd_to_enu_flu(tuple(msg.attitude_quaternion)),
        omega_body_rad_s=frames.frd_to_flu((msg.rollspeed, msg.pitchspeed, msg.yawspeed)),
    )


def decode_actuators(msg: Any, n_motors: int) -> tuple[tuple[float, ...], bool] | None:
    """HIL_ACTUATOR_CONTROLS → (controls of the first ``n_motors``, armed), or None if invalid.

    Invalid: any used control non-finite or outside [0, 1] (the caller counts it and holds the last
    valid command: nothing invalid reaches the integrator).
    """
    controls = tuple(msg.controls[:n_motors])
    for c in controls:
        if not 0.0 <= c <= 1.0:  # also False for NaN
            return None
    armed = bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    return controls, armed
