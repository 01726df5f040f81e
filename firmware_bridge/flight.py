"""The flight software's per-tick logic, shared by `quav controller` and the in-process loopback run.

`FlightSoftware` takes the simulator's decoded MAVLink messages and returns bytes to send back: on each
HIL_SENSOR it updates the state estimate (or takes the truth that came with the tick), samples the
reference, runs the controller and the allocation, and answers with exactly one HIL_ACTUATOR_CONTROLS
carrying that HIL_SENSOR's ``time_usec`` (docs/design.md §5). No sockets, clocks or files: the process shell
(`firmware_bridge.controller`) and the loopback harness (`firmware_bridge.lockstep.loopback`) do the I/O,
which is why a SITL run and an in-process run of the same scenario and seed are the same flight, bit for
bit.

`FlightSoftware` is the tick's conductor: it handles the link (RUN_ID, HOLD .. RUN_T0 and held ticks, the
order of a tick's messages, truth after HIL_SENSOR), starts runs, and calls on one module per job:
`flight_sources` (the origin, the ground truth, synthesised sensors, the source log, the run's anchored
start), `flight_join` (joining a run in flight), `flight_control` (commander, controller, allocation) and
`flight_telemetry` (the telemetry sample). None of them imports this module.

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
from collections import Counter
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.commander import MODE_LOITER, MODE_MISSION, Commander, Hold
from firmware_bridge.control import make_controller
from firmware_bridge.control.airframe import gains_for_airframe
from firmware_bridge.control.allocation import Allocator
from firmware_bridge.control.protocol import ControlCommand, ReferencePoint, VehicleState
from firmware_bridge.estimation import imu_input_from_message, make_estimator
from firmware_bridge.estimation.frame import LocalFrame
from firmware_bridge.estimation.synthetic import SensorSynthesiser
from firmware_bridge.flight_control import ControlStep
from firmware_bridge.flight_join import JoinInFlight
from firmware_bridge.flight_sources import SensorSources, anchored_start
from firmware_bridge.flight_telemetry import telemetry_sample
from firmware_bridge.settings import FlightSettings
from firmware_bridge.trajectories import Trajectory
from quav_sitl.contracts import frames, schema
from quav_sitl.contracts.params import Setup
from quav_sitl.lockstep import codec, tick_profile

__all__ = ["MODE_LOITER", "MODE_MISSION", "FlightSoftware", "Hold"]

log = logging.getLogger("quav.controller.firmware")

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
        profile: tick_profile.TickProfile | Any = tick_profile.OFF,
    ) -> None:
        """``home``: the scenario's geodetic home (our plant's, for that instance). ``anchor``: where the
        scenario's references are, ``"home"`` or ``"start"`` (None: the scenario's ``reference.anchor``
        if it has one, else ``"home"``). ``trajectory``: flown instead of the scenario's ``[reference]``
        (scenario coordinates). ``rng``: the synthesised sensors' noise (None: from the scenario's seed).
        ``profile``: where each tick's time goes (`quav_sitl.lockstep.tick_profile`; off by default)."""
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
        self._run_pending = False  # a new run waits for the frame's origin
        self.counters: Counter[str] = Counter()
        self.sensor_us = {"accel": -1, "gyro": -1, "mag": -1, "baro": -1, "gps": -1}  # last update, sim µs
        # the origin offers, ground truth, synthesised sensors, the source log (`flight_sources`)
        self._sensors = SensorSources(
            self.synthesiser, state_source=state_source, estimator=self.estimator, frame=self.frame,
            sensor_us=self.sensor_us, counters=self.counters,
        )  # fmt: skip
        self.sources = self._sensors.sources  # where each quantity comes from (logged once per change)
        self.run_id = 0
        self.settings = settings if settings is not None else FlightSettings()
        vehicle = setup.vehicle
        self.commander = Commander(
            self.settings,
            motor=vehicle.motor if sc.mode == "realistic" else None,
            hover_thrust_n=vehicle.mass_kg * vehicle.gravity_mps2,
        )
        self.profile = profile
        self._control = ControlStep(
            self.commander, self.controller, self.allocator, n_motors=self.n_motors, dt_s=self.dt_s,
            profile=profile,
        )  # the control step (`flight_control`)  # fmt: skip
        self._join_pending = False  # joined a run in flight; deciding once the estimator is initialised
        self._join = JoinInFlight(self.dt_s)  # its thrust hold (`flight_join`)
        self.join_mass_kg: float | None = None  # what the hold measured, if anything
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
        # synthesised from it: HIL_STATE_QUATERNION is turned off once a tick showed all of them
        # (`SensorSources.take`)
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
        self._sensors.on_connect()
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
            if not self.profile.ticks:
                self.profile.restart()  # the profile covers the flight, not the wait before it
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
        sensors = self._sensors
        gps_now = sensors.offer(self._tick_messages)  # this tick's fix and truth: the origin, the truth
        if not frame.ready and self._run_pending:  # a run's first ticks before any: nothing flown
            self._tick_messages.clear()
            sensors.await_origin()
            return codec.encode_actuators(self.mav, wire_us, (0.0,) * self.n_motors, armed=False)
        if frame.ready and frame.datum != self.home:
            self._set_datum(frame.datum)
        if self._run_pending:
            self._run_pending = False
            self._start_run()
        joining = not self.started  # first tick of a connection to a run in progress
        # what the simulator does not send, from its truth; the sources logged when they change
        imu, synthetic_gps, truth_off = sensors.take(imu, gps_now, self._have_odometry, self.home)
        self.profile.lap("decode")
        out = b""
        if truth_off:  # the simulator sends every sensor: the estimator needs no truth
            out = codec.encode_message_interval(self.mav, codec.MSG_HIL_STATE_QUATERNION, -1)
        self.estimator.update_imu(imu, self.dt_s)  # the Estimator protocol's order: IMU, then the tick's GPS
        for earlier in self._tick_messages:
            sensors.apply(earlier, self.t0_us, self._have_odometry, self.home)
        self._tick_messages.clear()
        if synthetic_gps is not None:
            self.estimator.update_gps(synthetic_gps)
            self.sensor_us["gps"] = t_us
        est = self.estimator.estimate()
        self.profile.lap("estimator")
        if joining:
            self.started = True
            self._join_pending = True
        if self._join_pending:  # joined a run in flight (`flight_join`)
            join = self._join
            if not self.estimator.initialised or join.holding(imu, self.home):
                hover_n = self.commander.hover_thrust_n
                controls, airborne = join.hold_tick(imu, self.home, self.allocator, hover_n, self.n_motors)
                self.counters["ticks_awaiting_estimator"] += 1
                self.tick += 1
                return out + codec.encode_actuators(self.mav, wire_us, controls, armed=airborne)
            self._join_pending = False
            self.join_mass_kg = join.take_over(est, self.controller, self.commander)
            self.counters["joined_in_flight"] += 1
        if self._join.settling:
            self._join.follow(est, self.commander)
        state, ref, cmd, allocation, controls = self._control.step(t_us / 1e6, est, self.last_command)
        self.last_command, self.last_controls, self.last_state = cmd, controls, state
        self.last_reference, self.last_allocation = ref, allocation
        if self.telemetry_every and self.tick % self.telemetry_every == 0:
            sample = telemetry_sample(
                self.vehicle_id, self.run_id, self.tick, t_us, state, ref, cmd, controls, self.armed,
                self.mode, self.state_source,
            )  # fmt: skip
            self.telemetry.append(sample)
            self.profile.lap("telemetry")
        self.tick += 1
        self.profile.tick()
        out += codec.encode_actuators(self.mav, wire_us, controls, armed=self.armed)
        self.profile.lap("encode")
        return out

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

    def _set_datum(self, datum: frames.GeoPoint) -> None:
        """Local positions from now on are about ``datum`` (the frame's origin, for references anchored at
        the start point or a refused origin; the scenario's home otherwise, which needs no call)."""
        self.home = datum
        self.estimator.reset(home=datum)
        self._sensors.odometry_start = None

    def _start_run(self) -> None:
        sc = self.setup.scenario
        self.estimator.reset(home=self.home)
        self.synthesiser.reset()
        self.controller.reset()
        self.tick = 0
        self.started = True
        self.counters["runs"] += 1
        self._join_pending = False
        self._join.reset()
        self._sensors.odometry_start = None
        autostart, trajectory, initial = anchored_start(self.frame, sc, self._trajectory, self.counters)
        self.commander.start_run(
            autostart=autostart, trajectory=trajectory, initial_enu_m=initial, yaw_rad=sc.initial.euler_rad[2]
        )

    def take_telemetry(self) -> list[schema.Telemetry]:
        out, self.telemetry = self.telemetry, []
        return out
