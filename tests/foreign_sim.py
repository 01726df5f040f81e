"""A foreign PX4-protocol simulator: the double of a third-party Python simulator our firmware must fly.

Written from PX4's documented simulator conventions (the MAVLink messages' definitions, PX4's
"Simulation" pages and simulator_mavlink's handling of them), and unlike our plant in every point where a
real one was found to differ (issue 18):

- **its home** is elsewhere: lat 40.0°, lon −74.3°, alt 0 m (not Zürich), and its Earth is WGS-84's
  equatorial radius on a flat projection (not our 6,371 km);
- **HIL_SENSOR** carries only accel and gyro (``fields_updated`` = 7 | 56): no mag, no baro; no HIL_GPS
  at all; no RUN_ID, no HOLD/RUN_T0, no reset bit, no ODOMETRY; it ignores every command (so
  HIL_STATE_QUATERNION comes every tick whatever the firmware asks);
- **HIL_STATE_QUATERNION** comes *before* HIL_SENSOR in each tick, with its body rates in **FLU**
  (the spec says FRD: wrong, but that simulator does it);
- **time** starts at one tick (4,000 µs), never 0, and does not wait for the firmware: when no
  HIL_ACTUATOR_CONTROLS for the tick has come within 10 ms (wall, over TCP) it flies the tick with
  zero thrust;
- **its own physics**, in NED/FRD: a rigid body stepped by semi-implicit Euler at 1 kHz (4 steps a
  250 Hz tick), rotors as first-order lags (50 ms) on the commanded speed ω = c·ω_max (PX4's
  convention for rotor-speed simulators), thrust b·ω², reaction torque κ·b·ω², linear drag on the
  velocity, and a ground that stops the vehicle (velocity and rotation) at d = 0 until the thrust lifts
  it;
- **its airframe**: 1.0 kg, inertia 0.025/0.025/0.03 kg·m², rotors at (±0.17, ±0.17) m in PX4's quad-x
  order (1 front-right, 2 rear-left, 3 front-left, 4 rear-right; 1 and 2 counter-clockwise seen from
  above), b = 5e-6 N/(rad/s)², ω_max = 1,000 rad/s, κ = 0.02 m, τm = 50 ms. Its vehicle file for our
  firmware is ``tests/foreign_quad.toml``.

`ForeignSim` is the simulator without sockets (`tick_bytes`, `advance`); `fly_in_process` drives it
with a `FlightSoftware` in one process (deterministic: every answer is in time); `serve_tcp` is the
simulator on a TCP port with its 10 ms rule.
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from quav_sitl.contracts.frames import GeoPoint

FOREIGN_HOME = GeoPoint(lat_deg=40.0, lon_deg=-74.3, alt_m=0.0)
EARTH_A_M = 6_378_137.0  # WGS-84 equatorial radius: this simulator's flat-Earth projection
G = 9.80665
TICK_US = 4_000  # 250 Hz: one HIL_SENSOR per tick
STEPS_PER_TICK = 4  # 1 kHz physics
ANSWER_TIMEOUT_S = 0.010
FIELDS_IMU = 7 | 56  # accel | gyro


@dataclass(frozen=True)
class Airframe:
    mass_kg: float = 1.0
    inertia_kg_m2: tuple[float, float, float] = (0.025, 0.025, 0.03)
    # FRD positions (x forward, y right) and spin (+1: counter-clockwise seen from above), PX4 quad-x order
    rotors: tuple[tuple[float, float, int], ...] = (
        (0.17, 0.17, 1),  # 1 front-right
        (-0.17, -0.17, 1),  # 2 rear-left
        (0.17, -0.17, -1),  # 3 front-left
        (-0.17, 0.17, -1),  # 4 rear-right
    )
    thrust_coeff: float = 5e-6
    moment_coeff_m: float = 0.02
    speed_max_rad_s: float = 1000.0
    motor_tau_s: float = 0.05
    drag_n_per_mps: float = 0.25  # linear drag on the velocity
    angular_drag_nm_per_rad_s: float = 0.002


def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))


def _u16(x: float) -> int:
    return max(0, min(65535, round(x)))


def _qmul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _rot(q: tuple[float, ...], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """Body (FRD) → NED."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z)) * v[0] + 2 * (x * y - w * z) * v[1] + 2 * (x * z + w * y) * v[2],
        2 * (x * y + w * z) * v[0] + (1 - 2 * (x * x + z * z)) * v[1] + 2 * (y * z - w * x) * v[2],
        2 * (x * z - w * y) * v[0] + 2 * (y * z + w * x) * v[1] + (1 - 2 * (x * x + y * y)) * v[2],
    )


