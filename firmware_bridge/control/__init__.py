"""Controllers (SMC, PID, SE(3)), the differentiator and allocation: the pure numerical core.

`make_controller` builds one by name (``smc``, ``pid``, ``se3``) or import path
(``package.module:Class``); every controller satisfies `Controller` (see README.md).
"""

from __future__ import annotations

import importlib
import sys

from firmware_bridge.control.protocol import (
    ControlCommand,
    Controller,
    ReferencePoint,
    VehicleState,
)
from quav_sitl.contracts.params import ControllerGains, FidelityMode, Vehicle

BUILTIN = ("smc", "pid", "se3")


class ControllerSpecError(ValueError):
    """A ``--controller`` value that names no controller."""


def controller_class(spec: str) -> type:
    """The class for ``smc``, ``pid``, ``se3`` or ``package.module:Class``."""
    if spec == "smc":
        from firmware_bridge.control.smc import SlidingModeController

        return SlidingModeController
    if spec == "pid":
        from firmware_bridge.control.pid import CascadedPid

        return CascadedPid
    if spec == "se3":
        from firmware_bridge.control.se3 import GeometricSe3

        return GeometricSe3
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ControllerSpecError(
            f"unknown controller '{spec}' (expected one of {', '.join(BUILTIN)} or package.module:Class)"
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ControllerSpecError(
            f"controller '{spec}': cannot import module '{module_name}': {exc}"
        ) from exc
    cls = getattr(module, attr, None)
    if cls is None:
        raise ControllerSpecError(f"controller '{spec}': module '{module_name}' has no attribute '{attr}'")
    return cls


def make_controller(
    spec: str, *, gains: ControllerGains, vehicle: Vehicle, rate_hz: int, mode: FidelityMode
) -> Controller:
    """Build a controller and check it against the `Controller` Protocol.

    A controller whose code imported the differentiator gets its compiled loop built here
    (`compiled.ensure_compiled`, or loaded from numba's cache), so that its first tick never compiles."""
    cls = controller_class(spec)
    if "firmware_bridge.control.differentiator" in sys.modules:
        from firmware_bridge.control import compiled

        compiled.ensure_compiled()
    try:
        ctrl = cls(gains=gains, vehicle=vehicle, rate_hz=rate_hz, mode=mode)
    except TypeError as exc:
        raise ControllerSpecError(
            f"controller '{spec}' cannot be built as Class(gains=, vehicle=, rate_hz=, mode=): {exc}"
        ) from exc
    if not isinstance(ctrl, Controller):
        raise ControllerSpecError(
            f"controller '{spec}' does not implement reset() and update(state, reference)"
        )
    return ctrl


__all__ = [
    "BUILTIN",
    "ControlCommand",
    "Controller",
    "ControllerSpecError",
    "ReferencePoint",
    "VehicleState",
    "controller_class",
    "make_controller",
]
