"""The messages the vehicle streams and sends on request, each built from the firmware's latest state.

Pure functions: one per message (HEARTBEAT, SYS_STATUS, ATTITUDE, LOCAL_POSITION_NED,
GLOBAL_POSITION_INT, HOME_POSITION, EXTENDED_SYS_STATE, VFR_HUD, BATTERY_STATUS, MISSION_CURRENT,
AUTOPILOT_VERSION) and `build(msg_id, firmware, …)` choosing among them. No sockets and no clocks:
what the link knows (link lost, plant live, bad frames) is passed in.

Identity (docs/design.md §5): HEARTBEAT as a PX4 quadrotor (autopilot PX4, PX4's custom-mode encoding,
`firmware_bridge.gcs.px4`). Frames: the commander works in ENU/FLU; every conversion to MAVLink's
NED/FRD is done with `quav_sitl.contracts.frames`. ``time_boot_ms`` is sim time, as in PX4's lockstep
SITL, kept monotonic for the life of the process by `BootTime` (the station's one clock for every stream).
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge import commander as cmdr
from firmware_bridge.gcs import px4
from quav_sitl.contracts import frames

SENSOR_STALE_S = 0.5  # sim seconds: a sensor not updated for this long is unhealthy
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # reported as PX4 v1.15.0 release
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
S = mavlink  # short alias for the sensor bits below
SENSOR_BITS = {
    "gyro": S.MAV_SYS_STATUS_SENSOR_3D_GYRO,
    "accel": S.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": S.MAV_SYS_STATUS_SENSOR_3D_MAG,
    "baro": S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    "gps": S.MAV_SYS_STATUS_SENSOR_GPS,
}
CONTROL_BITS = (
    S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
_ZERO = (0.0, 0.0, 0.0)


def build(
    msg_id: int,
    firmware: Any,
    *,
    home: frames.GeoPoint,
    system_id: int,
    link_lost: bool,
    plant_live: bool,
    bad_frames: int,
    time_boot_ms: int | None = None,
) -> Any:
    """The message ``msg_id`` from the firmware's latest state, or None if the vehicle has none.
    ``time_boot_ms``: the process's boot time (`BootTime`; None: the flight's sim time)."""
    fw = firmware
    tb = time_boot_ms
    if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
        return heartbeat(fw, link_lost=link_lost)
    if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
        return sys_status(fw, plant_live=plant_live, bad_frames=bad_frames)
    if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
        return attitude(fw, time_boot_ms=tb)
    if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        return local_position_ned(fw, time_boot_ms=tb)
    if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
        return global_position_int(fw, home=home, time_boot_ms=tb)
    if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
        return home_position(fw, home=home, time_boot_ms=tb)
    if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        return extended_sys_state(fw)
    if msg_id == mavlink.MAVLINK_MSG_ID_VFR_HUD:
        return vfr_hud(fw, home=home)
    if msg_id == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
        return battery_status(fw)
    if msg_id == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
        return mission_current(fw)
    if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return autopilot_version(system_id=system_id)
    return None


# ------------------------------------------------------------------ the firmware's state, in MAVLink's terms


def euler_rad(state: Any) -> tuple[float, float, float]:
    """The estimate's ENU/FLU Euler angles, zero before the first estimate."""
    return _ZERO if state is None else state.euler_rad


def heading_cdeg(state: Any) -> int:
    """The NED heading in centidegrees, 0..35999."""
    yaw_ned = frames.euler_enu_flu_to_ned_frd(euler_rad(state))[2]
    return round(math.degrees(yaw_ned) % 360.0 * 100) % 36000


def _time_boot_ms(state: Any, given: int | None = None) -> int:
    if given is not None:
        return given & 0xFFFFFFFF
    return 0 if state is None else int(state.t_s * 1000) & 0xFFFFFFFF


class BootTime:
    """``time_boot_ms`` for the life of the process: the flight's sim time (as PX4's lockstep SITL), moved
    on at every restart of that time (a new run, a controller that joined a run) so that it never goes
    back. Every stream takes it from here, so they all agree (MAVProxy warns "Time has wrapped" when one
    goes back 30 s)."""

    def __init__(self) -> None:
        self._offset_ms = 0
        self._last_flight_ms: int | None = None
        self.ms = 0  # the last value handed out

    def update(self, flight_t_s: float | None) -> int:
        """The boot time at the flight time ``flight_t_s`` (None: no state yet, the last value)."""
        if flight_t_s is None:
            return self.ms
        t = int(flight_t_s * 1000)
        if self._last_flight_ms is not None and t < self._last_flight_ms:  # sim time restarted
            self._offset_ms = self.ms - t
        self._last_flight_ms = t
        self.ms = max(self.ms, self._offset_ms + t)
        return self.ms


