"""Compiled kernels for the controllers' hot loops (numba), each beside its plain-Python reference.

`differentiator_steps` is the sub-step loop of `FiniteTimeDifferentiator.update` (eq. 59): the same
operations in the same order, with libm's ``cbrt`` called as an external symbol (what ``math.cbrt``
calls), so the result is bit for bit the reference's (tests/test_control_differentiator.py). Sixteen
sub-steps of two channels cost ~18 µs a 250 Hz tick in Python, ~4 µs here.

Nothing compiles, and numba is not imported, when this module is imported. `ensure_compiled` compiles
the kernel (or loads it from numba's cache, ``__pycache__``) once per process: `quav controller` calls it
as it starts, before it connects to the plant, and `make_controller` calls it when it builds a controller
that imported the differentiator, so that no control tick ever compiles. A call to `differentiator_steps`
before `ensure_compiled` compiles first (a bare `FiniteTimeDifferentiator`, as in the tests).

`ensure_compiled` also compiles `allocation_kernel.python_allocate` (``allocation``), which `Allocator`
uses once it exists.

`differentiator_steps` is None, and the reference runs, when ``QUAV_PHYSICS`` is ``reference`` (the
variable that also selects the plant's path, `quav_sitl.physics.backend`) or numba is not installed,
both read at import; if numba is installed but cannot compile here, `ensure_compiled` says so in a
warning and `differentiator_steps` runs `python_steps`, the same loop in Python (bit for bit the same).
"""

from __future__ import annotations

import builtins
import importlib.util
import logging
import math
import os
import threading
import types
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

_P97 = 9.0 / 7.0
cbrt = math.cbrt  # libm's cbrt; the compiled kernel calls the same symbol (see `_compile`)

StepsFn = Callable[..., tuple[float, float, float]]


def python_steps(
    x1: float, x2: float, x3: float, vi: float, slope: float, n: int, h: float, eps: float, eps2: float,
    k1: float, k2: float,
) -> tuple[float, float, float]:  # fmt: skip
    """The sub-step loop in Python; `_compile` compiles this very code (with ``cbrt`` libm's symbol)."""
    for _ in range(n):
        # (eq. 59): ε³·ẋ3 = −2^{3/5}·4·sig^{1/3}(x1 − v + sig^{9/7}(ε·x2)) − 4·sig^{3/5}(ε²·x3)
        s = eps * x2
        a = x1 - vi + (s**_P97 if s >= 0.0 else -((-s) ** _P97))
        b = eps2 * x3
        dx3 = k1 * cbrt(a) + k2 * (b**0.6 if b >= 0.0 else -((-b) ** 0.6))
        vi += slope
        x1 += h * x2
        x2 += h * x3
        x3 -= dx3
    return x1, x2, x3


def _compile() -> Any:
    """The numba dispatcher of `python_steps`, compiled for floats (or loaded from the cache).

    The kernel is `python_steps`'s code with globals in which ``cbrt`` is libm's symbol for numba. No
    closure on purpose: numba keys a closure's cache entry on its pickled cells, and an
    ``ExternalFunction`` pickles differently in every process, so a closure missed the cache (and added
    a file to ``__pycache__``) on every start."""
    import numba
    from numba import types as nb

    scope = {
        "__name__": __name__,
        "__builtins__": builtins,
        "_P97": _P97,
        "cbrt": nb.ExternalFunction("cbrt", nb.float64(nb.float64)),
    }
    kernel = types.FunctionType(python_steps.__code__, scope, "differentiator_steps")
    dispatcher = numba.njit(cache=True)(kernel)
    dispatcher(0.0, 0.0, 0.0, 0.0, 0.0, 1, 1e-4, 0.04, 0.0016, 1.0, 1.0)  # compile (or load the cache)
    return dispatcher


class _Steps:
    """`differentiator_steps`: the compiled loop once `ensure_compiled` has run; a call before that
    compiles first."""

    __slots__ = ("_fn",)

    def __init__(self) -> None:
        self._fn: StepsFn = self._first

    def __call__(self, *args: Any) -> tuple[float, float, float]:
        """(x1, x2, x3, vi, slope, n, h, eps, eps2, k1, k2) -> (x1, x2, x3), as `python_steps`."""
        return self._fn(*args)

    def _first(self, *args: Any) -> tuple[float, float, float]:
        ensure_compiled()
        return self._fn(*args)


def _wanted() -> str | None:
    """Why the reference runs (None: the compiled loop is wanted). Cheap: numba is only looked up."""
    if os.environ.get("QUAV_PHYSICS", "") == "reference":
        return "QUAV_PHYSICS=reference"
    if importlib.util.find_spec("numba") is None:
        return "numba is not installed"
    return None


_reason = _wanted()
differentiator_steps: _Steps | None = _Steps() if _reason is None else None
dispatcher: Any = None  # the numba dispatcher, once `ensure_compiled` has built it
allocation: Any = None  # `allocation_kernel.python_allocate` compiled, once `ensure_compiled` has built it
_lock = threading.Lock()
_state: str | None = None if _reason is None else f"reference ({_reason})"


def is_compiled() -> bool:
    """Whether `ensure_compiled` has run (or there is nothing to compile)."""
    return _state is not None


def ensure_compiled() -> str:
    """Compile the kernels (or load them from numba's cache) unless done: ``"compiled"`` or
    ``"reference (why)"``. Idempotent and thread-safe; the first call of a process takes up to a few
    seconds (a compile), later ones nothing."""
    global _state, dispatcher, allocation
    if _state is not None:
        return _state
    with _lock:
        if _state is not None:
            return _state
        assert differentiator_steps is not None
        try:
            dispatcher = _compile()
        except Exception as exc:  # a numba that cannot compile here: the same loop in Python
            log.warning(
                "compiled differentiator unavailable (%s: %s); using the reference", type(exc).__name__, exc
            )
            differentiator_steps._fn = python_steps
            _state = f"reference ({type(exc).__name__}: {exc})"
        else:
            differentiator_steps._fn = dispatcher
            _state = "compiled"
            allocation = _compile_allocation()
        return _state


def _compile_allocation() -> Any:
    """The compiled allocation (`allocation_kernel`), or None (then `Allocator` runs its Python loop)."""
    from firmware_bridge.control import allocation_kernel

    try:
        return allocation_kernel.compile_kernel()
    except Exception as exc:  # a numba that cannot compile it: the Python loop, bit for bit the same
        log.warning("compiled allocation unavailable (%s: %s); using Python", type(exc).__name__, exc)
        return None
