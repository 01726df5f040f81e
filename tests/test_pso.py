"""PSO (eqs. 18–19): finds known minima, respects bounds, integer and log dimensions, stops as told."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from predictor_service.pso import Dimension, PsoOptions, minimise, random_search


def sphere(point: dict) -> float:
    return sum((v - 0.5) ** 2 for v in point.values())


def rastrigin(point: dict) -> float:
    x = np.array([point["x"], point["y"]])
    return float(20 + np.sum(x**2 - 10 * np.cos(2 * np.pi * x)))


@pytest.mark.parametrize("seed", range(3))
def test_sphere_minimum_within_1e_6(seed: int) -> None:
    space = [Dimension(f"x{i}", -10, 10) for i in range(5)]
    result = minimise(
        sphere, space, rng=np.random.default_rng(seed), options=PsoOptions(particles=20, iterations=100)
    )
    assert result.best_fitness < 1e-6
    assert all(abs(v - 0.5) < 1e-3 for v in result.best_point.values())


@pytest.mark.parametrize("seed", range(5))
def test_rastrigin_2d_global_minimum(seed: int) -> None:
    # Tolerance: the global minimum 0 at the origin to within f < 1e-3 and |x| < 1e-2 (the nearest local
    # minima, at |x| ≈ 1, have f ≈ 1).
    space = [Dimension("x", -5.12, 5.12), Dimension("y", -5.12, 5.12)]
    result = minimise(
        rastrigin, space, rng=np.random.default_rng(seed), options=PsoOptions(particles=30, iterations=100)
    )
    assert result.best_fitness < 1e-3
    assert abs(result.best_point["x"]) < 1e-2 and abs(result.best_point["y"]) < 1e-2


def test_bounds_hold_when_the_minimum_lies_outside() -> None:
    space = [
        Dimension("x", 1.0, 2.0),
        Dimension("n", 3, 9, kind="int"),
        Dimension("lr", 1e-4, 1e-1, kind="log"),
    ]
    seen = []

    def f(point: dict) -> float:
        seen.append(point)
        return point["x"] + (point["n"] - 100) ** 2 + point["lr"]

    result = minimise(
        f, space, rng=np.random.default_rng(1), options=PsoOptions(particles=6, iterations=15, memoise=False)
    )
    assert len(seen) == 90
    for point in seen:
        assert 1.0 <= point["x"] <= 2.0
        assert type(point["n"]) is int and 3 <= point["n"] <= 9
        assert 1e-4 <= point["lr"] <= 1e-1
    assert result.best_point["n"] == 9
    assert result.best_point["x"] == pytest.approx(1.0, abs=1e-9)
    assert result.best_point["lr"] == pytest.approx(1e-4, rel=1e-9)


def test_integer_dimension_finds_the_integer_minimum_and_memoises() -> None:
    space = [Dimension("a", 0, 20, kind="int"), Dimension("b", -5, 5, kind="int")]
    calls = []

    def f(point: dict) -> float:
        calls.append(point)
        return (point["a"] - 7) ** 2 + (point["b"] + 2) ** 2

    result = minimise(f, space, rng=np.random.default_rng(0), options=PsoOptions(particles=8, iterations=20))
    assert result.best_point == {"a": 7, "b": -2}
    assert result.best_fitness == 0
    assert result.evaluations == len(calls) == len({tuple(p.values()) for p in calls})
    assert len(result.trials) == 160 and sum(t.cached for t in result.trials) == 160 - len(calls)


def test_log_dimension_searches_in_decades() -> None:
    space = [Dimension("lr", 1e-5, 1e-1, kind="log")]
    result = minimise(
        lambda p: (math.log10(p["lr"]) + 3.5) ** 2, space, rng=np.random.default_rng(3),
        options=PsoOptions(particles=10, iterations=40),
    )  # fmt: skip
    assert result.best_point["lr"] == pytest.approx(10**-3.5, rel=1e-3)


def test_same_seed_same_result_and_inertia_schedule() -> None:
    space = [Dimension("x", -3, 3), Dimension("y", -3, 3)]
    options = PsoOptions(particles=5, iterations=6, inertia_start=0.9, inertia_end=0.4)
    a = minimise(rastrigin, space, rng=np.random.default_rng(42), options=options)
    b = minimise(rastrigin, space, rng=np.random.default_rng(42), options=options)
    assert [t.point for t in a.trials] == [t.point for t in b.trials]
    assert [h.inertia for h in a.history] == pytest.approx([0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
    bests = [h.best_fitness for h in a.history]
    assert bests == sorted(bests, reverse=True)  # the global best never gets worse


def test_patience_stops_early() -> None:
    result = minimise(
        lambda p: 1.0, [Dimension("x", 0, 1)], rng=np.random.default_rng(0),
        options=PsoOptions(particles=3, iterations=50, patience=3),
    )  # fmt: skip
    assert result.stop_reason == "patience"
    assert len(result.history) == 4


def test_time_budget_on_the_callers_clock() -> None:
    now = [0.0]

    def f(point: dict) -> float:
        now[0] += 1.0  # each evaluation "takes" one second
        return point["x"] ** 2

    result = minimise(
        f, [Dimension("x", -1, 1)], rng=np.random.default_rng(0),
        options=PsoOptions(particles=4, iterations=10, time_budget_s=10.0, memoise=False), clock=lambda: now[0],
    )  # fmt: skip
    assert result.stop_reason == "time_budget"
    assert len(result.trials) == 10


def test_non_finite_fitness_counts_as_infinite() -> None:
    result = minimise(
        lambda p: math.nan if p["x"] < 0.5 else p["x"], [Dimension("x", 0, 1)], rng=np.random.default_rng(0),
        options=PsoOptions(particles=6, iterations=10),
    )  # fmt: skip
    assert result.best_point["x"] >= 0.5 and math.isfinite(result.best_fitness)


def test_random_search_makes_exactly_the_candidates_asked_for() -> None:
    space = [Dimension("n", 1, 50, kind="int"), Dimension("lr", 1e-4, 1e-1, kind="log")]
    result = random_search(lambda p: p["n"] * p["lr"], space, rng=np.random.default_rng(0), candidates=17)
    assert result.evaluations == 17 == len({tuple(t.point.values()) for t in result.trials})
    assert result.best_fitness == min(t.fitness for t in result.trials)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"name": "x", "low": 1, "high": 1}, "dimension 'x': need finite low < high, got [1, 1]"),
        (
            {"name": "x", "low": 0, "high": 1, "kind": "log"},
            "dimension 'x': a log dimension needs low > 0, got 0",
        ),
        (
            {"name": "x", "low": 0.5, "high": 2, "kind": "int"},
            "dimension 'x': an int dimension needs integer bounds",
        ),
    ],
)
def test_dimension_validation_messages(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError) as info:
        Dimension(**kwargs)
    assert str(info.value) == message


@settings(max_examples=40, deadline=None)
@given(
    bounds=st.lists(
        st.tuples(st.integers(-50, 50), st.integers(1, 60), st.sampled_from(["float", "int", "log"])),
        min_size=1,
        max_size=4,
    ),
    seed=st.integers(0, 2**16),
)
def test_every_evaluated_point_is_inside_the_bounds(bounds: list, seed: int) -> None:
    space = []
    for k, (low, width, kind) in enumerate(bounds):
        lo = float(abs(low) + 1) if kind == "log" else low
        space.append(Dimension(f"d{k}", lo, lo + width, kind=kind))
    seen: list[dict] = []
    minimise(
        lambda p: seen.append(p) or float(np.sin(sum(p.values()))), space, rng=np.random.default_rng(seed),
        options=PsoOptions(particles=4, iterations=6, memoise=False),
    )  # fmt: skip
    assert len(seen) == 24
    for point in seen:
        for d in space:
            assert d.low <= point[d.name] <= d.high
            assert (type(point[d.name]) is int) == (d.kind == "int")
