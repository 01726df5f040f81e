"""The finite-time differentiator of eq. 59 (docs/design.md §3 item 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.control.differentiator import FiniteTimeDifferentiator, sig


def _sin(t: float) -> tuple[float, float, float]:
    return math.sin(t), math.cos(t), -math.sin(t)


def _sum(t: float) -> tuple[float, float, float]:
    v = math.sin(t) + 0.5 * math.sin(3 * t + 1) + 0.2 * math.sin(7 * t)
    dv = math.cos(t) + 1.5 * math.cos(3 * t + 1) + 1.4 * math.cos(7 * t)
    ddv = -math.sin(t) - 4.5 * math.sin(3 * t + 1) - 9.8 * math.sin(7 * t)
    return v, dv, ddv


def rms_errors(signal, rate_hz: int, *, t_end_s: float = 12.0, transient_s: float = 2.0, **kw):
    d = FiniteTimeDifferentiator(**kw)
    dt = 1.0 / rate_hz
    e1, e2 = [], []
    for k in range(int(t_end_s * rate_hz)):
        t = k * dt
        v, dv, ddv = signal(t)
        _, x2, x3 = d.update(v, dt)
        if t >= transient_s:
            e1.append(x2 - dv)
            e2.append(x3 - ddv)
    return float(np.sqrt(np.mean(np.square(e1)))), float(np.sqrt(np.mean(np.square(e2))))


# Measured (ε = 40 ms, ramp hold, 0.25 ms sub-steps), after a 2 s transient, over 10 s; the
# limits are the measured value plus about 20 %. See firmware_bridge/control/README.md.
CASES = [
    # signal, rate, rms of v̇ error, rms of v̈ error
    ("sin", 4000, 0.0109, 0.54),
    ("sin", 250, 0.0085, 1.08),
    ("sum", 4000, 0.153, 1.55),
    ("sum", 250, 0.125, 2.32),
]


@pytest.mark.parametrize(("name", "rate_hz", "rms1", "rms2"), CASES)
def test_rms_error_after_transient(name: str, rate_hz: int, rms1: float, rms2: float) -> None:
    got1, got2 = rms_errors(_sin if name == "sin" else _sum, rate_hz)
    assert got1 <= 1.2 * rms1, got1
    assert got2 <= 1.2 * rms2, got2


def test_ramp_hold_beats_staircase_at_250_hz() -> None:
    _, ramp = rms_errors(_sin, 250)
    _, stair = rms_errors(_sin, 250, hold="staircase")
    assert ramp < stair / 5


def test_starts_at_first_sample() -> None:
    """x1(0) = v(0) (docs/design.md §3 item 12): no x3 peak in the hundreds on a signal with v(0) ≠ 0."""
    d = FiniteTimeDifferentiator()
    dt = 1 / 4000
    peak = max(abs(d.update(1.0 + math.sin(k * dt), dt)[2]) for k in range(4000))
    assert peak < 100.0  # what remains is x2(0) = 0 against v̇(0) = 1
    zero_start = FiniteTimeDifferentiator()
    zero_start.reset(0.0)
    peak0 = max(abs(zero_start.update(1.0 + math.sin(k * dt), dt)[2]) for k in range(4000))
    assert peak0 > 500.0  # the paper's zero start: ~800


def test_bounded_under_noise() -> None:
    rng = np.random.default_rng(7)
    d = FiniteTimeDifferentiator()
    dt = 1 / 250
    noise = rng.normal(0.0, 1e-3, 5000)  # 1 mrad on an angle command
    out = np.array([d.update(math.sin(k * dt) + noise[k], dt) for k in range(5000)])
    assert np.all(np.isfinite(out))
    assert np.max(np.abs(out[500:, 1] - np.cos(np.arange(500, 5000) * dt))) < 0.5
    assert np.max(np.abs(out[:, 2])) < 200.0


@settings(max_examples=60, deadline=None)
@given(
    dt_s=st.floats(min_value=1e-5, max_value=0.02),
    amplitude=st.floats(min_value=0.0, max_value=2.0),
    omega=st.floats(min_value=0.0, max_value=20.0),
)
def test_no_nan_at_any_allowed_step(dt_s: float, amplitude: float, omega: float) -> None:
    d = FiniteTimeDifferentiator()
    for k in range(200):
        out = d.update(amplitude * math.sin(omega * k * dt_s) + (1.0 if k % 17 == 0 else 0.0), dt_s)
        assert all(math.isfinite(x) for x in out)
        assert max(abs(x) for x in out) < 1e7


def test_bad_sample_is_ignored() -> None:
    d = FiniteTimeDifferentiator()
    d.update(0.5, 0.001)
    before = d.update(0.5, 0.001)
    assert d.update(float("nan"), 0.001) == before
    assert d.update(0.5, 0.0) == before


def test_sig_preserves_sign() -> None:
    assert sig(-8.0, 1 / 3) == pytest.approx(-2.0)
    assert sig(8.0, 1 / 3) == pytest.approx(2.0)
    assert sig(0.0, 0.6) == 0.0


def test_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match=r"eps_s must be > 0, got 0\.0"):
        FiniteTimeDifferentiator(eps_s=0.0)


@settings(deadline=None, max_examples=60)
@given(
    st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=2, max_size=120),
    st.sampled_from([0.004, 0.00025, 0.001, 0.0037]),
    st.sampled_from([0.04, 0.02, 0.1]),
)
def test_the_compiled_sub_step_loop_is_bit_for_bit_the_reference(
    values: list[float], dt: float, eps: float
) -> None:
    from firmware_bridge.control import compiled

    assert compiled.differentiator_steps is not None, "numba is a dependency: the compiled loop must load"
    fast = FiniteTimeDifferentiator(eps_s=eps, compiled=True)
    slow = FiniteTimeDifferentiator(eps_s=eps, compiled=False)
    for v in values:
        assert repr(fast.update(v, dt)) == repr(slow.update(v, dt))
