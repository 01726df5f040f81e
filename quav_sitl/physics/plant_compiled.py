"""The compiled backend's half of `Plant`: driving the numba kernels of `compiled.py`.

`CompiledDriving` is a base of `quav_sitl.physics.plant.Plant` (it reads and writes the attributes
`Plant.__init__` and `Plant.reset` set): it packs the plant's state into the one array the kernels
update in place, compiles the kernels (or loads them from numba's cache) at construction, and advances
``n`` physics steps in one kernel call. The reference backend never reaches it.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

from quav_sitl.physics.disturbances import GustProcess
from quav_sitl.physics.model import PlantModel, PlantState


class CompiledDriving:
    """`Plant`'s compiled-kernel driving (a mixin: the attributes below are set by `Plant`)."""

    _kern: ModuleType | None
    model: PlantModel
    steps_per_tick: int
    sensor_model: Any
    disturbance_rng: np.random.Generator
    _x: list[float]
    _act: tuple[float, ...]
    _step: int
    _on_ground: bool
    _gust_f: GustProcess | None
    _gust_g: GustProcess | None
    _m: Any
    _xa: np.ndarray
    _x_view: np.ndarray
    _gust_view: np.ndarray
    _normals: dict[int, np.ndarray] | None

    def _pack_compiled(self, kern: ModuleType) -> None:
        """The kernels' state for a reset: the model, state and gusts packed, and views into them."""
        m = self.model
        n, nx = self.steps_per_tick, len(self._x)
        self._m = kern.pack_model(m, self._gust_f, self._gust_g)
        self._xa = xa = kern.state_array(self._x, self._gust_f, self._gust_g, n)
        self._x_view, self._gust_view = xa[:nx], xa[nx : nx + 6]
        cols = 3 * ((self._gust_f is not None) + (self._gust_g is not None))
        self._normals = {k: xa[nx + 6 : nx + 6 + k * cols] for k in (1, n)} if cols else None

    def _warm_up_compiled(self, kernels: ModuleType) -> None:
        """Compile (or load from numba's cache) both kernels with calls that change nothing."""
        kernels.advance(self._xa, self._act, self._m, 0, 0, self._on_ground)  # no step: nothing changes
        sa = self.sensor_model.array.copy()  # the biases stay as they are
        kernels.sense(self._xa, self._act, self._m, 0, self._on_ground, sa, np.zeros((1, 20)), 0)

    def _advance_compiled(self, n: int) -> PlantState:
        """``n`` physics steps in one kernel call. The gusts' normals for all n steps are drawn first: the
        same numbers step_physics draws one step at a time (nothing else draws from that generator)."""
        normals = self._normals
        if normals is not None:
            self.disturbance_rng.standard_normal(out=normals[n])
        self._on_ground = on_ground = self._kern.advance(  # type: ignore[union-attr]
            self._xa, self._act, self._m, self._step, n, self._on_ground
        )
        self._step += n
        x = self._x = self._x_view.tolist()
        if normals is not None:  # the gust processes, for truth() and the reference's view of the state
            g = self._gust_view.tolist()
            f, t = self._gust_f, self._gust_g
            if f is not None:
                self._gust_f = GustProcess(f.mean, f.sigma, f.decay, f.drive, (g[0], g[1], g[2]))
            if t is not None:
                self._gust_g = GustProcess(t.mean, t.sigma, t.decay, t.drive, (g[3], g[4], g[5]))
        return PlantState.from_vector(x, on_ground=on_ground)
