"""The stack's two run-wide choices as string enums: a scenario's fidelity and a controller's state."""

from __future__ import annotations

import enum


class FidelityMode(enum.StrEnum):
    """A scenario's fidelity (docs/design.md §4); equal to its string (``FidelityMode.PAPER == "paper"``)."""

    PAPER = "paper"  # ideal wrench, the exact state handed to the controller
    REALISTIC = "realistic"  # rotors, sensors, the estimator, MAVLink in between


class StateSource(enum.StrEnum):
    """What a realistic-mode controller flies on: the estimator's output or the plant's truth."""

    ESTIMATE = "estimate"  # the estimator on HIL_SENSOR / HIL_GPS
    TRUTH = "truth"  # the plant's truth (ODOMETRY, or the exact state in process)