def _rot_inv(q: tuple[float, ...], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """NED → body (FRD)."""
    return _rot((q[0], -q[1], -q[2], -q[3]), v)


class ForeignSim:
    """The simulator's state and protocol, without sockets (NED world, FRD body)."""

    def __init__(
        self,
        *,
        seed: int = 0,
        home: GeoPoint = FOREIGN_HOME,
        airframe: Airframe | None = None,
        accel_noise_mps2: float = 0.03,
        gyro_noise_rad_s: float = 0.003,
    ) -> None:
        self.af = airframe if airframe is not None else Airframe()
        self.home = home
        self.rng = np.random.default_rng(seed)
        self.accel_noise, self.gyro_noise = accel_noise_mps2, gyro_noise_rad_s
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.t_us = TICK_US  # the pending tick's time
        self.pos_ned = [0.0, 0.0, 0.0]
        self.vel_ned = [0.0, 0.0, 0.0]
        self.q = (1.0, 0.0, 0.0, 0.0)  # FRD → NED
        self.omega_frd = [0.0, 0.0, 0.0]
        self.rotor_speed = [0.0] * 4
        self.accel_ned = (0.0, 0.0, 0.0)  # the last step's acceleration (for the specific force)
        self.on_ground = True
        self.zero_thrust_ticks = 0
        self.ticks = 0

    # ------------------------------------------------------------------ what it sends

    def geodetic(self) -> tuple[float, float, float]:
        n, e, d = self.pos_ned
        lat = self.home.lat_deg + math.degrees(n / EARTH_A_M)
        lon = self.home.lon_deg + math.degrees(e / (EARTH_A_M * math.cos(math.radians(self.home.lat_deg))))
        return lat, lon, self.home.alt_m - d

    def specific_force_frd(self) -> tuple[float, float, float]:
        a = self.accel_ned
        return _rot_inv(self.q, (a[0], a[1], a[2] - G))

    def tick_bytes(self) -> bytes:
        """The pending tick: HIL_STATE_QUATERNION first (rates in FLU, as that simulator has it), then
        HIL_SENSOR (accel and gyro only)."""
        lat, lon, alt = self.geodetic()
        p, q_, r = self.omega_frd
        f = self.specific_force_frd()
        vn, ve, vd = self.vel_ned
        speed = math.sqrt(vn * vn + ve * ve + vd * vd)
        mg = 1000.0 / G
        state = self.mav.hil_state_quaternion_encode(
            self.t_us, list(self.q), p, -q_, -r,  # FLU rates: wrong, but real
            round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0),
            _i16(vn * 100), _i16(ve * 100), _i16(vd * 100), _u16(speed * 100), _u16(speed * 100),
            _i16(f[0] * mg), _i16(f[1] * mg), _i16(f[2] * mg),
        )  # fmt: skip
        na = self.rng.standard_normal(3) * self.accel_noise
        ng = self.rng.standard_normal(3) * self.gyro_noise
        sensor = self.mav.hil_sensor_encode(
            self.t_us, f[0] + na[0], f[1] + na[1], f[2] + na[2], p + ng[0], q_ + ng[1], r + ng[2],
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, FIELDS_IMU, 0,
        )  # fmt: skip
        return state.pack(self.mav) + sensor.pack(self.mav)

    # ------------------------------------------------------------------ what it reads

    def answer_in(self, data: bytes) -> tuple[float, ...] | None:
        """The controls of the HIL_ACTUATOR_CONTROLS for the pending tick in ``data`` (disarmed: zeros);
        anything else (heartbeats, commands, answers to other ticks) is ignored."""
        found = None
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "HIL_ACTUATOR_CONTROLS" and msg.time_usec == self.t_us:
                armed = bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                found = tuple(min(1.0, max(0.0, c)) if armed else 0.0 for c in msg.controls[:4])
        return found

    # ------------------------------------------------------------------ physics

    def advance(self, controls: tuple[float, ...] | None) -> None:
        """Fly the pending tick with ``controls`` (None: no answer in time, zero thrust)."""
        if controls is None:
            controls = (0.0, 0.0, 0.0, 0.0)
            self.zero_thrust_ticks += 1
        af = self.af
        dt = TICK_US * 1e-6 / STEPS_PER_TICK
        cmd = [c * af.speed_max_rad_s for c in controls]
        ix, iy, iz = af.inertia_kg_m2
        k = dt / af.motor_tau_s
        for _ in range(STEPS_PER_TICK):
            w = self.rotor_speed
            for i in range(4):
                w[i] += (cmd[i] - w[i]) * k
            thrust = [af.thrust_coeff * wi * wi for wi in w]
            total = sum(thrust)
            tx = sum(-r[1] * f for r, f in zip(af.rotors, thrust, strict=True))  # r × (0, 0, −F)
            ty = sum(r[0] * f for r, f in zip(af.rotors, thrust, strict=True))
            tz = sum(r[2] * af.moment_coeff_m * f for r, f in zip(af.rotors, thrust, strict=True))
            p, q_, r_ = self.omega_frd
            cd = af.angular_drag_nm_per_rad_s
            # Euler's equations, FRD
            dp = (tx - (iz - iy) * q_ * r_ - cd * p) / ix
            dq = (ty - (ix - iz) * r_ * p - cd * q_) / iy
            dr = (tz - (iy - ix) * p * q_ - cd * r_) / iz
            self.omega_frd = [p + dp * dt, q_ + dq * dt, r_ + dr * dt]
            f_ned = _rot(self.q, (0.0, 0.0, -total))
            v = self.vel_ned
            a = [
                (f_ned[0] - af.drag_n_per_mps * v[0]) / af.mass_kg,
                (f_ned[1] - af.drag_n_per_mps * v[1]) / af.mass_kg,
                (f_ned[2] - af.drag_n_per_mps * v[2]) / af.mass_kg + G,
            ]
            v_new = [v[0] + a[0] * dt, v[1] + a[1] * dt, v[2] + a[2] * dt]
            pos = self.pos_ned
            pos_new = [pos[0] + v_new[0] * dt, pos[1] + v_new[1] * dt, pos[2] + v_new[2] * dt]
            # the attitude: q ← q ⊗ exp(½ ω dt)
            p, q_, r_ = self.omega_frd
            ang = math.sqrt(p * p + q_ * q_ + r_ * r_) * dt
            if ang > 1e-12:
                s = math.sin(0.5 * ang) / (ang / dt)
                dq_ = (math.cos(0.5 * ang), p * s, q_ * s, r_ * s)
            else:
                dq_ = (1.0, 0.5 * p * dt, 0.5 * q_ * dt, 0.5 * r_ * dt)
            qn = _qmul(self.q, dq_)
            n = math.sqrt(sum(c * c for c in qn))
            self.q = tuple(c / n for c in qn)
            # the ground: d = 0 holds the vehicle until the thrust lifts it: no bounce, friction stops it
            # and its rotation (its attitude stays what it was: nothing turns without the gyro seeing it)
            if pos_new[2] >= 0.0 and v_new[2] >= 0.0:
                pos_new[2] = 0.0
                v_new = [0.0, 0.0, 0.0]
                self.omega_frd = [0.0, 0.0, 0.0]
                self.on_ground = True
            else:
                self.on_ground = False
            self.accel_ned = ((v_new[0] - v[0]) / dt, (v_new[1] - v[1]) / dt, (v_new[2] - v[2]) / dt)
            self.vel_ned, self.pos_ned = v_new, pos_new
        self.t_us += TICK_US
        self.ticks += 1

    def truth_enu(self) -> tuple[float, float, float]:
        n, e, d = self.pos_ned
        return (e, n, -d)


