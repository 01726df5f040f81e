"""Which implementation a `Plant` runs: the compiled kernels (numba) or the pure-Python reference.

``Plant(setup, backend=...)`` or, when that is not given, the environment variable ``QUAV_PHYSICS``:

- ``auto`` (the default): ``compiled`` when `quav_sitl.physics.compiled` imports (numba is installed and
  can cache), else ``reference`` with one warning in the log;
- ``compiled``: the numba kernels (`compiled.py`); an error when they cannot be imported;
- ``reference``: the pure-Python path (`reference.py`'s generated code, held bit for bit to `dynamics.py`).

Both give the same trajectory bit for bit (tests/test_physics_compiled.py), so the choice changes the
speed, never a result. Processes started by the stack inherit ``QUAV_PHYSICS``.
"""

from __future__ import annotations

import functools
import importlib
import logging
import os
import time
from collections.abc import Callable
from types import ModuleType
from typing import Literal, TypeVar

ENV = "QUAV_PHYSICS"
Backend = Literal["compiled", "reference"]
CHOICES = ("auto", "compiled", "reference")

log = logging.getLogger(__name__)
T = TypeVar("T")


@functools.cache
def _load() -> tuple[ModuleType | None, str]:
    """The compiled module, or None and why not (imported once per process)."""
    try:
        return importlib.import_module("quav_sitl.physics.compiled"), ""
    except Exception as exc:  # ImportError, or numba's RuntimeError when no cache directory is writable
        reason = f"{type(exc).__name__}: {exc}"
        log.warning("compiled physics unavailable (%s); using the pure-Python reference", reason)
        return None, reason


def resolve(requested: str | None = None) -> tuple[Backend, ModuleType | None]:
    """(backend, compiled module or None) for ``requested`` (None: ``$QUAV_PHYSICS``, default auto)."""
    source = "backend" if requested is not None else ENV
    choice = requested if requested is not None else os.environ.get(ENV, "") or "auto"
    if choice not in CHOICES:
        raise ValueError(f"{source} must be one of 'auto', 'compiled', 'reference', got {choice!r}")
    if choice == "reference":
        return "reference", None
    module, reason = _load()
    if module is None:
        if choice == "compiled":
            raise RuntimeError(f"{source} 'compiled' needs numba: {reason}")
        return "reference", None
    return "compiled", module


def load_kernels_logged(logger: logging.Logger, build: Callable[[], T]) -> T:
    """``build()`` (which makes a `Plant`: it loads the compiled kernels from numba's cache, or compiles
    them on a first start, for several seconds) between two log lines, so that a first start is never
    silent; just ``build()`` once the kernels are loaded in this process, or on the reference path."""
    _, kernels = resolve()
    if kernels is None or kernels.advance.signatures:  # the reference, or loaded in this process already
        return build()
    logger.info("loading the plant's kernels (a first start compiles them: several seconds)")
    started = time.monotonic()
    built = build()
    how = how_loaded(kernels.advance, kernels.sense)
    logger.info("plant's kernels ready in %.2f s (%s)", time.monotonic() - started, how)
    return built


def how_loaded(*dispatchers: object) -> str:
    """``"compiled"`` if numba compiled any of these dispatchers in this process (its cache had no entry
    for this CPU and these sources), else ``"from numba's cache"``: said after the fact, from numba's
    own counts, for the log lines of every process that loads kernels."""
    compiled = any(getattr(getattr(d, "stats", None), "cache_misses", None) for d in dispatchers)
    return "compiled" if compiled else "from numba's cache"


def compiled_available() -> bool:
    """True when the compiled kernels can be used in this process."""
    return _load()[0] is not None
