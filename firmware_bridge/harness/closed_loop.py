"""The compiled closed loop of paper mode: N flights of a built-in controller in one numba kernel.

>>> batch = CompiledBatch([load_setup("paper-time-varying")], controller="smc", full=True)
>>> rows = batch.fly(240_000)              # (1, rows, R_FULL): `simulate`'s columns at 500 Hz

`simulate.run_setup` flies paper mode here (`run_compiled`) when `why_not_compiled` finds nothing in the
way: a built-in controller given by name (``smc``, ``pid``, ``se3``), the scenario's own reference (a
spiral, eq. 60, or a hover point), no gusts, the compiled plant (numba installed, ``QUAV_PHYSICS`` not
``reference``, `quav_sitl.physics.backend`). Everything else, and every realistic-mode flight, flies
the plain Python loop, the reference this one is held to bit for bit (tests/test_closed_loop_compiled.py).
`quav montecarlo` flies its batches here (`firmware_bridge.harness.montecarlo`).

The kernels (`closed_loop_kernels.py`) compile on first use, or load from numba's cache
(``__pycache__``), in `ensure_compiled`, which logs a line first. Importing this module imports no numba.
"""

from __future__ import annotations

import hashlib
import itertools
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.control import BUILTIN
from firmware_bridge.control.packing import S_INVALID, pack_gains
from firmware_bridge.control.packing import initial_state as controller_state
from firmware_bridge.harness.closed_loop_layout import (
    COLUMNS,
    DIVERGED,
    I_GROUND,
    I_HZ,
    I_INVALID_CMD,
    I_REC,
    I_SAT,
    I_STATUS,
    I_STEP,
    I_TICKS,
    N_INTS,
    N_REF,
    R_FULL,
    SENSOR_LEN,
    T_HOVER,
    T_KIND,
    T_SPIRAL,
)
from firmware_bridge.harness.result import RunStatus, SimResult
from firmware_bridge.trajectories import Hover, Spiral, Trajectory, from_params
from quav_sitl.contracts.params import FidelityMode, Setup, StateSource
from quav_sitl.physics.backend import how_loaded
from quav_sitl.physics.model import build_model, initial_state

log = logging.getLogger("firmware_bridge.harness.closed_loop")

_lock = threading.Lock()
_ready: set[str] = set()


def why_not_compiled(setup: Setup, controller: Any, trajectory: Trajectory | None = None) -> str | None:
    """Why this flight cannot take the compiled loop (None: it can)."""
    from quav_sitl.physics import backend

    if setup.scenario.mode != FidelityMode.PAPER:
        return "realistic mode flies through the MAVLink loopback"
    if not (isinstance(controller, str) and controller in BUILTIN):
        return "the controller is not one of the built-in ones given by name"
    if trajectory is not None:
        return "an explicit trajectory"
    if not isinstance(from_params(setup.scenario.reference), Spiral | Hover):
        return "the reference is neither a spiral nor a hover point"
    dist = setup.scenario.disturbance
    if dist.force_n.kind == "gust" or dist.torque_nm.kind == "gust":
        return "gusts"
    try:
        chosen, _ = backend.resolve(None)
    except ValueError as exc:
        return str(exc)
    if chosen != "compiled":
        return "the reference physics backend"
    return None


# numba keys a cached kernel on its own file only; these are the files `fly_one` compiles in
_SOURCES = (
    "firmware_bridge.harness.closed_loop_kernels",
    "firmware_bridge.harness.closed_loop_layout",
    "firmware_bridge.control.kernels",
    "firmware_bridge.control.kernels_baselines",
    "firmware_bridge.control.packing",
    "quav_sitl.physics.compiled",
)


def _sources_digest() -> str:
    h = hashlib.sha256()
    for name in _SOURCES:
        h.update(Path(sys.modules[name].__file__ or "").read_bytes())
    return h.hexdigest()


def _fresh_cache(kernels: Any) -> bool:
    """Whether numba's cache was built from today's sources; when a file the kernel inlines changed
    (numba would not notice: it stamps the kernel's own file only), the cache is emptied first."""
    src = Path(kernels.__file__)
    cache_dir = src.parent / "__pycache__"
    stamp = cache_dir / f"{src.stem}.sources-{sys.implementation.cache_tag}.sha256"
    digest = _sources_digest()
    try:
        if stamp.read_text() == digest:
            return True
    except OSError:
        pass
    for fn in (kernels.fly_one, *kernels.FLY):
        cache = getattr(fn, "_cache", None)
        if cache is not None and hasattr(cache, "flush"):
            cache.flush()
    try:
        cache_dir.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # a read-only install: numba caches elsewhere, or not at all
        pass
    return False