def fly_in_process(
    sim: ForeignSim,
    firmware: Any,
    seconds: float,
    *,
    on_tick: Callable[[ForeignSim, Any], None] | None = None,
) -> None:
    """Fly ``firmware`` (a `FlightSoftware`) on ``sim`` for ``seconds`` of sim time, in one process: every
    byte goes through MAVLink framing both ways, and every answer is in time."""
    from quav_sitl.lockstep import codec

    parser = codec.Parser.create()
    sim.answer_in(firmware.on_connect())
    for _ in range(round(seconds * 1e6 / TICK_US)):
        up = b""
        for msg in parser.feed(sim.tick_bytes()):
            up += firmware.handle(msg)
        sim.advance(sim.answer_in(up))
        if on_tick is not None:
            on_tick(sim, firmware)


def serve_tcp(server: socket.socket, seconds: float, result: dict, *, sim: ForeignSim | None = None) -> None:
    """The simulator on a listening TCP socket: one connection, ``seconds`` of sim time; a tick whose
    answer has not come within 10 ms of wall time is flown with zero thrust. ``result`` gets the
    simulator (``sim``) and any ``error``."""
    sim = sim if sim is not None else ForeignSim()
    result["sim"] = sim
    try:
        conn, _ = server.accept()
    except OSError as exc:
        result["error"] = f"no controller connected: {exc}"
        return
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    conn.setblocking(False)
    try:
        for _ in range(round(seconds * 1e6 / TICK_US)):
            conn.sendall(sim.tick_bytes())
            deadline = time.monotonic() + ANSWER_TIMEOUT_S
            controls = None
            while controls is None:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    break
                ready, _, _ = select.select([conn], [], [], left)
                if not ready:
                    break
                data = conn.recv(65536)
                if not data:
                    result["error"] = "the controller hung up"
                    return
                controls = sim.answer_in(data)
            sim.advance(controls)
    except OSError as exc:
        result["error"] = f"link failed: {exc}"
    finally:
        conn.close()
