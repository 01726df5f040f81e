"""`Plant`: the stateful convenience shell around the pure dynamics, for the SITL process and the harness.

It owns the state, the sim clock (an integer physics-step count), the gust processes and the sensor
noise state; its randomness comes from ``np.random.SeedSequence(seed).spawn(2)`` (disturbances,
sensors) unless the caller passes generators. No I/O, no clocks.

Two implementations of the same arithmetic (`backend.py`): ``compiled`` runs a whole tick, and a sensor
reading, in one numba call each (`compiled.py`); ``reference`` runs `reference.py`'s generated Python, itself
equal bit for bit to `dynamics.py`. They give the same trajectory bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from quav_sitl.contracts.frames import ZURICH, GeoPoint, quat_to_euler
from quav_sitl.contracts.params import Setup
from quav_sitl.physics.backend import Backend, resolve
from quav_sitl.physics.disturbances import GustProcess
from quav_sitl.physics.dynamics import actuation_of, constants, step_vector, touch_down
from quav_sitl.physics.model import (
    Actuation,
    Command,
    PlantModel,
    PlantState,
    RotorCommand,
    WrenchCommand,
    build_model,
    initial_state,
    steady_voltage,
)
from quav_sitl.physics.plant_compiled import CompiledDriving
from quav_sitl.physics.reference import compile_accel, compile_disturbance, compile_rk4
from quav_sitl.physics.sensors import GpsSample, ImuSample, SensorModel

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Truth:
    """Ground truth at one instant (what `quav.truth/1` and HIL_STATE_QUATERNION carry, in ENU/FLU)."""

    t_us: int
    t_s: float
    pos_enu_m: Vec3
    vel_enu_mps: Vec3
    accel_enu_mps2: Vec3
    q_wxyz: tuple[float, float, float, float]
    euler_rad: Vec3
    omega_body_rad_s: Vec3
    rotor_speed_rad_s: tuple[float, ...]
    mass_kg: float
    d_f_n: Vec3  # world-frame disturbance force
    d_tau_nm: Vec3  # disturbance torque in U2 coordinates (after torque_scale)
    on_ground: bool


class Plant(CompiledDriving):
    """One vehicle's plant for a `Setup`.

    >>> plant = Plant(load_setup("hover"), seed=1)
    >>> state = plant.advance_tick(RotorCommand(voltage_v=(9.5,) * 4))  # physics_steps_per_tick steps
    >>> imu = plant.sensors()                                           # HIL_SENSOR contents at plant.t_us

    ``backend``: ``"auto"``, ``"compiled"`` or ``"reference"`` (None: ``$QUAV_PHYSICS``, see `backend.py`);
    the one in use is `backend`.
    """

    def __init__(
        self,
        setup: Setup,
        *,
        seed: int | None = None,
        actuation: Actuation | None = None,
        home: GeoPoint = ZURICH,
        disturbance_rng: np.random.Generator | None = None,
        sensor_rng: np.random.Generator | None = None,
        backend: str | None = None,
    ) -> None:
        self.backend: Backend
        self.backend, kernels = resolve(backend)
        self._kern: ModuleType | None = kernels
        self.setup = setup
        self.model: PlantModel = build_model(setup, actuation=actuation)
        rates = setup.scenario.rates
        self.steps_per_tick = rates.physics_steps_per_tick
        self.ticks_per_gps = rates.control_hz // rates.gps_hz
        self._k = constants(self.model)
        self._rotors = self.model.actuation == "rotors"
        self._n_act = self.model.n_rotors
        self._vmax = self.model.voltage_max_v
        if kernels is None:  # the reference's generated straight-line Python (reference.py)
            self._fast = compile_rk4(self.model, post=True)
            self._fast_inline = compile_rk4(self.model, post=True, inline=True)[0]
            self._dist = compile_disturbance(self.model)
            self._dist_now = compile_disturbance(self.model, stages=False)
            self._accel_fast = compile_accel(self.model)
        self._h = self.model.dt_s
        self._hz = self.model.physics_hz
        self._seed = setup.scenario.seed if seed is None else seed
        self._given_rngs = (disturbance_rng, sensor_rng)
        sensors = SensorModel if kernels is None else kernels.CompiledSensorModel
        self.sensor_model = sensors(
            setup.noise, imu_rate_hz=rates.control_hz, gps_rate_hz=rates.gps_hz,
            gravity_mps2=setup.vehicle.gravity_mps2, home=home,
        )  # fmt: skip
        self.reset()
        if kernels is not None:  # compile (or load from numba's cache) now, not on the first tick
            self._warm_up_compiled(kernels)

    # ------------------------------------------------------------------ lifecycle

    def reset(self, *, seed: int | None = None, state: PlantState | None = None) -> None:
        """Start a run: t = 0, the scenario's initial state (or ``state``), fresh noise and gusts."""
        st = initial_state(self.model) if state is None else state
        if st.on_ground and st.pos_enu_m[2] != 0.0:
            raise ValueError(
                f"a state on the ground needs z = 0 (the ground plane), got z = {st.pos_enu_m[2]!r}"
            )
        n_rot = self.model.n_rotors if self.model.actuation == "rotors" else 0
        if len(st.rotor_speed_rad_s) != n_rot:
            raise ValueError(
                f"{self.model.actuation} actuation needs {n_rot} rotor speeds in the state, "
                f"got {len(st.rotor_speed_rad_s)}"
            )
        if seed is not None:
            self._seed = seed
        given_d, given_s = self._given_rngs  # generators passed in continue their streams
        spawned = np.random.SeedSequence(self._seed).spawn(2)
        self.disturbance_rng = given_d if given_d is not None else np.random.default_rng(spawned[0])
        self.sensor_rng = given_s if given_s is not None else np.random.default_rng(spawned[1])
        self._step = 0
        self._x = list(st.to_vector())
        self._on_ground = st.on_ground
        self._act = self._idle_act()
        m, h = self.model, self._h
        self._gust_f = GustProcess.start(m.force_gust, h, self.disturbance_rng) if m.force_gust else None
        self._gust_g = (
            GustProcess.start(m.torque_gust, h, self.disturbance_rng, scale=m.torque_scale)
            if m.torque_gust
            else None
        )
        self.sensor_model.reset(self.sensor_rng)
        self.invalid_commands = 0
        self._mass_from, self._mass_until, self._inv_mass = math.inf, -math.inf, 1.0
        if self._kern is not None:  # the compiled path's state: one array the kernels update in place
            self._pack_compiled(self._kern)

    def _idle_act(self) -> tuple[float, ...]:
        """The actuation that holds the initial state: hover rotors or thrust airborne, zero on the ground."""
        m = self.model
        if m.actuation == "rotors":
            return tuple(steady_voltage(m, w) for w in self._x[13:])
        return (0.0 if self._on_ground else m.mass_at(0.0) * m.gravity_mps2, 0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ clock and state

    @property
    def t_us(self) -> int:
        return self._step * 1_000_000 // self._hz

    @property
    def t_s(self) -> float:
        return self._step / self._hz

    @property
    def tick(self) -> int:
        """Control ticks completed since the reset."""
        return self._step // self.steps_per_tick

    @property
    def gps_due(self) -> bool:
        """True on the ticks where a GPS fix is sent (every control_hz/gps_hz ticks, from tick 0)."""
        return self.tick % self.ticks_per_gps == 0

    @property
    def last_command(self) -> Command:
        """The command now held (after clamping; the idle/trim command right after a reset)."""
        a = self._act
        if self._rotors:
            return RotorCommand(voltage_v=tuple(a))
        return WrenchCommand(thrust_n=a[0], torque_body_nm=(a[1], a[2], a[3]))

    @property
    def state(self) -> PlantState:
        return PlantState.from_vector(self._x, on_ground=self._on_ground)

    # ------------------------------------------------------------------ stepping

    def _gusts(self) -> tuple[Vec3 | None, Vec3 | None]:
        f = self._gust_f.value() if self._gust_f is not None else None
        g = self._gust_g.value() if self._gust_g is not None else None
        return f, g

    def _samples(self, t: float) -> tuple[Vec3, ...]:
        """(d_F, d_Γ) at the RK4 stage times of the step from ``t``, gusts added (as disturbance_samples)."""
        d = self._dist(t, self._h)
        if self._gust_f is None and self._gust_g is None:
            return d
        gf, gg = self._gusts()
        out = list(d)
        for j in (0, 2, 4):
            if gf is not None:
                f = out[j]
                out[j] = (f[0] + gf[0], f[1] + gf[1], f[2] + gf[2])
            if gg is not None:
                g = out[j + 1]
                out[j + 1] = (g[0] + gg[0], g[1] + gg[1], g[2] + gg[2])
        return tuple(out)

    def step_physics(self, command: Command | None = None) -> None:
        """One physics step with ``command`` (None: the last command)."""
        if command is not None:
            self._act = actuation_of(self.model, command)
        if self._kern is not None:
            self._advance_compiled(1)
            return
        t = self._step / self._hz
        dist = self._samples(t)
        self._x, self._on_ground = step_vector(
            self.model, self._k, self._x, self._on_ground, self._act, t, self._h, dist, fast=self._fast
        )
        self._step += 1
        if self._gust_f is not None:
            self._gust_f = self._gust_f.advance(self.disturbance_rng)
        if self._gust_g is not None:
            self._gust_g = self._gust_g.advance(self.disturbance_rng)

    def advance_tick(self, command: Command) -> PlantState:
        """Apply ``command`` for one control tick (physics_steps_per_tick RK4 steps); the new state.

        A command with a non-finite value is counted in `invalid_commands` and the last one is held.
        """
        if type(command) is RotorCommand and self._rotors and len(command.voltage_v) == self._n_act:
            vmax = self._vmax  # min(max(u, 0.0), vmax) as actuation_of, as comparisons (vmax > 0: validated)
            act = tuple(
                [vmax if vmax < u else (0.0 if 0.0 > u else u) for u in map(float, command.voltage_v)]
            )
            finite = math.isfinite(sum(act))  # each is in [0, vmax] or NaN: the sum cannot overflow
        else:
            act = actuation_of(self.model, command)
            finite = all(math.isfinite(a) for a in act)
        if not finite:
            self.invalid_commands += 1
            act = self._act  # hold the last valid command
        self._act = act
        if self._kern is not None:
            return self._advance_compiled(self.steps_per_tick)
        if self._gust_f is not None or self._gust_g is not None or self._on_ground:
            for _ in range(self.steps_per_tick):
                self.step_physics()
            return PlantState.from_vector(self._x, on_ground=self._on_ground)
        # the airborne hot path: the same operations as step_physics, fewer Python calls
        air = self._fast_inline
        h, hz, x, step_i = self._h, self._hz, self._x, self._step
        on_ground = False
        n = self.steps_per_tick
        for j in range(n):
            t = step_i / hz
            if not self._mass_from <= t < self._mass_until:
                self._update_mass(t)
            x = air(x, act, h, self._inv_mass, t)
            step_i += 1
            if x[2] < 0.0:
                touch_down(x)
                self._x, self._on_ground, self._step = x, True, step_i
                for _ in range(n - j - 1):
                    self.step_physics()
                return PlantState.from_vector(self._x, on_ground=self._on_ground)
        self._x, self._step = x, step_i
        return PlantState.from_vector(x, on_ground=on_ground)

    def _update_mass(self, t: float) -> None:
        """Cache the mass schedule's segment containing ``t`` (the mass is piecewise constant)."""
        sched = self.model.scenario.mass
        times = (*sched.times_s, math.inf)
        k = max(i for i in range(len(sched.times_s)) if t >= times[i]) if t >= times[0] else 0
        self._mass_from, self._mass_until = (times[k] if t >= times[0] else -math.inf), times[k + 1]
        self._inv_mass = 1.0 / self.model.mass_at(t)

    # ------------------------------------------------------------------ outputs

    def _disturbance_now(self) -> tuple[Vec3, Vec3]:
        if self._gust_f is None and self._gust_g is None:
            d_f, d_g = self._dist_now(self.t_s, 0.0)
            return d_f, d_g
        d = self._samples(self.t_s)
        return d[0], d[1]

    def _accel(self, d_f: Vec3, d_g: Vec3) -> Vec3:
        if self._on_ground:
            return (0.0, 0.0, 0.0)
        return self._accel_fast(self._x, self._act, 1.0 / self.model.mass_at(self.t_s), d_f)

    def truth(self) -> Truth:
        x = self._x
        if self._kern is not None:
            sm = self.sensor_model
            self._kern.now(self._xa, self._act, self._m, self._step, self._on_ground, sm.array)
            v = sm.now_view.tolist()
            d_f, d_g, accel = (v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8])
        else:
            d_f, d_g = self._disturbance_now()
            accel = self._accel(d_f, d_g)
        q = (x[6], x[7], x[8], x[9])
        return Truth(
            t_us=self.t_us,
            t_s=self.t_us / 1e6,
            pos_enu_m=(x[0], x[1], x[2]),
            vel_enu_mps=(x[3], x[4], x[5]),
            accel_enu_mps2=accel,
            q_wxyz=q,
            euler_rad=quat_to_euler(q),
            omega_body_rad_s=(x[10], x[11], x[12]),
            rotor_speed_rad_s=tuple(x[13:]),
            mass_kg=self.model.mass_at(self.t_s),
            d_f_n=d_f,
            d_tau_nm=d_g,
            on_ground=self._on_ground,
        )

    def sensors(self, rng: np.random.Generator | None = None) -> ImuSample:
        """HIL_SENSOR contents at the current time (advances the sensor biases by one tick)."""
        kern = self._kern
        if kern is not None:  # one call: d_F, the acceleration, the IMU
            sm = self.sensor_model
            row = sm.row(self.sensor_rng if rng is None else rng)
            kern.sense(self._xa, self._act, self._m, self._step, self._on_ground, sm.array, sm.block, row)
            return sm.reading(self._step * 1_000_000 // self._hz)
        x = self._x
        d_f, d_g = self._disturbance_now()
        return self.sensor_model.imu(
            self.t_us, (x[0], x[1], x[2]), (x[6], x[7], x[8], x[9]), (x[10], x[11], x[12]),
            self._accel(d_f, d_g), self.sensor_rng if rng is None else rng,
        )  # fmt: skip

    def gps(self, rng: np.random.Generator | None = None) -> GpsSample:
        """HIL_GPS contents at the current time (call when `gps_due`)."""
        x = self._x
        return self.sensor_model.gps(
            self.t_us, (x[0], x[1], x[2]), (x[3], x[4], x[5]), self.sensor_rng if rng is None else rng
        )