def ensure_compiled(controller: str) -> None:
    """Compile the closed-loop kernel of ``controller`` (``smc``, ``pid``, ``se3``), or load it from
    numba's cache, once per process (thread-safe); logs a line first, as a first run takes a minute."""
    if controller in _ready:
        return
    with _lock:
        if controller in _ready:
            return
        from firmware_bridge.harness import closed_loop_kernels as kern

        kind = BUILTIN.index(controller)
        _fresh_cache(kern)
        log.info("loading the closed-loop kernel (%s) (a first run compiles it: 15-30 s)", controller)
        t0 = time.perf_counter()
        z = np.zeros
        empty = (z((1, 20)), z((1, 64)), z((1, 4)), z((1, 48)), z((1, 64)), z((1, N_REF)))
        ints, rec, sa = z((1, N_INTS), dtype=np.int64), z((1, 1, 1)), z((1, SENSOR_LEN))
        kern.FLY[kind](*empty, ints, rec, sa, True, 1, 0, 0, 1)  # no tick: compiles, changes nothing
        _ready.add(controller)
        how = how_loaded(kern.FLY[kind])
        log.info("closed-loop kernel (%s) ready in %.1f s (%s)", controller, time.perf_counter() - t0, how)


def pack_reference(trajectory: Trajectory) -> np.ndarray:
    """The reference array of a `Spiral` (its sample's constants, computed as it computes them) or `Hover`."""
    out = np.zeros(N_REF)
    if isinstance(trajectory, Spiral):
        r, w = trajectory.radius_m, trajectory.omega_rad_s
        out[T_KIND] = T_SPIRAL
        out[1:8] = (r, w, *trajectory.center_enu_m, trajectory.climb_mps, trajectory.yaw_rad)
        out[8:11] = (r * w, r * w * w, r * w**3)
    elif isinstance(trajectory, Hover):
        out[T_KIND] = T_HOVER
        out[1:5] = (*trajectory.pos_enu_m, trajectory.yaw_rad)
    else:
        raise ValueError(f"no compiled reference for {type(trajectory).__name__}")
    return out


def _padded(rows: Sequence[np.ndarray]) -> np.ndarray:
    out = np.zeros((len(rows), max(len(r) for r in rows)))
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