def _pos_enu_m(state: Any) -> tuple[float, float, float]:
    return _ZERO if state is None else state.pos_enu_m


def _vel_enu_mps(state: Any) -> tuple[float, float, float]:
    return _ZERO if state is None else state.vel_enu_mps


# ------------------------------------------------------------------ one function per message


def heartbeat(firmware: Any, *, link_lost: bool) -> Any:
    c = firmware.commander
    if firmware.last_state is None:
        status = mavlink.MAV_STATE_BOOT
    elif link_lost and c.armed:
        status = mavlink.MAV_STATE_CRITICAL
    else:
        status = mavlink.MAV_STATE_ACTIVE if c.armed else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, px4.base_mode(c.mode, armed=c.armed),
        px4.custom_mode(c.mode), status, 3,
    )  # fmt: skip


def sys_status(firmware: Any, *, plant_live: bool, bad_frames: int) -> Any:
    """SYS_STATUS; ``plant_live``: a HIL_SENSOR arrived lately, ``bad_frames``: the links' count of them."""
    fw, c = firmware, firmware.commander
    present = sum(SENSOR_BITS.values()) | CONTROL_BITS | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_PREARM_CHECK
    health = S.MAV_SYS_STATUS_GEOFENCE  # no fence, so never breached (MAVProxy reads this bit)
    state = fw.last_state
    if state is not None and plant_live:
        t_us = int(state.t_s * 1e6)
        for name, bit in SENSOR_BITS.items():
            seen = fw.sensor_us.get(name, -1)
            stale = SENSOR_STALE_S * (4 if name == "gps" else 1)
            if seen >= 0 and t_us - seen <= stale * 1e6:
                health |= bit
        est_ok = fw.estimator.initialised and all(
            math.isfinite(x) for x in (*state.pos_enu_m, *state.euler_rad)
        )
        if est_ok:
            health |= S.MAV_SYS_STATUS_AHRS
        health |= CONTROL_BITS
        if health & present == present & ~S.MAV_SYS_STATUS_PREARM_CHECK:
            health |= S.MAV_SYS_STATUS_PREARM_CHECK
    if c.battery is not None:
        present |= S.MAV_SYS_STATUS_SENSOR_BATTERY
        if c.battery.remaining > 0.1:
            health |= S.MAV_SYS_STATUS_SENSOR_BATTERY
    enabled = sum(SENSOR_BITS.values()) | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_PREARM_CHECK
    enabled |= present & S.MAV_SYS_STATUS_SENSOR_BATTERY
    if c.armed:
        enabled |= CONTROL_BITS
    voltage_mv, current_ca, remaining = battery_figures(c.battery)
    return mavlink.MAVLink_sys_status_message(
        present, enabled, health, 0, voltage_mv, current_ca, remaining, 0,
        bad_frames & 0xFFFF, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


def attitude(firmware: Any, *, time_boot_ms: int | None = None) -> Any:
    state = firmware.last_state
    roll, pitch, yaw = frames.euler_enu_flu_to_ned_frd(euler_rad(state))
    rates = _ZERO if state is None else frames.flu_to_frd(state.rates_flu_rad_s)
    return mavlink.MAVLink_attitude_message(_time_boot_ms(state, time_boot_ms), roll, pitch, yaw, *rates)


def local_position_ned(firmware: Any, *, time_boot_ms: int | None = None) -> Any:
    state = firmware.last_state
    return mavlink.MAVLink_local_position_ned_message(
        _time_boot_ms(state, time_boot_ms),
        *frames.enu_to_ned(_pos_enu_m(state)),
        *frames.enu_to_ned(_vel_enu_mps(state)),
    )


def global_position_int(firmware: Any, *, home: frames.GeoPoint, time_boot_ms: int | None = None) -> Any:
    state, c = firmware.last_state, firmware.commander
    pos = _pos_enu_m(state)
    geo = frames.enu_to_geodetic(home, pos)
    v_ned = frames.enu_to_ned(_vel_enu_mps(state))
    return mavlink.MAVLink_global_position_int_message(
        _time_boot_ms(state, time_boot_ms), round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7),
        round(geo.alt_m * 1000),
        round((pos[2] - c.home_enu_m[2]) * 1000), *(_clamp16(x * 100) for x in v_ned),
        heading_cdeg(state),
    )  # fmt: skip


