"""The plant's side of the lockstep simulator protocol, without sockets (docs/design.md §5).

`SimulatorCore` owns a `Plant` and speaks bytes: `greeting()` is what a newly connected controller
receives (RUN_ID, HOLD and the first held tick), `hold_tick()` the next held tick while no answer has
come, and `handle(msg)` takes one decoded controller message and returns the bytes to send back. The TCP
endpoint (`quav plant`) and the in-process loopback link both drive this one class, so a SITL run and an
in-process run of the same scenario and seed are the same flight, bit for bit.

Lockstep rules (docs/design.md §5):
- the hold: until a connection's first answer (and at the start of every run) the plant sends held
  ticks — sim time advances, the vehicle stays where it is, its sensors are sampled from a generator of
  their own (the flight's noise stream is untouched) — and integrates nothing. An answer to any held tick
  of this hold ends it: RUN_T0 names the wire time of the flight's next tick, which follows the last held
  one. The real PX4 firmware produces no actuator output until sim time has passed; a rule that let no
  time pass before the first answer deadlocked it;
- time: every ``time_usec`` is > 0 and increasing within a run; the wire time is the flight's time plus
  ``epoch_us`` (the flight's t = 0 is the first tick after the hold), so references, disturbances and the
  mass schedule count from there, and both sides agree on it through RUN_T0;
- an answer pairs with the pending tick by ``time_usec``; an answer to another time is dropped and counted;
- exactly one integration per answer; an invalid answer (non-finite or out-of-range controls) is counted
  and the last valid command is held for that tick — nothing invalid reaches the integrator;
- each run has a random 31-bit ``run_id``, announced at every (re)connection and every reset; a new
  run restarts sim time and sets HIL_SENSOR's reset bit on its first flown tick;
- a reconnecting controller finds the vehicle held until it answers; the pending tick's samples are kept,
  so the flight resumes with the same sensor readings and noise stream.
"""

from __future__ import annotations

import secrets
from collections import Counter
from dataclasses import replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from quav_sitl.contracts.frames import ZURICH, GeoPoint
from quav_sitl.contracts.params import Setup
from quav_sitl.lockstep import codec, tick_profile
from quav_sitl.physics import Plant, RotorCommand, rotor_command_from_controls
from quav_sitl.physics.plant import Truth
from quav_sitl.physics.sensors import GpsSample, ImuSample, SensorModel


def new_run_id() -> int:
    return secrets.randbits(31)


