"""The plant's side of the lockstep simulator protocol, without sockets (docs/design.md §5).

`SimulatorCore` owns a `Plant` and speaks bytes: `greeting()` is what a newly connected controller
receives (RUN_ID, then the pending tick's sensors), `handle(msg)` takes one decoded controller message
and returns the bytes to send back (the next tick's sensors once the pending tick is answered). The TCP
endpoint (`quav plant`) and the in-process loopback link both drive this one class, so a SITL run and an
in-process run of the same scenario and seed are the same flight, bit for bit.

Lockstep rules, as written in docs/design.md §5:
- no sim time passes before the first answer: the pending tick's sensors are sent and the plant waits;
- an answer pairs with the pending tick by ``time_usec``; an answer to another time is dropped and counted;
- exactly one integration per answer; an invalid answer (non-finite or out-of-range controls) is counted
  and the last valid command is held for that tick — nothing invalid reaches the integrator;
- each run has a random 31-bit ``run_id``, announced at every (re)connection and every reset; a new
  run restarts sim time at 0 and sets HIL_SENSOR's reset bit on its first tick.
"""

from __future__ import annotations

import secrets
from collections import Counter
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from quav_sitl.contracts.frames import ZURICH, GeoPoint
from quav_sitl.contracts.params import Setup
from quav_sitl.lockstep import codec
from quav_sitl.physics import Plant, RotorCommand, rotor_command_from_controls
from quav_sitl.physics.plant import Truth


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
        self.runs = 0
        self.run_id = 0
        self.pending = b""
        self.answered = 0  # ticks integrated in this run
        self.start_run()

    def reset_intervals(self) -> None:
        """The message intervals a new connection starts with: #115 every tick, no ODOMETRY."""
        self.every_tick = {codec.MSG_HIL_STATE_QUATERNION: 1, codec.MSG_ODOMETRY: 0}

    # ------------------------------------------------------------------ runs

    def start_run(self, *, run_id: int | None = None, seed: int | None = None) -> None:
        """A new run: t = 0, fresh plant state and noise, a new run_id, the reset bit on the first tick."""
        if self.runs:
            self.plant.reset(seed=seed)
        self.runs += 1
        self.run_id = new_run_id() if run_id is None else run_id
        self.answered = 0
        self.pending = codec.encode_run_id(self.mav, self.run_id, t_us=0) + self._tick_bytes(reset=True)

    @property
    def t_us(self) -> int:
        """The sim time of the pending tick (µs)."""
        return self.plant.t_us

    @property
    def run_over(self) -> bool:
        return self.plant.t_s >= self.duration_s

    def greeting(self) -> bytes:
        """What a (re)connected controller receives: the run id, then the pending tick's messages.

        Message intervals go back to their defaults: they were the previous controller's requests."""
        self.reset_intervals()
        return codec.encode_run_id(self.mav, self.run_id, t_us=self.t_us) + self.pending

    # ------------------------------------------------------------------ messages

    def _tick_bytes(self, *, reset: bool = False) -> bytes:
        """One tick's messages. HIL_SENSOR comes last: it closes the tick, so a controller that answers
        on HIL_SENSOR has that tick's GPS and truth already."""
        plant = self.plant
        out = b""
        if plant.gps_due:
            out += codec.encode_gps(self.mav, plant.gps())
        tick = plant.tick
        every_q = self.every_tick[codec.MSG_HIL_STATE_QUATERNION]
        every_o = self.every_tick[codec.MSG_ODOMETRY]
        if every_q or every_o:
            truth = plant.truth()
            if every_q and tick % every_q == 0:
                out += codec.encode_state_quaternion(
                    self.mav, truth, plant.sensor_model.home, gravity_mps2=self.setup.vehicle.gravity_mps2
                )
            if every_o and tick % every_o == 0:
                out += codec.encode_odometry(self.mav, truth)
        return out + codec.encode_sensor(self.mav, plant.sensors(), reset=reset)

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
        if msg.time_usec != self.t_us:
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
        if self.run_over:
            return b""  # the caller decides: stop, or start_run() for a repeat
        self.pending = self._tick_bytes()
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
