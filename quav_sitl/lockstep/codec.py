"""PX4's simulator protocol as bytes: the MAVLink 2 messages between plant and controller (docs/design.md §5).

Plant → controller: HIL_SENSOR (#107, FRD, every tick), HIL_GPS (#113), HIL_STATE_QUATERNION (#115,
truth, NED/FRD), ODOMETRY (#331, float truth, on request), NAMED_VALUE_INT ``RUN_ID``, COMMAND_ACK.
Controller → plant: HEARTBEAT, HIL_ACTUATOR_CONTROLS (#93), COMMAND_LONG SET_MESSAGE_INTERVAL.

Everything goes through pymavlink's generated classes (never hand-packed): their struct layouts, CRC
extras and constructors. Only the MAVLink 2 framing of the hot messages is done here, for speed, and
tests hold it bit for bit to pymavlink's own (`_frame`, `Parser`). The same `encode_*` and `Parser`
serve the TCP link and the in-process loopback link, so both deliver the same float32-rounded values
to the controller (docs/design.md §5: an in-process run equals a SITL run bit for bit).

Frames: the plant's samples arrive in FRD/NED already (`ImuSample`, `GpsSample`); truth is converted from
ENU/FLU here with `quav_sitl.contracts.frames`, the one conversions module.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from fastcrc.crc16 import mcrf4xx as _mcrf4xx
from pymavlink.dialects.v20 import common as mavlink

from quav_sitl.contracts import frames
from quav_sitl.physics.plant import Truth
from quav_sitl.physics.sensors import GpsSample, ImuSample

# HIL_SENSOR.fields_updated groups, as PX4's simulator_mavlink (v1.14, SimulatorMavlink::update_sensors)
# reads them: a group is used only when *all* its bits are set. Baro is abs pressure (bit 9), pressure
# altitude (11) and temperature (12); bit 10 (differential pressure) would publish an airspeed sensor, so a
# multicopter leaves it clear.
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
# The hold before a connection's first answer (docs/design.md §5): HOLD opens it (the ticks that follow
# are the held vehicle's, answered but not flown); RUN_T0 closes it and names the wire time of the flight's
# t = 0 exactly: ``time_boot_ms`` = t0 // 1000 and ``value`` = t0 % 1000 (µs). PX4 ignores both.
HOLD_NAME = "HOLD"
RUN_T0_NAME = "RUN_T0"


def endpoint(side: str, *, system_id: int = 1) -> mavlink.MAVLink:
    """A pymavlink encoder for one side of the link (``plant`` or ``controller``), MAVLink 2."""
    component = 1 if side == "controller" else mavlink.MAV_COMP_ID_MISSIONPLANNER
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component)
    mav.robust_parsing = True
    return mav


# ------------------------------------------------------------------------------ plant → controller


def encode_sensor(
    mav: mavlink.MAVLink,
    imu: ImuSample,
    *,
    reset: bool = False,
    fields: int = FIELDS_ALL,
    time_usec: int | None = None,
) -> bytes:
    """HIL_SENSOR; ``time_usec`` (the wire time) defaults to the sample's own time.

    What PX4 v1.14's simulator_mavlink does with each field (checked by tests/px4_double.py):
    - ``time_usec`` sets PX4's lockstep clock (sensor ``id`` 0 only): it must be > 0 and increase;
    - ``id`` 0: the primary IMU, the one lockstep runs on (a second instance would be id 1);
    - accel: FRD specific force in m/s² ((0, 0, −g) level at rest), fed to a FIFO of range ±16 g;
    - gyro: FRD rad/s (range ±2000 °/s); mag: FRD gauss, used as is (EKF2 gates it against its world
      magnetic model for the GPS position); abs_pressure hPa (×100 to Pa); temperature °C, taken from
      the baro group and used for every sensor; pressure_alt is not read by PX4 (ours is the ISA altitude
      of abs_pressure); diff_pressure 0 and its bit clear;
    - bit 31 (reset) is not read by PX4: it is ours, on a run's first tick.
    """
    a, g, m = imu.accel_frd_mps2, imu.gyro_frd_rad_s, imu.mag_frd_gauss
    return _frame(
        mav, mavlink.MAVLink_hil_sensor_message,
        imu.t_us if time_usec is None else time_usec,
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


def encode_gps(mav: mavlink.MAVLink, gps: GpsSample, *, time_usec: int | None = None) -> bytes:
    """HIL_GPS. PX4 v1.14's simulator_mavlink publishes it as sensor_gps: lat/lon degE7 → degrees, alt mm
    → m (both MSL and ellipsoid), eph/epv cm → m, vel/vn/ve/vd cm/s → m/s with ``vel_ned_valid`` always
    true (so the velocity must always be meaningful), cog cdeg → rad with 65535 → NaN (unknown),
    satellites_visible → satellites_used, fix_type as is, and time_usec as the UTC time. ``id`` 0 (a
    different id makes another GPS instance); ``yaw`` 0 = no GPS heading. EKF2 starts using GPS once its
    checks have passed for 10 s: fix ≥ 3, ≥ 6 satellites, eph ≤ 3 m, epv ≤ 5 m, and, at rest on the
    ground, little drift of position and velocity (tests/px4_double.py checks these)."""
    # HIL_GPS velocities are int16 cm/s (uint16 for the ground speed, 65535 = unknown): a vehicle faster
    # than 327 m/s (a runaway flight) saturates them instead of failing to encode
    vn, ve, vd = (_clamp_int(v, -32768, 32767) for v in gps.vel_ned_cm_s)
    speed = _clamp_int(gps.ground_speed_cm_s, 0, 65534)
    return _frame(
        mav, mavlink.MAVLink_hil_gps_message,
        gps.t_us if time_usec is None else time_usec,
        gps.fix_type, gps.lat_deg_e7, gps.lon_deg_e7, gps.alt_mm, gps.eph_cm, gps.epv_cm,
        speed, vn, ve, vd, gps.cog_cdeg, gps.satellites_visible, 0, 0,
    )  # fmt: skip


def _clamp_int(value: float, lo: int, hi: int) -> int:
    return max(lo, min(hi, round(value)))


def encode_state_quaternion(
    mav: mavlink.MAVLink,
    truth: Truth,
    home: frames.GeoPoint,
    *,
    gravity_mps2: float,
    time_usec: int | None = None,
) -> bytes:
    """HIL_STATE_QUATERNION: attitude NED→FRD, FRD rates, position degE7/mm, NED cm/s, FRD mG.

    PX4 v1.14 publishes it as ground truth only (groundtruth attitude, angular velocity, global and local
    position; never to the estimator): ``attitude_quaternion`` w, x, y, z rotating FRD body vectors into
    NED (unit norm), rollspeed/pitchspeed/yawspeed FRD rad/s, lat/lon degE7, alt mm, vx/vy/vz NED cm/s,
    xacc/yacc/zacc mG (ours: the FRD specific force, (0, 0, −1000) at rest). PX4 asks for it every 5 ms
    with SET_MESSAGE_INTERVAL. Airspeeds are the ground speed (cm/s): gusts are forces here, not a wind.
    """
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
    return _frame(
        mav, mavlink.MAVLink_hil_state_quaternion_message,
        truth.t_us if time_usec is None else time_usec, list(q), p, q_, r,
        round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), round(geo.alt_m * 1000.0),
        _clamp_int(vn * 100, *i16), _clamp_int(ve * 100, *i16), _clamp_int(vd * 100, *i16),
        _clamp_int(speed, 0, 65535), _clamp_int(speed, 0, 65535),
        _clamp_int(fx * mg, *i16), _clamp_int(fy * mg, *i16), _clamp_int(fz * mg, *i16),
    )  # fmt: skip


_UNKNOWN_COVARIANCE = [math.nan] + [0.0] * 20


def encode_odometry(mav: mavlink.MAVLink, truth: Truth, *, time_usec: int | None = None) -> bytes:
    """ODOMETRY: float truth, local NED about home, velocity in NED (child frame LOCAL_NED), FRD rates."""
    x, y, z = frames.enu_to_ned(truth.pos_enu_m)
    vx, vy, vz = frames.enu_to_ned(truth.vel_enu_mps)
    p, q_, r = frames.flu_to_frd(truth.omega_body_rad_s)
    q = frames.q_enu_flu_to_ned_frd(truth.q_wxyz)
    msg = mav.odometry_encode(
        truth.t_us if time_usec is None else time_usec,
        mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, x, y, z, list(q), vx, vy, vz,
        p, q_, r, _UNKNOWN_COVARIANCE, _UNKNOWN_COVARIANCE, 0, mavlink.MAV_ESTIMATOR_TYPE_NAIVE, 100,
    )  # fmt: skip
    return msg.pack(mav)


def encode_run_id(mav: mavlink.MAVLink, run_id: int, *, t_us: int) -> bytes:
    return mav.named_value_int_encode(t_us // 1000 & 0xFFFFFFFF, RUN_ID_NAME.encode(), run_id).pack(mav)


def encode_hold(mav: mavlink.MAVLink, *, t_us: int) -> bytes:
    """HOLD: the ticks that follow hold the vehicle until the controller's first answer."""
    return mav.named_value_int_encode(t_us // 1000 & 0xFFFFFFFF, HOLD_NAME.encode(), 1).pack(mav)


def encode_run_t0(mav: mavlink.MAVLink, t0_us: int) -> bytes:
    """RUN_T0: the hold is over; the flight's t = 0 is wire time ``t0_us`` (exact, in two fields)."""
    return mav.named_value_int_encode(t0_us // 1000 & 0xFFFFFFFF, RUN_T0_NAME.encode(), t0_us % 1000).pack(
        mav
    )


def decode_run_t0(msg: Any) -> int:
    """The wire time (µs) a RUN_T0 names."""
    return int(msg.time_boot_ms) * 1000 + int(msg.value)


def encode_command_ack(mav: mavlink.MAVLink, command: int, result: int) -> bytes:
    return mav.command_ack_encode(command, result).pack(mav)


# ------------------------------------------------------------------------------ controller → plant


def encode_actuators(mav: mavlink.MAVLink, t_us: int, controls: tuple[float, ...], *, armed: bool) -> bytes:
    padded = list(controls) + [0.0] * (16 - len(controls))
    mode = MODE_ARMED if armed else MODE_DISARMED
    return _frame(mav, mavlink.MAVLink_hil_actuator_controls_message, t_us, padded, mode, FLAG_LOCKSTEP)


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


# ------------------------------------------------------------------------------ framing (the hot messages)


_FRAME_HEADER = struct.Struct("<BBBBBBBHB")  # MAVLink 2: magic, len, incompat, compat, seq, sys, comp, id


def _frame(mav: mavlink.MAVLink, msgtype: Any, *values: Any) -> bytes:
    """The frame ``msgtype(*values).pack(mav)`` gives, bit for bit, at a quarter of the cost.

    The lockstep link sends two of these a tick; pymavlink's object-and-pack path costs ~12 µs each.
    The payload is the generated class's own ``unpacker``; values are in the declared order (the
    ``*_encode`` argument order, arrays as sequences). Signing falls back to pymavlink. Like
    ``msg.pack(mav)``, it leaves ``mav.seq`` alone (only ``mav.send`` advances it).
    tests/test_sitl_codec.py holds the bytes equal to pymavlink's.
    """
    if mav.signing.sign_outgoing:
        return msgtype(*values).pack(mav)
    wire = _WIRE_ORDER.get(msgtype)
    if wire is None:
        wire = _WIRE_ORDER[msgtype] = _wire_order(msgtype)
    if wire:
        flat: list[Any] = []
        for index, is_array in wire:
            if is_array:
                flat.extend(values[index])
            else:
                flat.append(values[index])
        values = tuple(flat)
    payload = msgtype.unpacker.pack(*values).rstrip(b"\0") or b"\0"  # MAVLink 2 strips trailing zeros
    msg_id = msgtype.id
    head = _FRAME_HEADER.pack(
        _V2_MAGIC, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16
    )
    body = head + payload
    return body + _mcrf4xx(body[1:] + bytes((msgtype.crc_extra,)), 0xFFFF).to_bytes(2, "little")


_WIRE_ORDER: dict[Any, tuple[tuple[int, bool], ...]] = {}


def _wire_order(msgtype: Any) -> tuple[tuple[int, bool], ...]:
    """(declared index, is an array) per wire field; empty if the orders agree and nothing is an array."""
    if "s" in msgtype.unpacker.format:
        raise ValueError(f"{msgtype.msgname} has a string field: encode it through pymavlink")
    declared = msgtype.fieldnames
    names, lengths = msgtype.ordered_fieldnames, msgtype.array_lengths
    wire = tuple((declared.index(name), length > 0) for name, length in zip(names, lengths, strict=True))
    return () if wire == tuple((i, False) for i in range(len(declared))) else wire


# ------------------------------------------------------------------------------ parsing


@dataclass
class Parser:
    """Frames MAVLink out of a byte stream; bad bytes and bad CRCs are counted, never raised.

    `feed(data)` returns the good messages in order. `rejected` counts what was dropped by kind
    (``bad_data`` for garbage and CRC failures, ``unknown`` for message ids outside the dialect).

    Speed: pymavlink's byte-at-a-time framer costs about 21 µs a message here, a quarter of the
    loopback's tick. Well-formed unsigned MAVLink 2 frames of a known id therefore take a lean path
    (`_decode_frame`): one slice, the CRC through fastcrc, and the generated class's own unpacker and
    constructor. Everything else — garbage, v1 frames, signed frames, bad CRCs, unknown ids, and any
    stream pymavlink is part-way through — goes to pymavlink from that byte on, so the messages and the
    rejection counts are exactly pymavlink's (tests/test_sitl_codec.py holds the two equal).
    """

    mav: mavlink.MAVLink
    rejected: Counter[str]
    pending: bytearray = field(default_factory=bytearray)

    @classmethod
    def create(cls, *, rejected: Counter[str] | None = None) -> Parser:
        """A fresh parser; ``rejected`` carries the counts on from an earlier one."""
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True
        return cls(mav=mav, rejected=Counter() if rejected is None else rejected)

    def feed(self, data: bytes) -> list[Any]:
        good: list[Any] = []
        if self.mav.buf_len():  # pymavlink holds part of a frame: it keeps the stream until it is idle
            return self._slow(data, good)
        buf = self.pending + data if self.pending else data
        self.pending = bytearray()
        end, i = len(buf), 0
        while i < end:
            if buf[i] != _V2_MAGIC or i + _V2_HEADER_LEN > end:
                break
            frame_len = buf[i + 1] + _V2_HEADER_LEN + _CRC_LEN
            if buf[i + 2] != 0:  # signed or unknown incompatibility flags: pymavlink's call
                break
            if i + frame_len > end:
                self.pending = bytearray(buf[i:])  # a frame split across reads
                return good
            msg = _decode_frame(bytes(buf[i : i + frame_len]))
            if msg is None:
                break
            good.append(msg)
            i += frame_len
        if i < end:
            self._slow(buf[i:], good)
        return good

    def _slow(self, data: bytes | bytearray, good: list[Any]) -> list[Any]:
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


_V2_MAGIC = mavlink.PROTOCOL_MARKER_V2
_V2_HEADER_LEN = mavlink.HEADER_LEN_V2
_CRC_LEN = 2


_Layout = tuple[Any, int, tuple[tuple[int, int], ...] | None]
_LAYOUTS: dict[int, _Layout | None] = {}


def _decode_frame(frame: bytes) -> Any:
    """One well-formed, unsigned MAVLink 2 frame → the pymavlink message it encodes, or None.

    The payload layout comes from the generated class (its ``unpacker``, ``orders``, ``lengths`` and
    ``crc_extra``), read as pymavlink's own `MAVLink.decode` reads it. None means "not for the lean
    path" (unknown id, bad CRC, a string field): the frame goes to pymavlink, which decodes or rejects it.
    """
    msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    layout = _LAYOUTS.get(msg_id, False)
    if layout is False:
        layout = _LAYOUTS[msg_id] = _layout(msg_id)
    if layout is None:
        return None
    msgtype, size, fields = layout
    crc = frame[-2] | frame[-1] << 8
    if _mcrf4xx(frame[1:-2] + bytes((msgtype.crc_extra,)), 0xFFFF) != crc:
        return None
    payload = frame[_V2_HEADER_LEN:-2]
    if len(payload) < size:
        payload += bytes(size - len(payload))  # MAVLink 2 strips trailing zeros
    t = msgtype.unpacker.unpack(payload[:size])
    if fields is None:  # no arrays, wire order = declared order (HIL_SENSOR, HIL_GPS)
        msg = msgtype(*t)
    else:
        msg = msgtype(*[t[tip] if n == 1 else list(t[tip : tip + n]) for tip, n in fields])
    msg._msgbuf = bytearray(frame)
    msg._payload = frame[6:-2]
    msg._crc = crc
    msg._header = mavlink.MAVLink_header(msg_id, 0, frame[3], frame[1], frame[4], frame[5], frame[6])
    return msg


def _layout(msg_id: int) -> _Layout | None:
    msgtype = mavlink.mavlink_map.get(msg_id)
    if msgtype is None or "s" in msgtype.unpacker.format:  # strings: their NUL handling stays pymavlink's
        return None
    lengths = msgtype.lengths
    fields = tuple((sum(lengths[:order]), lengths[order]) for order in msgtype.orders)
    in_order = fields == tuple((i, 1) for i in range(len(fields)))
    return msgtype, msgtype.unpacker.size, None if in_order else fields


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