class SimulatorCore:
    """One vehicle's simulator endpoint state: plant, run, pending tick, message intervals, counters."""

    def __init__(
        self, setup: Setup, *, vehicle_id: int = 1, seed: int | None = None, home: GeoPoint = ZURICH
    ) -> None:
        self.setup = setup
        self.vehicle_id = vehicle_id
        self.plant = Plant(setup, seed=seed, home=home)
        self.mav = codec.endpoint("plant", system_id=vehicle_id)
        rates = setup.scenario.rates
        self.tick_us = 1_000_000 // rates.control_hz
        self.duration_s = setup.scenario.duration_s
        self.n_motors = len(setup.vehicle.rotors)
        self.wrench = self.plant.model.actuation == "wrench"
        self.every_tick: dict[int, int] = {}
        self.reset_intervals()
        self.counters: Counter[str] = Counter()
        self.profile: tick_profile.TickProfile | Any = tick_profile.OFF  # where a tick's time goes
        self.runs = 0
        self.run_id = 0
        self.answered = 0  # ticks integrated in this run
        self.epoch_us = 0  # wire time of the flight's t = 0 (fixed when the run's first hold ends)
        self.wire_us = 0  # the latest time_usec sent in this run
        self.holding = True
        self.hold_ticks = 0  # held ticks sent in this hold
        self._hold_first_us = 0
        self._hold_truth: Truth | None = None
        self._tick: _TickSamples | None = None  # the pending flight tick's samples, once drawn
        self._seed = setup.scenario.seed if seed is None else seed
        self._held_sensors = SensorModel(
            setup.noise, imu_rate_hz=rates.control_hz, gps_rate_hz=rates.gps_hz,
            gravity_mps2=setup.vehicle.gravity_mps2, home=home,
        )  # fmt: skip
        self._held_rng = np.random.default_rng(0)
        self.start_run()

    def reset_intervals(self) -> None:
        """The message intervals a new connection starts with: #115 every tick, no ODOMETRY."""
        self.every_tick = {codec.MSG_HIL_STATE_QUATERNION: 1, codec.MSG_ODOMETRY: 0}

    # ------------------------------------------------------------------ runs

    def start_run(self, *, run_id: int | None = None, seed: int | None = None) -> None:
        """A new run: t = 0, fresh plant state and noise, a new run_id, the reset bit on the first flown
        tick. The run starts with a hold; `announce()` is what a connected controller receives next."""
        if self.runs:
            self.plant.reset(seed=seed)
        if seed is not None:
            self._seed = seed
        self.runs += 1
        self.run_id = new_run_id() if run_id is None else run_id
        self.answered = 0
        self.epoch_us = self.wire_us = 0
        self._tick = None
        # the held vehicle's sensors: a generator of their own, so the flight's noise stream is untouched
        self._held_rng = np.random.default_rng(np.random.SeedSequence(self._seed).spawn(3)[2])
        self._held_sensors.reset(self._held_rng)
        self.holding = False

    def announce(self) -> bytes:
        """RUN_ID, then a hold: what a controller receives at a (re)connection and at a new run."""
        self.holding = True
        self.hold_ticks = 0
        self._hold_first_us = self.wire_us + self.tick_us
        truth = self.plant.truth()
        still = (0.0, 0.0, 0.0)
        self._hold_truth = replace(truth, vel_enu_mps=still, accel_enu_mps2=still, omega_body_rad_s=still)
        return (
            codec.encode_run_id(self.mav, self.run_id, t_us=self.wire_us)
            + codec.encode_hold(self.mav, t_us=self.wire_us)
            + self.hold_tick()
        )

    @property
    def pending(self) -> bytes:
        """The pending flight tick's messages at its wire time (drawn once; re-encoded on a reconnect)."""
        return self._encode_tick(self._flight_tick())

    @property
    def t_us(self) -> int:
        """The sim time of the pending tick (µs)."""
        return self.plant.t_us

    @property
    def pending_wire_us(self) -> int:
        """The wire ``time_usec`` of the pending flight tick."""
        return self.epoch_us + self.plant.t_us

    @property
    def run_over(self) -> bool:
        return self.plant.t_s >= self.duration_s

    def greeting(self) -> bytes:
        """What a (re)connected controller receives: the run id and a hold until its first answer.

        Message intervals go back to their defaults: they were the previous controller's requests."""
        self.reset_intervals()
        return self.announce()

    def hold_tick(self) -> bytes:
        """The next held tick: sim time advances by one tick, the vehicle stays as it is."""
        self.wire_us += self.tick_us
        t = self.wire_us
        k = self.hold_ticks
        self.hold_ticks += 1
        truth = self._hold_truth
        assert truth is not None
        sm, rng = self._held_sensors, self._held_rng
        out = b""
        if k % self.plant.ticks_per_gps == 0:
            out += codec.encode_gps(self.mav, sm.gps(t, truth.pos_enu_m, truth.vel_enu_mps, rng))
        out += self._truth_bytes(truth, k, t)
        imu = sm.imu(t, truth.pos_enu_m, truth.q_wxyz, truth.omega_body_rad_s, truth.accel_enu_mps2, rng)
        return out + codec.encode_sensor(self.mav, imu)

    # ------------------------------------------------------------------ messages

    def _flight_tick(self) -> _TickSamples:
        """The pending flight tick's samples, drawn from the plant once per tick."""
        if self._tick is None:
            plant = self.plant
            gps = plant.gps() if plant.gps_due else None
            every_q = self.every_tick[codec.MSG_HIL_STATE_QUATERNION]
            every_o = self.every_tick[codec.MSG_ODOMETRY]
            truth = plant.truth() if every_q or every_o else None
            self._tick = _TickSamples(plant.tick, gps, truth, plant.sensors(), self.answered == 0)
            self.profile.lap("sensors")
        return self._tick

    def _encode_tick(self, tick: _TickSamples) -> bytes:
        """One tick's messages at its wire time. HIL_SENSOR comes last: it closes the tick, so a controller
        that answers on HIL_SENSOR has that tick's GPS and truth already."""
        t = self.epoch_us + self.plant.t_us
        self.wire_us = t
        out = b""
        if tick.gps is not None:
            out += codec.encode_gps(self.mav, tick.gps, time_usec=t)
        if tick.truth is not None:
            out += self._truth_bytes(tick.truth, tick.index, t)
        out += codec.encode_sensor(self.mav, tick.imu, reset=tick.reset, time_usec=t)
        self.profile.lap("encode")
        return out

    def _truth_bytes(self, truth: Truth, tick: int, t: int) -> bytes:
        out = b""
        every_q = self.every_tick[codec.MSG_HIL_STATE_QUATERNION]
        every_o = self.every_tick[codec.MSG_ODOMETRY]
        if every_q and tick % every_q == 0:
            out += codec.encode_state_quaternion(
                self.mav, truth, self.plant.sensor_model.home, gravity_mps2=self.setup.vehicle.gravity_mps2,
                time_usec=t,
            )  # fmt: skip
        if every_o and tick % every_o == 0:
            out += codec.encode_odometry(self.mav, truth, time_usec=t)
        return out

    def handle(self, msg: Any) -> bytes:
        """Take one message from the controller; return the bytes to send back (possibly none)."""
        msg_id = msg.get_msgId()
        if msg_id == codec.MSG_HIL_ACTUATOR_CONTROLS:
            return self._on_actuators(msg)
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            self.counters["heartbeats"] += 1
            return b""
        if msg_id == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            return self._on_command(msg)
        self.counters["ignored_messages"] += 1
        return b""

    def _on_actuators(self, msg: Any) -> bytes:
        if self.holding:
            if not self._hold_first_us <= msg.time_usec <= self.wire_us:
                self.counters["stale_answers"] += 1  # not an answer to this hold's ticks
                return b""
            self.holding = False  # the first answer: the flight goes on from the tick after the last held
            self.epoch_us = self.wire_us + self.tick_us - self.plant.t_us
            self.counters["held_ticks"] += self.hold_ticks
            return codec.encode_run_t0(self.mav, self.epoch_us) + self.pending
        if msg.time_usec != self.pending_wire_us:
            self.counters["stale_answers"] += 1  # an answer to another tick: dropped
            return b""
        decoded = codec.decode_actuators(msg, 4 if self.wrench else self.n_motors)
        if decoded is None:
            self.counters["invalid_controls"] += 1
            self.plant.advance_tick(self.plant.last_command)
        else:
            controls, armed = decoded
            self.plant.advance_tick(self._command(controls, armed))
        self.answered += 1
        self._tick = None
        self.profile.lap("physics")
        self.profile.tick()
        if self.run_over:
            return b""  # the caller decides: stop, or start_run() and announce() for a repeat
        return self.pending

    def _command(self, controls: tuple[float, ...], armed: bool) -> RotorCommand:
        if self.wrench:
            raise NotImplementedError(
                "the ideal-wrench (paper) mode runs in process only (docs/design.md §4)"
            )
        if not armed:
            controls = (0.0,) * self.n_motors
        return rotor_command_from_controls(self.setup.vehicle, controls)

    def _on_command(self, msg: Any) -> bytes:
        if msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.counters["unsupported_commands"] += 1
            return codec.encode_command_ack(self.mav, msg.command, mavlink.MAV_RESULT_UNSUPPORTED)
        message_id, interval_us = int(msg.param1), msg.param2
        if message_id not in self.every_tick or interval_us != interval_us:  # NaN
            return codec.encode_command_ack(self.mav, msg.command, mavlink.MAV_RESULT_DENIED)
        if interval_us < 0:
            every = 0  # disabled
        elif interval_us == 0:
            every = 1 if message_id == codec.MSG_HIL_STATE_QUATERNION else 0  # the default
        else:
            every = max(1, round(interval_us / self.tick_us))  # sim time, whole ticks
        self.every_tick[message_id] = every
        return codec.encode_command_ack(self.mav, msg.command, mavlink.MAV_RESULT_ACCEPTED)

    # ------------------------------------------------------------------ truth

    def truth(self) -> Truth:
        return self.plant.truth()


class _TickSamples:
    """What one flight tick sends, drawn once: kept while the tick is pending (a reconnect re-sends it)."""

    __slots__ = ("gps", "imu", "index", "reset", "truth")

    def __init__(
        self, index: int, gps: GpsSample | None, truth: Truth | None, imu: ImuSample, reset: bool
    ) -> None:
        self.index, self.gps, self.truth, self.imu, self.reset = index, gps, truth, imu, reset