def home_position(firmware: Any, *, home: frames.GeoPoint, time_boot_ms: int | None = None) -> Any:
    state, c = firmware.last_state, firmware.commander
    geo = frames.enu_to_geodetic(home, c.home_enu_m)
    return mavlink.MAVLink_home_position_message(
        round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), round(geo.alt_m * 1000),
        *frames.enu_to_ned(c.home_enu_m), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
        int(_time_boot_ms(state, time_boot_ms)) * 1000,
    )  # fmt: skip


def extended_sys_state(firmware: Any) -> Any:
    return mavlink.MAVLink_extended_sys_state_message(
        mavlink.MAV_VTOL_STATE_MC, int(firmware.commander.landed_state)
    )


def vfr_hud(firmware: Any, *, home: frames.GeoPoint) -> Any:
    fw, c = firmware, firmware.commander
    state = fw.last_state
    pos, vel = _pos_enu_m(state), _vel_enu_mps(state)
    cmd = fw.last_command
    thrust_max = fw.setup.vehicle.motor.thrust_max_n * fw.n_motors
    throttle = 0 if cmd is None or not c.armed else round(100 * min(max(cmd.u1_n / thrust_max, 0.0), 1.0))
    speed = math.hypot(vel[0], vel[1])
    alt = home.alt_m + pos[2]
    return mavlink.MAVLink_vfr_hud_message(speed, speed, heading_cdeg(state) // 100, throttle, alt, vel[2])


def battery_figures(battery: Any) -> tuple[int, int, int]:
    """(voltage mV, current cA, remaining %), MAVLink's "unknown" values without a battery model."""
    b = battery
    if b is None:
        return 65535, -1, -1
    return (
        min(round(b.voltage_v * 1000), 65534),
        min(round(b.current_a * 100), 32767),
        round(100 * b.remaining),
    )


def battery_status(firmware: Any) -> Any:
    """BATTERY_STATUS, or None without a battery model."""
    b, s = firmware.commander.battery, firmware.commander.settings
    if b is None:
        return None
    cells = max(1, min(s.battery_cells, 10))
    cell_mv = min(round(b.voltage_v * 1000 / cells), 65534)
    voltages = [cell_mv] * cells + [65535] * (10 - cells)
    _, current_ca, remaining = battery_figures(b)
    time_left = 0
    if b.current_a > 0.1:
        time_left = round((s.battery_capacity_mah - b.used_mah) / (b.current_a * 1000 / 3.6))
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, voltages, current_ca,
        round(b.used_mah), round(b.energy_j / 100), remaining, max(time_left, 0),
        _charge_state(b.remaining),
        [0, 0, 0, 0], 0, 0,
    )  # fmt: skip


def mission_current(firmware: Any) -> Any:
    c = firmware.commander
    total = len(c.mission)
    if not total:
        state_code = mavlink.MISSION_STATE_NO_MISSION
    elif c.mission_finished:
        state_code = mavlink.MISSION_STATE_COMPLETE
    elif c.mode == cmdr.MODE_MISSION and c.armed:
        state_code = mavlink.MISSION_STATE_ACTIVE
    else:
        state_code = mavlink.MISSION_STATE_NOT_STARTED
    mode_flag = 1 if c.mode == cmdr.MODE_MISSION else 2
    return mavlink.MAVLink_mission_current_message(c.mission_current, total, state_code, mode_flag)


def autopilot_version(*, system_id: int) -> Any:
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
        0x5155_4156_0000_0000 | system_id, [0] * 18,
    )  # fmt: skip


def _charge_state(remaining: float) -> int:
    return mavlink.MAV_BATTERY_CHARGE_STATE_OK if remaining > 0.15 else mavlink.MAV_BATTERY_CHARGE_STATE_LOW


def _clamp16(x: float) -> int:
    return max(-32768, min(32767, round(x)))
