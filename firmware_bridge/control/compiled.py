"""Compiled kernels for the controllers' hot loops (numba), each beside its plain-Python reference.

`differentiator_steps` is the sub-step loop of `FiniteTimeDifferentiator.update` (eq. 59): the same
operations in the same order, with libm's ``cbrt`` called as an external symbol (what ``math.cbrt``
calls), so the result is bit for bit the reference's (tests/test_control_differentiator.py). Sixteen
sub-steps of two channels cost ~18 µs a 250 Hz tick in Python, ~4 µs here.

Loaded only when numba imports and ``QUAV_PHYSICS`` is not ``reference`` (the variable that also
selects the plant's path, `quav_sitl.physics.backend`); otherwise `differentiator_steps` is None and
the reference runs.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable

log = logging.getLogger(__name__)

_P97 = 9.0 / 7.0


def _build() -> Callable[..., tuple[float, float, float]] | None:
    if os.environ.get("QUAV_PHYSICS", "") == "reference":
        return None
    try:
        import numba
        from numba import types
    except ImportError:
        return None
    cbrt = types.ExternalFunction("cbrt", types.float64(types.float64))
    p97 = _P97

    @numba.njit(cache=True)
    def steps(
        x1: float, x2: float, x3: float, vi: float, slope: float, n: int, h: float, eps: float, eps2: float,
        k1: float, k2: float,
    ) -> tuple[float, float, float]:  # fmt: skip
        for _ in range(n):
            # (eq. 59): ε³·ẋ3 = −2^{3/5}·4·sig^{1/3}(x1 − v + sig^{9/7}(ε·x2)) − 4·sig^{3/5}(ε²·x3)
            s = eps * x2
            a = x1 - vi + (s**p97 if s >= 0.0 else -((-s) ** p97))
            b = eps2 * x3
            dx3 = k1 * cbrt(a) + k2 * (b**0.6 if b >= 0.0 else -((-b) ** 0.6))
            vi += slope
            x1 += h * x2
            x2 += h * x3
            x3 -= dx3
        return x1, x2, x3

    try:
        steps(0.0, 0.0, 0.0, 0.0, 0.0, 1, 1e-4, 0.04, 0.0016, 1.0, 1.0)  # compile (or load the cache) now
    except Exception as exc:  # a numba that cannot compile here: the reference runs
        log.warning(
            "compiled differentiator unavailable (%s: %s); using the reference", type(exc).__name__, exc
        )
        return None
    return steps


differentiator_steps = _build()
