"""Particle swarm optimisation (eqs. 18–19), pure NumPy: no clocks, files or globals.

The swarm moves in an internal coordinate per dimension: the value itself for ``"float"`` and ``"int"``
dimensions, log10 of it for ``"log"`` dimensions. Positions are clipped to the bounds (a particle that hits
a bound loses the velocity component that pushed it out); velocities are clamped to ``v_max_fraction`` of
each dimension's internal range. ``"int"`` dimensions are rounded when a position is decoded, so the
fitness only ever sees integers inside the bounds. The inertia weight falls linearly from
``inertia_start`` to ``inertia_end`` over the iterations. A point already evaluated (same decoded values)
reuses its fitness when ``memoise`` is on, so ``evaluations`` counts distinct fitness calls.

Stops after ``iterations``, when the global best has not improved by more than ``tolerance`` for
``patience`` iterations, or when ``time_budget_s`` has passed on the ``clock`` the caller passes in
(checked before every fitness call; the budget is never checked without a clock).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["Dimension", "Evaluation", "PsoIteration", "PsoOptions", "PsoResult", "minimise", "random_search"]

Point = dict[str, float | int]


@dataclass(frozen=True)
class Dimension:
    """One searched variable: ``low <= value <= high``; ``"log"`` dimensions need ``low > 0``."""

    name: str
    low: float
    high: float
    kind: Literal["float", "int", "log"] = "float"

    def __post_init__(self) -> None:
        if self.kind not in ("float", "int", "log"):
            raise ValueError(
                f"dimension {self.name!r}: kind must be 'float', 'int' or 'log', got {self.kind!r}"
            )
        if not (math.isfinite(self.low) and math.isfinite(self.high)) or not self.low < self.high:
            raise ValueError(
                f"dimension {self.name!r}: need finite low < high, got [{self.low}, {self.high}]"
            )
        if self.kind == "log" and self.low <= 0:
            raise ValueError(f"dimension {self.name!r}: a log dimension needs low > 0, got {self.low}")
        if self.kind == "int" and (self.low != round(self.low) or self.high != round(self.high)):
            raise ValueError(f"dimension {self.name!r}: an int dimension needs integer bounds")

    def to_internal(self, value: float) -> float:
        return math.log10(value) if self.kind == "log" else float(value)

    def decode(self, internal: float) -> float | int:
        if self.kind == "log":
            return float(min(max(10.0**internal, self.low), self.high))
        if self.kind == "int":
            return int(min(max(round(internal), self.low), self.high))
        return float(internal)


@dataclass(frozen=True)
class PsoOptions:
    """Swarm settings. ``cognitive``/``social`` are eq. 18's learning factors c1/c2."""

    particles: int = 8
    iterations: int = 10
    cognitive: float = 1.5
    social: float = 1.5
    inertia_start: float = 0.9
    inertia_end: float = 0.4
    v_max_fraction: float = 0.25
    patience: int | None = None
    tolerance: float = 0.0
    time_budget_s: float | None = None
    memoise: bool = True

    def __post_init__(self) -> None:
        if self.particles < 1 or self.iterations < 1:
            raise ValueError(
                f"particles and iterations must be >= 1, got {self.particles}, {self.iterations}"
            )
        if not 0 < self.v_max_fraction <= 1:
            raise ValueError(f"v_max_fraction must be in (0, 1], got {self.v_max_fraction}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be >= 1, got {self.patience}")
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ValueError(f"time_budget_s must be > 0, got {self.time_budget_s}")

    def inertia(self, iteration: int) -> float:
        """The inertia weight w of eq. 18 at ``iteration`` (0-based): linear from start to end."""
        if self.iterations == 1:
            return self.inertia_start
        frac = iteration / (self.iterations - 1)
        return self.inertia_start + (self.inertia_end - self.inertia_start) * frac


@dataclass(frozen=True)
class Evaluation:
    iteration: int
    particle: int
    point: Point
    fitness: float
    cached: bool


@dataclass(frozen=True)
class PsoIteration:
    iteration: int
    inertia: float
    best_fitness: float  # the global best after this iteration
    mean_fitness: float  # over this iteration's finite fitness values (NaN if none)


@dataclass(frozen=True)
class PsoResult:
    best_point: Point
    best_fitness: float
    evaluations: int  # distinct fitness calls
    history: tuple[PsoIteration, ...]
    trials: tuple[Evaluation, ...]
    stop_reason: Literal["iterations", "patience", "time_budget"]


def _check_space(space: Sequence[Dimension]) -> None:
    if not space:
        raise ValueError("the search space needs at least one dimension")
    names = [d.name for d in space]
    if len(set(names)) != len(names):
        raise ValueError(f"dimension names must be unique, got {names}")


