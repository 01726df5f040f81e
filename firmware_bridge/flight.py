"""The flight software's per-tick logic, shared by `quav controller` and the in-process loopback run.

`FlightSoftware` takes the simulator's decoded MAVLink messages and returns bytes to send back: on each
HIL_SENSOR it updates the state estimate (or takes the truth that came with the tick), samples the
reference, runs the controller and the allocation, and answers with exactly one HIL_ACTUATOR_CONTROLS
carrying that HIL_SENSOR's ``time_usec`` (docs/design.md §5). No sockets, clocks or files: the process shell
(`firmware_bridge.controller`) and the loopback harness (`firmware_bridge.lockstep.loopback`) do the I/O,
which is
why a SITL run and an in-process run of the same scenario and seed are the same flight, bit for bit.

The frame (issue 18, `firmware_bridge.estimation.frame`): the firmware's local origin is the first valid
HIL_GPS fix, or the first HIL_STATE_QUATERNION when no HIL_GPS comes, as PX4's; a run does not start before
it has one (motors off, ``ticks_awaiting_origin``). The scenario's references are anchored at the
scenario's home (``home``: exactly our plant's frame, not one float converted) or at the start point
(``anchor="start"``, or ``reference.anchor`` in the scenario), and a first fix more than 10 km from the home
stops the take-off with a message naming both points.

Sensors (`firmware_bridge.estimation.synthetic`): what HIL_SENSOR's ``fields_updated`` lacks (mag, baro)
and, while no HIL_GPS has come, the GPS are synthesised from the simulator's HIL_STATE_QUATERNION as PX4's
sensor_*_sim modules do, seeded; the firmware logs once where each quantity comes from. Body rates come
from the HIL_SENSOR gyro, never from HIL_STATE_QUATERNION (ODOMETRY's float rates, which our firmware
requests in truth mode, are used as they come). The controller's gains come from the airframe
(`firmware_bridge.control.airframe`).

Starts and restarts (docs/design.md §5): a HIL_SENSOR with the reset bit starts a new run (estimator,
controller and reference restart; the scenario arms and flies if it autostarts). A first HIL_SENSOR
without it means this controller joined a run in progress: it initialises from the sensors and, if the
vehicle is airborne, takes over in AUTO.LOITER at the current position, armed; on the ground it waits
disarmed.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.commander import MODE_LOITER, MODE_MISSION, Commander, Hold
from firmware_bridge.control import make_controller
from firmware_bridge.control.airframe import gains_for_airframe
from firmware_bridge.control.allocation import Allocator
from firmware_bridge.control.protocol import ControlCommand, ReferencePoint, VehicleState
from firmware_bridge.estimation import gps_input_from_message, imu_input_from_message, make_estimator
from firmware_bridge.estimation.frame import LocalFrame
from firmware_bridge.estimation.synthetic import GroundTruth, SensorSynthesiser
from firmware_bridge.settings import FlightSettings
from firmware_bridge.trajectories import Trajectory, from_params, shifted
from quav_sitl.contracts import frames, schema
from quav_sitl.contracts.params import Setup
from quav_sitl.lockstep import codec

__all__ = ["MODE_LOITER", "MODE_MISSION", "FlightSoftware", "Hold"]

AIRBORNE_HEIGHT_M = 0.3  # above this (or moving faster than AIRBORNE_SPEED_MPS) a joining controller holds
AIRBORNE_SPEED_MPS = 0.5
# A controller that joins in flight first holds a known thrust this long (about four motor time
# constants) and measures the vehicle's mass from the specific force it produces: its mass estimate
# must not start from the configured take-off mass after a payload change (a vehicle that dropped
# from 3.5 to 0.9 kg was lost within 2 s when it did).
JOIN_HOLD_S = 0.1
JOIN_MEASURE_S = 0.04  # the hold's last part, once the rotors have settled, is what is averaged


log = logging.getLogger("quav.controller.firmware")

_FIELDS_SENSED = codec.FIELDS_ACCEL | codec.FIELDS_GYRO | codec.FIELDS_MAG | codec.FIELDS_BARO
_TICK_MESSAGES = frozenset(
    {codec.MSG_HIL_SENSOR, codec.MSG_HIL_GPS, codec.MSG_ODOMETRY, codec.MSG_HIL_STATE_QUATERNION}
)


class FlightSoftware:
    """One vehicle's firmware: estimator or truth, reference, controller, allocation, arming."""

    def __init__(
        self,
        setup: Setup,
        *,
        controller: str = "smc",
        state_source: str = "estimate",
        vehicle_id: int = 1,
        telemetry: bool = True,
        settings: FlightSettings | None = None,
        home: frames.GeoPoint = frames.ZURICH,
        anchor: str | None = None,
        trajectory: Trajectory | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        """``home``: the scenario's geodetic home (our plant's, for that instance). ``anchor``: where the
        scenario's references are, ``"home"`` or ``"start"`` (None: the scenario's ``reference.anchor``
        if it has one, else ``"home"``). ``trajectory``: flown instead of the scenario's ``[reference]``
        (scenario coordinates). ``rng``: the synthesised sensors' noise (None: from the scenario's seed)."""
        if state_source not in ("estimate", "truth"):
            raise ValueError(f"state_source must be 'estimate' or 'truth', got {state_source!r}")
        sc = setup.scenario
        self.setup = setup
        self.vehicle_id = vehicle_id
        self.state_source = state_source
        self.control_hz = sc.rates.control_hz
        self.dt_s = 1.0 / self.control_hz
        # 0: nobody takes telemetry, so none is built (it costs ~35 µs a sample)
        self.telemetry_every = self.control_hz // sc.rates.telemetry_hz if telemetry else 0
        self.gains = gains_for_airframe(setup.gains, setup.vehicle, mode=sc.mode, control_hz=self.control_hz)
        self.controller = make_controller(
            controller, gains=self.gains, vehicle=setup.vehicle, rate_hz=self.control_hz, mode=sc.mode
        )
        self.allocator = Allocator(setup.vehicle)
        self.n_motors = len(setup.vehicle.rotors)
        self.mav = codec.endpoint("controller", system_id=vehicle_id)
        self.scenario_home = home  # where the scenario's references are anchored ("home")
        anchor = anchor if anchor is not None else getattr(sc.reference, "anchor", None) or "home"
        p0 = sc.initial.pos_enu_m
        self.frame = LocalFrame(home, anchor=anchor, initial_enu_m=(p0[0], p0[1], p0[2]))
        self.home = home  # the geodetic point local ENU positions are about (the frame's datum)
        self.estimator = make_estimator(state_source, home=home)
        self._trajectory = trajectory
        if rng is None:
            rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(18,)))
        self.synthesiser = SensorSynthesiser(rng)
        self.sources: dict[str, str] = {}  # where each quantity comes from (logged once per change)
        self._source_key: Any = None
        self._truth: GroundTruth | None = None  # the last HIL_STATE_QUATERNION (for synthesised sensors)
        self._real_gps = False  # a HIL_GPS came on this connection: no GPS is synthesised
        self._truth_off_sent = False
        self._run_pending = False  # a new run waits for the frame's origin
        self._odometry_start: tuple[float, float, float] | None = None
        self.counters: Counter[str] = Counter()
        self.run_id = 0
        self.settings = settings if settings is not None else FlightSettings()
        vehicle = setup.vehicle
        self.commander = Commander(
            self.settings,
            motor=vehicle.motor if sc.mode == "realistic" else None,
            hover_thrust_n=vehicle.mass_kg * vehicle.gravity_mps2,
        )
        self._idle = False
        self._join_pending = False  # joined a run in flight; deciding once the estimator is initialised
        self._join_hold: list[tuple[float, float]] = []  # (thrust held N, specific force m/s²) per tick
        self.join_mass_kg: float | None = None  # what the hold measured, if anything
        self.sensor_us = {"accel": -1, "gyro": -1, "mag": -1, "baro": -1, "gps": -1}  # last update, sim µs
        self.started = False  # seen the first HIL_SENSOR of this connection's run
        self.tick = 0
        self.last_command: ControlCommand | None = None
        self.last_controls: tuple[float, ...] = (0.0,) * self.n_motors
        self.last_state: VehicleState | None = None
        self.last_reference: ReferencePoint | None = None
        self.last_allocation: Any = None
        self.telemetry: list[schema.Telemetry] = []  # produced, not yet taken by the shell
        self._tick_messages: list[Any] = []  # GPS and truth of the tick whose HIL_SENSOR is to come
        self._have_odometry = False
        self._run_announced = False
        self._truth_after_sensor = False
        self._deferred_sensor: Any = None
        self._last_sensor_us = -1  # wire time
        # docs/design.md §5: the wire time of the flight's t = 0 (RUN_T0; 0 for a simulator without it),
        # and whether the plant holds the vehicle (HOLD .. RUN_T0: held ticks are answered, not flown)
        self.t0_us = 0
        self.plant_holding = False

    # ------------------------------------------------------------------ flight state (the commander's)

    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def mode(self) -> str:
        return self.commander.mode

    @property
    def reference(self) -> Any:
        return self.commander.reference

    # ------------------------------------------------------------------ link

    def hello(self) -> bytes:
        """What the controller sends on connecting: HEARTBEAT and the message intervals it wants.

        With truth it asks for ODOMETRY (float truth) every tick and, once ODOMETRY comes, stops
        HIL_STATE_QUATERNION (coarse); a simulator that has no ODOMETRY keeps sending #115, which is
        then used. With the estimator it needs no truth at all.
        """
        out = codec.encode_heartbeat(self.mav)
        if self.state_source == "truth":
            return out + codec.encode_message_interval(self.mav, codec.MSG_ODOMETRY, self.tick_us)
        # the estimator needs no truth, unless the simulator lacks GPS, mag or baro and they are to be
        # synthesised from it: HIL_STATE_QUATERNION is turned off once a tick showed all of them (_on_sensor)
        return out

    @property
    def tick_us(self) -> int:
        return 1_000_000 // self.control_hz

    def on_connect(self) -> bytes:
        """A new connection: the plant will (re)send the pending tick; start from it afresh."""
        self.started = False
        self._have_odometry = False
        self._run_announced = False
        self._truth_after_sensor = False
        self._deferred_sensor = None
        self.plant_holding = False
        self._tick_messages.clear()  # a half tick from the last connection is not this one's
        self._truth = None
        self._real_gps = False
        self._truth_off_sent = False
        self._source_key = None
        return self.hello()

    def handle(self, msg: Any) -> bytes:
        """One message from the simulator; the bytes to send back (an actuator message, or nothing)."""
        msg_id = msg.get_msgId()
        if self.plant_holding and msg_id in _TICK_MESSAGES:
            return self._on_held(msg)
        if msg_id == codec.MSG_HIL_SENSOR:
            if self._truth_after_sensor:
                self._deferred_sensor = msg  # answered when this tick's truth comes
                return b""
            return self._on_sensor(msg)
        if msg_id in (codec.MSG_HIL_GPS, codec.MSG_ODOMETRY, codec.MSG_HIL_STATE_QUATERNION):
            self._tick_messages.append(msg)  # used when the tick's HIL_SENSOR (its last message) comes
            out = b""
            if msg_id == codec.MSG_ODOMETRY and not self._have_odometry:
                self._have_odometry = True
                out = codec.encode_message_interval(self.mav, codec.MSG_HIL_STATE_QUATERNION, -1)
            if msg_id != codec.MSG_HIL_GPS and self.state_source == "truth":
                out += self._truth_order(msg)
            return out
        elif msg_id == mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT:
            self._on_named_value(msg)
        elif msg_id != mavlink.MAVLINK_MSG_ID_COMMAND_ACK:
            self.counters["ignored_messages"] += 1
        return b""

    def _on_named_value(self, msg: Any) -> None:
        if msg.name == codec.RUN_ID_NAME:
            self.run_id = msg.value
            self._run_announced = True
        elif msg.name == codec.HOLD_NAME:
            self.plant_holding = True
            self._tick_messages.clear()
        elif msg.name == codec.RUN_T0_NAME:
            self.plant_holding = False
            self.t0_us = codec.decode_run_t0(msg)
        else:
            self.counters["ignored_messages"] += 1

    def _on_held(self, msg: Any) -> bytes:
        """A held tick (the plant holds the vehicle until the first answer): answered at once, motors
        off, and nothing of it reaches the estimator, so the flight does not depend on the hold's length."""
        self.counters["held_ticks_seen"] += msg.get_msgId() == codec.MSG_HIL_SENSOR
        if msg.get_msgId() != codec.MSG_HIL_SENSOR:
            return b""
        return codec.encode_actuators(self.mav, msg.time_usec, (0.0,) * self.n_motors, armed=False)

    # ------------------------------------------------------------------ the tick

    def _on_sensor(self, msg: Any) -> bytes:
        imu = imu_input_from_message(msg)
        wire_us = imu.time_usec
        self._last_sensor_us = wire_us
        if self.t0_us:
            imu = imu._replace(time_usec=wire_us - self.t0_us)  # the flight's time from here on
        t_us = imu.time_usec
        fields = msg.fields_updated
        reset = bool(fields & codec.FIELDS_RESET)
        frame = self.frame
        if reset or (not self.started and not self._run_announced):
            # a new run; also a simulator without our run protocol: its first tick. The origin is this
            # run's first fix (or ground truth): the vehicle may have been put anywhere.
            frame.reset()
            self._run_pending = True
            self.started = True
        gps_now = False
        for earlier in self._tick_messages:  # this tick's fix and truth: the origin, the ground truth
            kind = earlier.get_msgId()
            if kind == codec.MSG_HIL_GPS:
                gps_now = self._real_gps = True
                if not frame.ready:
                    frame.offer_gps(earlier.fix_type, earlier.lat, earlier.lon, earlier.alt)
            elif kind == codec.MSG_HIL_STATE_QUATERNION:
                self._truth = GroundTruth(earlier)
                if not frame.ready:
                    frame.offer_state(earlier.lat, earlier.lon, earlier.alt)
        if not frame.ready and self._run_pending:
            self._tick_messages.clear()
            return self._await_origin(wire_us)
        if frame.ready and frame.datum != self.home:
            self._set_datum(frame.datum)
        if self._run_pending:
            self._run_pending = False
            self._start_run()
        joining = not self.started  # first tick of a connection to a run in progress
        if (fields & _FIELDS_SENSED) != _FIELDS_SENSED:  # what the simulator does not send, from its truth
            imu = self.synthesiser.fill(imu, self._truth)
            fields = imu.fields_updated
        truth = self._truth
        synthetic_gps = None if self._real_gps or truth is None else self.synthesiser.gps(t_us, truth)
        seen = self.sensor_us
        if fields & codec.FIELDS_ACCEL:
            seen["accel"] = t_us
        if fields & codec.FIELDS_GYRO:
            seen["gyro"] = t_us
        if fields & codec.FIELDS_MAG:
            seen["mag"] = t_us
        if fields & codec.FIELDS_BARO:
            seen["baro"] = t_us
        t_s = t_us / 1e6
        sent = msg.fields_updated & _FIELDS_SENSED
        key = (sent, self._real_gps, self._have_odometry, self._truth is not None)
        if key != self._source_key:
            self._source_key = key
            self._note_sources(sent)
        out = b""
        if (
            not self._truth_off_sent and self.state_source == "estimate" and gps_now
            and sent == _FIELDS_SENSED
        ):  # fmt: skip
            self._truth_off_sent = True  # the simulator sends every sensor: the estimator needs no truth
            out = codec.encode_message_interval(self.mav, codec.MSG_HIL_STATE_QUATERNION, -1)
        self.estimator.update_imu(imu, self.dt_s)  # the Estimator protocol's order: IMU, then the tick's GPS
        for earlier in self._tick_messages:
            self._apply(earlier)
        self._tick_messages.clear()
        if synthetic_gps is not None:
            self.estimator.update_gps(synthetic_gps)
            seen["gps"] = t_us
        est = self.estimator.estimate()
        if joining:
            self.started = True
            self._join_pending = True
        if self._join_pending:
            if not self.estimator.initialised or self._holding(imu):
                return out + self._await_estimator(imu, wire_us)
            self._join_pending = False
            self._join_in_flight(est)
        cmdr = self.commander
        last = self.last_command
        u1, m_hat = (0.0, math.nan) if last is None else (last.u1_n, last.mass_hat_kg)
        cmdr.step(t_s, est.pos_enu_m, est.vel_enu_mps, est.euler_rad[2], u1_n=u1, mass_hat_kg=m_hat)
        armed = cmdr.armed
        state = VehicleState(
            t_s, est.pos_enu_m, est.vel_enu_mps, est.euler_rad, est.euler_rate_rad_s, est.omega_body_rad_s,
            armed=armed, on_ground=cmdr.landed or not armed,
        )  # fmt: skip
        ref = cmdr.reference.sample(t_s)
        cmdr.last_reference = ref
        if cmdr.idle:  # armed on the ground, nothing to climb to: motors idle, the controller rests
            if not self._idle:
                self.controller.reset()
                self._idle = True
            cmd = ControlCommand(cmdr.idle_thrust_n(), (0.0, 0.0, 0.0))
        else:
            self._idle = False
            cmd = self.controller.update(state, ref)
        allocation = self.allocator.allocate(cmd.u1_n, cmd.torque_flu_nm)
        controls = allocation.controls if armed else (0.0,) * self.n_motors
        cmdr.after_tick(controls, self.dt_s)
        self.last_command, self.last_controls, self.last_state = cmd, controls, state
        self.last_reference, self.last_allocation = ref, allocation
        if self.telemetry_every and self.tick % self.telemetry_every == 0:
            self.telemetry.append(self._telemetry(t_us, state, ref, cmd, controls))
        self.tick += 1
        return out + codec.encode_actuators(self.mav, wire_us, controls, armed=self.armed)

    def _airborne_by_baro(self, imu: Any) -> bool:
        return bool(imu.pressure_alt - self.home.alt_m > AIRBORNE_HEIGHT_M)

    def _holding(self, imu: Any) -> bool:
        """Whether a joining controller is still in its thrust hold (airborne, shorter than JOIN_HOLD_S)."""
        return self._airborne_by_baro(imu) and len(self._join_hold) < round(JOIN_HOLD_S / self.dt_s)

    def _await_estimator(self, imu: Any, wire_us: int) -> bytes:
        """Joining a run in flight, before the estimator has its first GPS fix (at most one GPS period)
        and for at least JOIN_HOLD_S: if the barometer says airborne, hold the nominal hover thrust level
        and record the specific force it produces (`_measured_mass_kg`); on the ground, motors off."""
        airborne = self._airborne_by_baro(imu)
        controls = (0.0,) * self.n_motors
        if airborne:
            allocation = self.allocator.allocate(self.commander.hover_thrust_n, (0.0, 0.0, 0.0))
            controls = allocation.controls
            self._join_hold.append((allocation.wrench[0], -imu.zacc))  # FRD: thrust is along -z
        self.counters["ticks_awaiting_estimator"] += 1
        self.tick += 1
        return codec.encode_actuators(self.mav, wire_us, controls, armed=airborne)

    def _truth_order(self, msg: Any) -> bytes:
        """Our plant sends a tick's truth before its HIL_SENSOR. A simulator that sends it after (as
        PX4-convention simulators may) is detected by a truth message for the tick just answered; from
        then on each HIL_SENSOR waits for its tick's truth, so that the controller never flies on a
        tick-old state."""
        deferred = self._deferred_sensor
        if deferred is not None and msg.time_usec == deferred.time_usec:
            self._deferred_sensor = None
            return self._on_sensor(deferred)
        if (
            not self._truth_after_sensor
            and self.last_state is not None
            and msg.time_usec == self._last_sensor_us
        ):
            self._truth_after_sensor = True
            self.counters["truth_after_sensor"] += 1
        return b""

    def _apply(self, msg: Any) -> None:
        msg_id = msg.get_msgId()
        if msg_id == codec.MSG_HIL_GPS:
            gps = gps_input_from_message(msg)
            if self.t0_us:
                gps = gps._replace(time_usec=gps.time_usec - self.t0_us)
            self.estimator.update_gps(gps)
            if msg.fix_type >= 3:
                self.sensor_us["gps"] = gps.time_usec
            return
        if self.state_source != "truth":
            return
        if msg_id == codec.MSG_ODOMETRY:
            # ODOMETRY is local NED about the simulator's own home: ours is the scenario's home. Anchored at
            # the start, it is taken relative to where the first ODOMETRY put the vehicle (the start point).
            truth = codec.decode_odometry(msg)
            pos = truth.pos_enu_m
            if self.frame.anchor == "start" or self.frame.refusal is not None:
                if self._odometry_start is None:
                    self._odometry_start = pos
                o = self._odometry_start
                pos = (pos[0] - o[0], pos[1] - o[1], pos[2] - o[2])
            self.estimator.update_truth(pos, truth.vel_enu_mps, truth.q_wxyz, truth.omega_body_rad_s)
        elif not self._have_odometry:  # HIL_STATE_QUATERNION: only while no ODOMETRY comes
            truth = codec.decode_state_quaternion(msg, self.home)
            # never its rates (a simulator may send them in FLU): the HIL_SENSOR gyro's
            self.estimator.update_truth(truth.pos_enu_m, truth.vel_enu_mps, truth.q_wxyz, None)

    def _set_datum(self, datum: frames.GeoPoint) -> None:
        """Local positions from now on are about ``datum`` (the frame's origin, for references anchored at
        the start point or a refused origin; the scenario's home otherwise, which needs no call)."""
        self.home = datum
        self.estimator.reset(home=datum)
        self._odometry_start = None

    def _await_origin(self, wire_us: int) -> bytes:
        """A run's first ticks before any fix or ground truth: motors off, disarmed, nothing flown."""
        if not self.counters["ticks_awaiting_origin"]:
            log.info("waiting for the first GPS fix or HIL_STATE_QUATERNION to set the local origin")
        self.counters["ticks_awaiting_origin"] += 1
        return codec.encode_actuators(self.mav, wire_us, (0.0,) * self.n_motors, armed=False)

    def _note_sources(self, sent: int) -> None:
        """Log once where each quantity comes from (again only when that changes). ``sent``: the
        HIL_SENSOR groups the simulator itself filled in."""
        truth_mode = self.state_source == "truth"
        truth_msg = "ODOMETRY" if self._have_odometry else "HIL_STATE_QUATERNION"
        have_truth = self._truth is not None
        nowhere = "nowhere (no HIL_STATE_QUATERNION to synthesise it from)"

        def source(group: int, module: str) -> str:
            if (sent & group) == group:
                return "HIL_SENSOR"
            return f"synthesised from HIL_STATE_QUATERNION (as PX4's {module})" if have_truth else nowhere

        synthesised_gps = "synthesised from HIL_STATE_QUATERNION (as PX4's sensor_gps_sim)"
        gps = "HIL_GPS" if self._real_gps else synthesised_gps if have_truth else nowhere
        quantities = {
            "position and velocity": truth_msg if truth_mode else "the estimator on the GPS and the IMU",
            "attitude": truth_msg if truth_mode else "the estimator on the IMU and the magnetometer",
            "body rates": "ODOMETRY" if truth_mode and self._have_odometry else "the HIL_SENSOR gyro",
            "GPS": gps,
            "magnetometer": source(codec.FIELDS_MAG, "sensor_mag_sim"),
            "barometer": source(codec.FIELDS_BARO, "sensor_baro_sim"),
        }
        declination = getattr(getattr(self.estimator, "attitude", None), "declination_rad", None)
        if declination is not None:
            d = self.home
            quantities["declination"] = (
                f"the world magnetic model at {d.lat_deg:.5f}, {d.lon_deg:.5f}: "
                f"{math.degrees(declination):.2f}°"
            )
        for name, where in quantities.items():
            if self.sources.get(name) != where:
                self.sources[name] = where
                log.info("%s from %s", name, where)

    def _start_run(self) -> None:
        sc = self.setup.scenario
        frame = self.frame
        self.estimator.reset(home=self.home)
        self.synthesiser.reset()
        self.controller.reset()
        self.tick = 0
        self.started = True
        self.counters["runs"] += 1
        self._join_pending = False
        self._join_hold.clear()
        self._odometry_start = None
        log.info("%s", frame.summary())
        p = sc.initial.pos_enu_m
        offset = frame.reference_offset_enu_m
        trajectory = self._trajectory if self._trajectory is not None else from_params(sc.reference)
        initial = (p[0] + offset[0], p[1] + offset[1], p[2] + offset[2])
        autostart = sc.autostart
        if frame.refusal is not None:  # never a fly-away: on the ground, disarmed, where the vehicle is
            log.error("%s", frame.refusal)
            self.counters["takeoff_refused"] += 1
            autostart, initial = False, frame.origin_enu_m()
        self.commander.start_run(
            autostart=autostart, trajectory=shifted(trajectory, offset), initial_enu_m=initial,
            yaw_rad=sc.initial.euler_rad[2],
        )  # fmt: skip

    def _measured_mass_kg(self) -> float | None:
        """The mass the thrust hold shows: thrust / specific force over the hold's last JOIN_MEASURE_S
        (Newton along the thrust axis, drag neglected); None without a settled hold."""
        n = max(1, round(JOIN_MEASURE_S / self.dt_s))
        # each tick's IMU answers the thrust commanded one tick earlier: pair force k with thrust k-1
        pairs = [(self._join_hold[k - 1][0], self._join_hold[k][1]) for k in range(1, len(self._join_hold))]
        if len(pairs) < n + 1:
            return None
        thrust = sum(t for t, _ in pairs[-n:]) / n
        force = sum(f for _, f in pairs[-n:]) / n
        if not (math.isfinite(thrust) and math.isfinite(force)) or force < 1.0:  # falling, not held
            return None
        return thrust / force

    def _join_in_flight(self, est: Any) -> None:
        """docs/design.md §5: a controller started mid-run holds where the vehicle is if it is airborne, with
        its mass estimate (the SMC's m̂) from the thrust hold rather than the configured take-off mass."""
        self.controller.reset()
        self.join_mass_kg = self._measured_mass_kg()
        self._join_hold.clear()
        set_mass = getattr(self.controller, "set_mass_estimate", None)
        if self.join_mass_kg is not None and set_mass is not None:
            set_mass(self.join_mass_kg)
        self.counters["joined_in_flight"] += 1
        v = est.vel_enu_mps
        airborne = est.pos_enu_m[2] > AIRBORNE_HEIGHT_M or math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2) > (
            AIRBORNE_SPEED_MPS
        )
        self.commander.join(est.pos_enu_m, est.euler_rad[2], airborne=airborne)

    def _telemetry(
        self,
        t_us: int,
        state: VehicleState,
        ref: ReferencePoint,
        cmd: ControlCommand,
        controls: tuple[float, ...],
    ) -> schema.Telemetry:
        p, r = state.pos_enu_m, ref.pos_enu_m
        e = (p[0] - r[0], p[1] - r[1], p[2] - r[2])
        mass = cmd.mass_hat_kg if math.isfinite(cmd.mass_hat_kg) else None
        d_hat = cmd.d_hat_f_n if all(math.isfinite(x) for x in cmd.d_hat_f_n) else None
        return schema.Telemetry(
            vehicle=self.vehicle_id, run_id=self.run_id, seq=self.tick, t_s=t_us / 1e6, t_us=t_us,
            pos_enu_m=p, vel_enu_mps=state.vel_enu_mps, ref_enu_m=r, err_enu_m=e,
            err_norm_m=math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2), euler_rad=state.euler_rad,
            euler_cmd_rad=cmd.euler_cmd_rad, u1_n=cmd.u1_n, u2_nm=cmd.u2_nm, mass_hat_kg=mass,
            d_hat_f_n=d_hat, sigma1=cmd.sigma1, sigma2=cmd.sigma2, motor_cmd=controls, armed=self.armed,
            mode=self.mode, state_source=self.state_source,
        )  # fmt: skip

    def take_telemetry(self) -> list[schema.Telemetry]:
        out, self.telemetry = self.telemetry, []
        return out