class CompiledBatch:
    """N paper-mode flights of one built-in controller, flown together by the compiled kernel.

    The setups may differ in anything the packed arrays carry (mass schedule, disturbances, gains,
    initial state, reference) but must share the rates and ``autostart``. ``full``: record every column
    of `simulate` (`COLUMNS`); otherwise err_norm_m alone."""

    def __init__(
        self, setups: Sequence[Setup], *, controller: str, full: bool = False, record_every: int = 8
    ) -> None:
        from quav_sitl.physics import compiled as phys  # numba: only once a batch is built

        if not setups:
            raise ValueError("a batch needs at least one setup")
        for setup in setups:
            why = why_not_compiled(setup, controller)
            if why is not None:
                raise ValueError(f"scenario '{setup.scenario.name}' cannot fly the compiled loop: {why}")
        rates = setups[0].scenario.rates
        self.armed = setups[0].scenario.autostart
        for setup in setups[1:]:
            if setup.scenario.rates != rates or setup.scenario.autostart != self.armed:
                raise ValueError("every flight of a batch needs the same rates and autostart")
        if record_every < 1:
            raise ValueError(f"record_every must be >= 1, got {record_every}")
        self.controller, self.kind = controller, BUILTIN.index(controller)
        self.control_hz, self.record_every, self.full = rates.control_hz, record_every, full
        # what `Plant.reset` packs for the compiled backend (no gusts here), without its sensor model
        self.models = models = [build_model(s) for s in setups]
        starts = [initial_state(m) for m in models]
        self.steps_per_tick = spt = rates.physics_steps_per_tick
        self.xs = _padded([phys.state_array(list(st.to_vector()), None, None, spt) for st in starts])
        self.ms = _padded([phys.pack_model(m) for m in models])
        self.acts = np.array([  # Plant._idle_act of the wrench actuation
            (0.0 if st.on_ground else m.mass_at(0.0) * m.gravity_mps2, 0.0, 0.0, 0.0)
            for m, st in zip(models, starts, strict=True)
        ])  # fmt: skip
        self.gs = np.array([
            pack_gains(controller, gains=s.gains, vehicle=s.vehicle, rate_hz=rates.control_hz,
                       mode=s.scenario.mode)
            for s in setups
        ])  # fmt: skip
        self.cs = np.array([controller_state(controller, g) for g in self.gs])
        self.trs = np.array([pack_reference(from_params(s.scenario.reference)) for s in setups])
        self.iv = np.zeros((len(setups), N_INTS), dtype=np.int64)
        self.iv[:, I_GROUND] = [1 if st.on_ground else 0 for st in starts]
        self.iv[:, I_HZ] = [m.physics_hz for m in models]
        self.sa = np.zeros((len(setups), SENSOR_LEN))
        self.ticks = 0
        self.rec = np.zeros((len(setups), 0, R_FULL if full else 1))

    def fly(
        self,
        n_ticks: int,
        *,
        chunk_ticks: int = 4000,
        threads: int = 1,
        on_chunk: Callable[[int], None] | None = None,
    ) -> np.ndarray:
        """Fly every vehicle ``n_ticks`` more ticks (a vehicle stops at divergence); the rows recorded so
        far, (N, rows, R). ``threads`` > 1: blocks of vehicles on that many threads (the kernel releases
        the GIL; the vehicles are independent, so the bits are the same). ``on_chunk(ticks)`` after every
        ``chunk_ticks`` (a progress bar; signals are handled between chunks)."""
        ensure_compiled(self.controller)
        from firmware_bridge.harness import closed_loop_kernels as kern

        fly = kern.FLY[self.kind]
        every = self.record_every
        end = self.ticks + n_ticks
        rows = -(-end // every)  # ticks 0 … end-1 that are multiples of every
        if rows > self.rec.shape[1]:
            grown = np.full((self.rec.shape[0], rows, self.rec.shape[2]), math.nan)
            grown[:, : self.rec.shape[1]] = self.rec
            self.rec = grown
        n_veh = self.xs.shape[0]
        cuts = np.linspace(0, n_veh, min(max(threads, 1), n_veh) + 1).astype(int)
        blocks = [slice(a, b) for a, b in itertools.pairwise(cuts)]
        arrays = (self.xs, self.ms, self.acts, self.gs, self.cs, self.trs, self.iv, self.rec, self.sa)
        pool = ThreadPoolExecutor(len(blocks)) if len(blocks) > 1 else None
        try:
            while self.ticks < end:
                n = min(chunk_ticks, end - self.ticks)
                args = (bool(self.armed), self.steps_per_tick, n, self.ticks, every)
                if pool is None:
                    fly(*arrays, *args)
                else:
                    jobs = [pool.submit(fly, *(a[b] for a in arrays), *args) for b in blocks]
                    for job in jobs:
                        job.result()
                self.ticks += n
                if on_chunk is not None:
                    on_chunk(self.ticks)
        finally:
            if pool is not None:
                pool.shutdown()
        return self.rec

    # ------------------------------------------------------------------ per-vehicle results

    @property
    def ticks_done(self) -> np.ndarray:
        return self.iv[:, I_TICKS].copy()

    @property
    def diverged(self) -> np.ndarray:
        return self.iv[:, I_STATUS] == DIVERGED

    @property
    def saturated_ticks(self) -> np.ndarray:
        return self.iv[:, I_SAT].copy()

    @property
    def invalid_commands(self) -> np.ndarray:
        return self.iv[:, I_INVALID_CMD].copy()

    @property
    def invalid_inputs(self) -> np.ndarray:
        return self.cs[:, S_INVALID].astype(np.int64)

    @property
    def rows_recorded(self) -> np.ndarray:
        return self.iv[:, I_REC].copy()


def result_arrays(rec: np.ndarray) -> dict[str, np.ndarray]:
    """One vehicle's full rows (rows, R_FULL) as `SimResult` arrays, in `simulate`'s order and dtypes."""
    out: dict[str, np.ndarray] = {}
    col = 0
    n = len(rec)
    for name, width in COLUMNS:
        block = rec[:, col : col + width]
        col += width
        if name == "t_us":
            out[name] = block[:, 0].astype(np.int64)
        elif name in ("thrust_saturated", "armed"):
            out[name] = block[:, 0] != 0.0
        else:
            out[name] = np.ascontiguousarray(block if width == 3 else block[:, 0])
        if name == "sigma2":
            out["motor_cmd"] = np.zeros((n, 0))
    return out


def run_compiled(setup: Setup, *, controller: str, duration_s: float, record_every: int) -> SimResult:
    """`simulate.run_setup` for a paper-mode flight through the compiled loop: the same `SimResult`."""
    sc = setup.scenario
    rates = sc.rates
    n_ticks = round(duration_s * rates.control_hz)
    batch = CompiledBatch([setup], controller=controller, full=True, record_every=record_every)
    ensure_compiled(controller)  # before the clock starts: wall_s is the flight's
    wall0 = time.perf_counter()
    rec = batch.fly(n_ticks)
    wall = time.perf_counter() - wall0
    rows = int(batch.rows_recorded[0])
    status = RunStatus.DIVERGED if batch.diverged[0] else RunStatus.COMPLETED
    if status is RunStatus.DIVERGED:
        t_s = int(batch.iv[0, I_STEP]) / rates.physics_hz
        log.warning("run diverged at t = %.3f s", t_s)
    metadata = {
        "format": "quav.simresult/1",
        "scenario": sc.name,
        "controller": controller,
        "mode": sc.mode,
        "seed": sc.seed,
        "vehicle": setup.vehicle.name,
        "gains": sc.gains,
        "physics_hz": rates.physics_hz,
        "control_hz": rates.control_hz,
        "record_every": record_every,
        "duration_s": duration_s,
        "ticks": int(batch.ticks_done[0]) if n_ticks else 0,
        "status": status.value,
        "state_source": StateSource.TRUTH,
        "saturated_ticks_controller": int(batch.saturated_ticks[0]),
        "saturated_ticks_allocation": 0,
        "saturated_ticks_yaw": 0,
        "invalid_commands": int(batch.invalid_commands[0]),
        "invalid_controller_inputs": int(batch.invalid_inputs[0]),
        "mass_times_s": list(sc.mass.times_s),
        "mass_values_kg": list(sc.mass.values_kg),
        "wall_s": wall,
    }
    return SimResult(arrays=result_arrays(rec[0, :rows]), metadata=metadata)