def minimise(
    fitness: Callable[[Point], float],
    space: Sequence[Dimension],
    *,
    rng: np.random.Generator,
    options: PsoOptions | None = None,
    initial: Sequence[Mapping[str, float]] = (),
    clock: Callable[[], float] | None = None,
    on_evaluation: Callable[[Evaluation, float], None] | None = None,
) -> PsoResult:
    """Minimise ``fitness`` over ``space``. Non-finite fitness values count as +inf.

    ``initial`` seeds the first particles' positions (e.g. the default hyper-parameters); the rest start
    uniformly at random in the internal coordinates. ``on_evaluation(evaluation, best_so_far)`` is
    called after every particle (a progress bar).
    """
    _check_space(space)
    opts = options or PsoOptions()
    low = np.array([d.to_internal(d.low) for d in space])
    high = np.array([d.to_internal(d.high) for d in space])
    span = high - low
    v_max = opts.v_max_fraction * span
    n, dims = opts.particles, len(space)
    x = low + rng.random((n, dims)) * span
    for i, point in enumerate(initial[:n]):
        x[i] = np.clip([d.to_internal(point[d.name]) for d in space], low, high)
    v = (rng.random((n, dims)) * 2 - 1) * v_max
    pbest_x = x.copy()
    pbest_f = np.full(n, np.inf)
    gbest_x = x[0].copy()
    gbest_f = math.inf
    cache: dict[tuple[float | int, ...], float] = {}
    trials: list[Evaluation] = []
    history: list[PsoIteration] = []
    start = clock() if clock is not None else 0.0
    stop_reason: Literal["iterations", "patience", "time_budget"] = "iterations"
    stale = 0
    for it in range(opts.iterations):
        w = opts.inertia(it)
        if it > 0:
            r1 = rng.random((n, dims))
            r2 = rng.random((n, dims))
            # (eq. 18) v(t+1) = w v(t) + c1 r1 (Pbest - x(t)) + c2 r2 (Gbest - x(t)), then clamped
            v = w * v + opts.cognitive * r1 * (pbest_x - x) + opts.social * r2 * (gbest_x - x)
            v = np.clip(v, -v_max, v_max)
            x = x + v  # (eq. 19) x(t+1) = x(t) + v(t+1)
            out = (x < low) | (x > high)
            v[out] = 0.0
            x = np.clip(x, low, high)
        values: list[float] = []
        before = gbest_f
        for p in range(n):
            if clock is not None and opts.time_budget_s is not None and clock() - start >= opts.time_budget_s:
                stop_reason = "time_budget"
                break
            point = {d.name: d.decode(float(x[p, k])) for k, d in enumerate(space)}
            key = tuple(point.values())
            cached = opts.memoise and key in cache
            if cached:
                f = cache[key]
            else:
                raw = float(fitness(dict(point)))
                f = raw if math.isfinite(raw) else math.inf
                cache[key] = f
            evaluation = Evaluation(it, p, point, f, cached)
            trials.append(evaluation)
            values.append(f)
            if f < pbest_f[p]:
                pbest_f[p] = f
                pbest_x[p] = x[p]
            if f < gbest_f:
                gbest_f = f
                gbest_x = x[p].copy()
            if on_evaluation is not None:
                on_evaluation(evaluation, gbest_f)
        finite = [f for f in values if math.isfinite(f)]
        history.append(PsoIteration(it, w, gbest_f, float(np.mean(finite)) if finite else math.nan))
        if stop_reason == "time_budget":
            break
        stale = stale + 1 if not before - gbest_f > opts.tolerance else 0
        if opts.patience is not None and stale >= opts.patience and it > 0:
            stop_reason = "patience"
            break
    if not trials:
        raise ValueError("the time budget ran out before the first fitness evaluation")
    best = {d.name: d.decode(float(gbest_x[k])) for k, d in enumerate(space)}
    return PsoResult(
        best_point=best,
        best_fitness=gbest_f,
        evaluations=len(cache) if opts.memoise else len(trials),
        history=tuple(history),
        trials=tuple(trials),
        stop_reason=stop_reason,
    )


def random_search(
    fitness: Callable[[Point], float],
    space: Sequence[Dimension],
    *,
    rng: np.random.Generator,
    candidates: int,
    memoise: bool = True,
    on_evaluation: Callable[[Evaluation, float], None] | None = None,
) -> PsoResult:
    """The baseline for PSO: ``candidates`` distinct points drawn uniformly in the internal coordinates.

    With ``memoise``, a point drawn twice (likely with integer dimensions) is redrawn (up to 100 times
    per candidate) so that exactly ``candidates`` fitness calls are made when the space allows it.
    """
    _check_space(space)
    if candidates < 1:
        raise ValueError(f"candidates must be >= 1, got {candidates}")
    low = np.array([d.to_internal(d.low) for d in space])
    high = np.array([d.to_internal(d.high) for d in space])
    seen: set[tuple[float | int, ...]] = set()
    trials: list[Evaluation] = []
    best_point: Point = {}
    best = math.inf
    for k in range(candidates):
        for _ in range(100):
            x = low + rng.random(len(space)) * (high - low)
            point = {d.name: d.decode(float(x[j])) for j, d in enumerate(space)}
            if not memoise or tuple(point.values()) not in seen:
                break
        else:
            break  # the space is exhausted
        seen.add(tuple(point.values()))
        raw = float(fitness(dict(point)))
        f = raw if math.isfinite(raw) else math.inf
        if f < best or not best_point:
            best, best_point = f, point
        evaluation = Evaluation(0, k, point, f, False)
        trials.append(evaluation)
        if on_evaluation is not None:
            on_evaluation(evaluation, best)
    values = [t.fitness for t in trials if math.isfinite(t.fitness)]
    history = (PsoIteration(0, math.nan, best, float(np.mean(values)) if values else math.nan),)
    return PsoResult(best_point, best, len(trials), history, tuple(trials), "iterations")
