"""A PX4-like firmware double for `quav plant`, written from PX4 v1.14's sources, not from our firmware.

What it does is what PX4's ``simulator_mavlink`` module (SimulatorMavlink.cpp) does on its side of the
TCP link, and what it checks is what that module and EKF2 make of every field:

- **Connection**: a TCP client that retries every 500 µs until the simulator listens, TCP_NODELAY; then
  one HEARTBEAT (autopilot PX4 = 12, type 0, base_mode 128 only when armed, as ``send_heartbeat``) and
  MAV_CMD_SET_MESSAGE_INTERVAL asking for HIL_STATE_QUATERNION every 5 ms (``request_hil_state_quaternion``).
  It ignores everything PX4 has no handler for (NAMED_VALUE_INT, COMMAND_ACK, …).
- **Lockstep**: HIL_SENSOR with ``id`` 0 sets PX4's clock to its ``time_usec``; a ``time_usec`` of 0 or
  one that does not increase is rejected and counted (and not answered). PX4's modules produce no
  actuator output until its clock has run for a while (the double: ``hold_us`` of sim time from the
  first HIL_SENSOR); from then on every HIL_SENSOR is answered with one HIL_ACTUATOR_CONTROLS stamped
  with that HIL_SENSOR's time (PX4's ``hrt_absolute_time()`` is the lockstep clock): ``mode`` 1 | 128
  when armed, ``flags`` 1 (lockstep), controls zero when disarmed or the given throttle when armed.
- **HIL_SENSOR fields** (``update_sensors``): a group is used only when all its ``fields_updated`` bits
  are set (accel 0b111, gyro 0b111 << 3, mag 0b111 << 6, baro 0b1101 << 9; bit 10 would add an airspeed
  sensor); accel FRD m/s² within the ±16 g FIFO range, ≈ (0, 0, −g) at rest; gyro FRD rad/s within
  ±2000 °/s; mag FRD gauss of plausible strength, within EKF2's ±0.2 G gate of the world magnetic model
  at the GPS position, and — rotated to NED with the truth attitude and averaged over a GPS period —
  with declination and inclination within 2° of `quav_sitl.contracts.geomag` there (the field EKF2
  expects); abs_pressure in hPa (PX4 multiplies by 100), consistent with pressure_alt through the
  standard atmosphere PX4 uses (QNH 1013.25 hPa) and with the GPS altitude; temperature in °C.
- **HIL_GPS fields** (``handle_message_hil_gps`` and EKF2's ``gps_is_good`` with its default
  parameters): fix ≥ 3, ≥ 6 satellites, eph ≤ 3 m, epv ≤ 5 m (cm on the wire, 65535 = unknown is a
  failure), velocity always meaningful (PX4 sets ``vel_ned_valid``), ground speed = |v_NE|, course in
  cdeg 0..35999 agreeing with v_NE or 65535 (unknown), ``id`` 0, ``yaw`` 0 (no heading), position near
  the expected home; at rest on the ground, EKF2's filtered drift rates (10 s low-pass of the position
  derivative and of the horizontal velocity) are tracked against EKF2_REQ_HDRIFT / EKF2_REQ_VDRIFT.
- **HIL_STATE_QUATERNION** (ground truth only in PX4): unit quaternion, degE7/mm position near the GPS
  fix, cm/s velocity, mG acceleration ≈ (0, 0, −1000) at rest.

Every check is counted (``checks``) and every failure is counted by name (``failures``), with the first
few messages kept (``examples``), so a test can assert that each check ran and none failed.
"""

from __future__ import annotations

import math
import socket
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from quav_sitl.contracts import geomag

# PX4's SensorSource bits (SimulatorMavlink.hpp)
ACCEL = 0b111
GYRO = 0b111000
MAG = 0b111000000
BARO = 0b1101000000000
DIFF_PRESS = 0b10000000000
# PX4 constants
ONE_G = 9.80665
ACCEL_RANGE = 16.0 * ONE_G
GYRO_RANGE = math.radians(2000.0)
QNH_HPA = 1013.25
# EKF2 defaults (ekf2_params.c): GPS quality and the WMM strength gate
REQ_EPH_M, REQ_EPV_M, REQ_NSATS, REQ_FIX = 3.0, 5.0, 6, 3
REQ_HDRIFT, REQ_VDRIFT = 0.1, 0.2
GPS_FILTER_TAU_S = 10.0
MAG_STRENGTH_GATE_G = 0.2
MAG_ANGLE_TOL_DEG = 2.0
EARTH_R = 6_371_000.0


def baro_altitude_m(pressure_hpa: float) -> float:
    """The standard-atmosphere altitude PX4 computes from a pressure (T0 288.15 K, −6.5 K/km, QNH)."""
    t0, lapse, r, g = 288.15, -0.0065, 287.05, ONE_G
    return ((pressure_hpa / QNH_HPA) ** (-(lapse * r) / g) * t0 - t0) / lapse


def rotate(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple[float, ...]:
    """v rotated by the unit quaternion q (w, x, y, z): body FRD → NED for PX4's attitude."""
    w, x, y, z = q
    r = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    return tuple(row[0] * v[0] + row[1] * v[1] + row[2] * v[2] for row in r)


@dataclass
class DoubleReport:
    received: Counter[str] = field(default_factory=Counter)
    checks: Counter[str] = field(default_factory=Counter)
    failures: Counter[str] = field(default_factory=Counter)
    examples: list[str] = field(default_factory=list)
    rejected_times: int = 0
    answers: int = 0
    first_sensor_us: int | None = None
    first_answer_us: int | None = None
    last_sensor_us: int = 0
    gps_fixes: list[tuple[float, float, float]] = field(default_factory=list)  # lat, lon, alt (deg, m)
    mag_angles: list[tuple[float, float]] = field(default_factory=list)  # mean declination, inclination °
    max_drift: dict[str, float] = field(default_factory=lambda: {"hdrift": 0.0, "vdrift": 0.0, "hspeed": 0.0})
    closed_by_plant: bool = False

    @property
    def hold_us(self) -> int | None:
        """Sim time from the first HIL_SENSOR to the first answer."""
        if self.first_sensor_us is None or self.first_answer_us is None:
            return None
        return self.first_answer_us - self.first_sensor_us

    @property
    def sim_us(self) -> int:
        return 0 if self.first_sensor_us is None else self.last_sensor_us - self.first_sensor_us


class Px4Double:
    """One PX4-like firmware on ``port``. ``throttle`` None: disarmed (motors at zero), on the ground;
    a number: armed, every motor at that throttle. ``expect_home``: (lat, lon, alt) the fixes must be near."""

    def __init__(
        self,
        port: int,
        *,
        host: str = "127.0.0.1",
        throttle: float | None = None,
        n_motors: int = 4,
        hold_us: int = 300_000,
        expect_home: tuple[float, float, float] | None = None,
        sysid: int = 1,
    ) -> None:
        self.port, self.host = port, host
        self.throttle, self.n_motors, self.hold_us = throttle, n_motors, hold_us
        self.expect_home = expect_home
        self.armed = throttle is not None
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)  # MAV_SYS_ID, MAV_COMP_ID
        self.mav.robust_parsing = True
        self.report = DoubleReport()
        self._q: tuple[float, float, float, float] | None = None  # truth attitude (FRD → NED)
        self._mag_sum = [0.0, 0.0, 0.0]
        self._mag_n = 0
        self._gps_prev: tuple[int, float, float, float] | None = None  # t_us, lat, lon, alt
        self._pos_filt = [0.0, 0.0, 0.0]
        self._vel_filt = [0.0, 0.0]
        self._gps_time = 0
        self.sock: socket.socket | None = None

    # ------------------------------------------------------------------ checks

    def _check(self, name: str, ok: bool, detail: Any = "") -> None:
        self.report.checks[name] += 1
        if not ok:
            self.report.failures[name] += 1
            if len(self.report.examples) < 20:
                self.report.examples.append(f"{name}: {detail}")

    def _on_sensor(self, m: Any) -> bool:
        """Checks one HIL_SENSOR; True if PX4 would take its time (and so answer it)."""
        r = self.report
        if m.time_usec <= 0 or m.time_usec <= r.last_sensor_us:
            r.rejected_times += 1
            return False
        if r.first_sensor_us is None:
            r.first_sensor_us = m.time_usec
        r.last_sensor_us = m.time_usec
        f = m.fields_updated
        self._check("sensor.id", m.id == 0, m.id)
        for name, bits in (("accel", ACCEL), ("gyro", GYRO), ("mag", MAG), ("baro", BARO)):
            self._check(f"sensor.fields.{name}", f & bits == bits, bin(f))
        self._check("sensor.fields.no_airspeed", not f & DIFF_PRESS, bin(f))
        values = (m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro, m.xmag, m.ymag, m.zmag,
                  m.abs_pressure, m.pressure_alt, m.temperature)  # fmt: skip
        self._check("sensor.finite", all(math.isfinite(v) for v in values), values)
        acc, gyro, mag = (m.xacc, m.yacc, m.zacc), (m.xgyro, m.ygyro, m.zgyro), (m.xmag, m.ymag, m.zmag)
        self._check("sensor.accel_range", max(map(abs, acc)) <= ACCEL_RANGE, acc)
        self._check("sensor.gyro_range", max(map(abs, gyro)) <= GYRO_RANGE, gyro)
        if not self.armed:  # disarmed on the ground: at rest and level
            err = math.dist(acc, (0.0, 0.0, -ONE_G))
            self._check("sensor.accel_at_rest_frd", err < 1.0, acc)
            self._check("sensor.gyro_at_rest", math.hypot(*gyro) < 0.05, gyro)
        strength = math.hypot(*mag)
        self._check("sensor.mag_gauss", 0.2 <= strength <= 0.7, strength)
        if r.gps_fixes:
            lat, lon, alt = r.gps_fixes[-1]
            expected = geomag.strength_gauss(lat, lon)
            self._check("sensor.mag_ekf2_strength_gate", abs(strength - expected) <= MAG_STRENGTH_GATE_G,
                        (strength, expected))  # fmt: skip
            self._check("sensor.baro_vs_gps_alt", abs(m.pressure_alt - alt) < 10.0, (m.pressure_alt, alt))
        if self._q is not None:
            ned = rotate(self._q, mag)
            self._mag_sum = [s + v for s, v in zip(self._mag_sum, ned, strict=True)]
            self._mag_n += 1
        self._check("sensor.pressure_hpa", 300.0 <= m.abs_pressure <= 1100.0, m.abs_pressure)
        alt_from_p = baro_altitude_m(m.abs_pressure)
        self._check(
            "sensor.pressure_alt", abs(alt_from_p - m.pressure_alt) < 1.0, (alt_from_p, m.pressure_alt)
        )
        self._check("sensor.temperature_c", -60.0 <= m.temperature <= 60.0, m.temperature)
        return True

    def _mag_direction(self) -> None:
        """The mean NED field since the last fix against the world magnetic model at that fix."""
        if self._mag_n < 10 or not self.report.gps_fixes:
            return
        n, e, d = (s / self._mag_n for s in self._mag_sum)
        self._mag_sum, self._mag_n = [0.0, 0.0, 0.0], 0
        lat, lon, _ = self.report.gps_fixes[-1]
        dec = math.degrees(math.atan2(e, n))
        inc = math.degrees(math.atan2(d, math.hypot(n, e)))
        self.report.mag_angles.append((dec, inc))
        dec_err = math.degrees(math.remainder(math.radians(dec) - geomag.declination_rad(lat, lon), math.tau))
        inc_err = inc - math.degrees(geomag.inclination_rad(lat, lon))
        self._check("sensor.mag_declination", abs(dec_err) <= MAG_ANGLE_TOL_DEG, (dec, lat, lon))
        self._check("sensor.mag_inclination", abs(inc_err) <= MAG_ANGLE_TOL_DEG, (inc, lat, lon))

    def _on_gps(self, m: Any) -> None:
        self._check("gps.time", m.time_usec > 0 and m.time_usec > self._gps_time, m.time_usec)
        self._gps_time = max(self._gps_time, m.time_usec)
        self._check("gps.fix_3d", m.fix_type >= REQ_FIX, m.fix_type)
        self._check("gps.eph", 0 < m.eph <= 100 * REQ_EPH_M, m.eph)
        self._check("gps.epv", 0 < m.epv <= 100 * REQ_EPV_M, m.epv)
        self._check("gps.satellites", REQ_NSATS <= m.satellites_visible < 255, m.satellites_visible)
        self._check("gps.id", m.id == 0, m.id)
        self._check("gps.yaw_unset", m.yaw == 0, m.yaw)
        lat, lon, alt = m.lat / 1e7, m.lon / 1e7, m.alt / 1e3
        self._check("gps.lat_lon", abs(lat) <= 90.0 and abs(lon) <= 180.0, (lat, lon))
        if self.expect_home is not None:
            hl, hn, ha = self.expect_home
            north = math.radians(lat - hl) * EARTH_R
            east = math.radians(lon - hn) * EARTH_R * math.cos(math.radians(hl))
            self._check("gps.near_home", math.hypot(north, east) < 10.0 and abs(alt - ha) < 5.0,
                        (lat, lon, alt))  # fmt: skip
        speed = math.hypot(m.vn, m.ve)
        self._check("gps.ground_speed", m.vel != 65535 and abs(m.vel - speed) <= 1.0, (m.vel, speed))
        if m.cog == 65535:
            self._check("gps.cog_unknown_only_when_slow", speed < 50.0, (m.cog, speed))
        else:
            course = math.degrees(math.atan2(m.ve, m.vn)) % 360.0
            err = abs(math.remainder(m.cog / 100.0 - course, 360.0))
            self._check("gps.cog", 0 <= m.cog < 36000 and (speed < 1.0 or err < 0.5), (m.cog, course))
        if not self.armed:
            self._check("gps.at_rest_velocity", math.hypot(m.vn, m.ve, m.vd) < 50.0, (m.vn, m.ve, m.vd))
            self._drift(m.time_usec, lat, lon, alt, m.vn / 100.0, m.ve / 100.0)
        self._mag_direction()  # the mean field over the period that ends here, at the fix before it
        self.report.gps_fixes.append((lat, lon, alt))

    def _drift(self, t_us: int, lat: float, lon: float, alt: float, vn: float, ve: float) -> None:
        """EKF2's at-rest drift filters (gps_is_good), default limits."""
        prev = self._gps_prev
        self._gps_prev = (t_us, lat, lon, alt)
        if prev is None:
            return
        dt = min(max((t_us - prev[0]) * 1e-6, 0.001), GPS_FILTER_TAU_S)
        k = dt / GPS_FILTER_TAU_S
        dn = math.radians(lat - prev[1]) * EARTH_R
        de = math.radians(lon - prev[2]) * EARTH_R * math.cos(math.radians(lat))
        dd = prev[3] - alt
        limits = (REQ_HDRIFT, REQ_HDRIFT, REQ_VDRIFT)
        rates = [max(-10 * lim, min(10 * lim, d / dt)) for d, lim in zip((dn, de, dd), limits, strict=True)]
        self._pos_filt = [r * k + f * (1 - k) for r, f in zip(rates, self._pos_filt, strict=True)]
        vel = [max(-10 * REQ_HDRIFT, min(10 * REQ_HDRIFT, v)) for v in (vn, ve)]
        self._vel_filt = [v * k + f * (1 - k) for v, f in zip(vel, self._vel_filt, strict=True)]
        now = {
            "hdrift": math.hypot(*self._pos_filt[:2]),
            "vdrift": abs(self._pos_filt[2]),
            "hspeed": math.hypot(*self._vel_filt),
        }
        for name, value in now.items():
            self.report.max_drift[name] = max(self.report.max_drift[name], value)
            limit = REQ_VDRIFT if name == "vdrift" else REQ_HDRIFT
            self._check(f"gps.ekf2_{name}", value <= limit, value)

    def _on_state(self, m: Any) -> None:
        q = tuple(m.attitude_quaternion)
        norm = math.sqrt(sum(c * c for c in q))
        self._check("state.time", m.time_usec > 0, m.time_usec)
        self._check("state.unit_quaternion", abs(norm - 1.0) < 1e-3, q)
        self._q = tuple(c / norm for c in q) if norm > 0 else None  # type: ignore[assignment]
        if self.report.gps_fixes:
            lat, lon, alt = self.report.gps_fixes[-1]
            north = (m.lat / 1e7 - lat) * math.pi / 180 * EARTH_R
            east = (m.lon / 1e7 - lon) * math.pi / 180 * EARTH_R * math.cos(math.radians(lat))
            self._check("state.position_near_gps", math.hypot(north, east) < 5.0 and abs(m.alt / 1e3 - alt) < 5.0,
                        (m.lat, m.lon, m.alt))  # fmt: skip
        if not self.armed:
            self._check("state.at_rest_velocity", math.hypot(m.vx, m.vy, m.vz) <= 1, (m.vx, m.vy, m.vz))
            acc = (m.xacc, m.yacc, m.zacc)
            self._check("state.at_rest_accel_mg", math.dist(acc, (0, 0, -1000)) < 20, acc)
            _, x, y, _ = self._q or (1.0, 0.0, 0.0, 0.0)
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y)))))
            self._check("state.level_at_rest", tilt < 1.0, tilt)

    # ------------------------------------------------------------------ the link

    def _send(self, msg: Any) -> None:
        assert self.sock is not None
        self.sock.sendall(msg.pack(self.mav))

    def connect(self, *, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:  # as simulator_mavlink: connect, or close and retry after 500 µs
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                sock.connect((self.host, self.port))
                break
            except OSError:
                sock.close()
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.0005)
        self.sock = sock
        base_mode = 128 if self.armed else 0
        self._send(self.mav.heartbeat_encode(0, 12, base_mode, 0, 0))  # type 0, MAV_AUTOPILOT_PX4
        self._send(self.mav.command_long_encode(
            0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            float(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION), 5e3, 0, 0, 0, 0, 0,
        ))  # fmt: skip

    def run(self, *, max_sim_s: float = 10.0, wall_timeout_s: float = 60.0) -> DoubleReport:
        """Serve until the plant closes the link, ``max_sim_s`` of sim time pass, or the wall timeout."""
        if self.sock is None:
            self.connect()
        assert self.sock is not None
        self.sock.settimeout(1.0)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        deadline = time.monotonic() + wall_timeout_s
        r = self.report
        try:
            while time.monotonic() < deadline and r.sim_us < max_sim_s * 1e6:
                try:
                    data = self.sock.recv(65536)
                except TimeoutError:
                    continue
                if not data:
                    r.closed_by_plant = True
                    break
                out = b""
                for msg in parser.parse_buffer(data) or []:
                    kind = msg.get_type()
                    r.received[kind] += 1
                    if kind == "HIL_SENSOR":
                        if self._on_sensor(msg) and msg.time_usec - r.first_sensor_us >= self.hold_us:
                            out += self._answer(msg.time_usec)
                    elif kind == "HIL_GPS":
                        self._on_gps(msg)
                    elif kind == "HIL_STATE_QUATERNION":
                        self._on_state(msg)
                    elif kind == "BAD_DATA":
                        self._check("link.bad_data", False, getattr(msg, "reason", ""))
                if out:
                    self.sock.sendall(out)
        except (ConnectionError, OSError):
            r.closed_by_plant = True
        finally:
            self.sock.close()
            self.sock = None
        return r

    def _answer(self, t_us: int) -> bytes:
        r = self.report
        if r.first_answer_us is None:
            r.first_answer_us = t_us
        r.answers += 1
        level = 0.0 if self.throttle is None else self.throttle
        controls = [level] * self.n_motors + [0.0] * (16 - self.n_motors)
        mode = 1 | (128 if self.armed else 0)  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | SAFETY_ARMED
        return self.mav.hil_actuator_controls_encode(t_us, controls, mode, 1).pack(self.mav)
