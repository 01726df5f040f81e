"""State estimation for the flight firmware: pure numerical core, scalar Python (see README.md).

`NavigationEstimator` (``--state-source estimate``): a Mahony attitude filter (gyro + accel + mag, gyro
bias) and a linear Kalman filter for position, velocity and accelerometer bias (GPS + baro + accel).
`TruthEstimator` (``--state-source truth``): the same interface fed with ground truth. Both satisfy
`Estimator`; `make_estimator` builds one by name. `LocalFrame`: the firmware's origin and where a
scenario's references sit in it; `SensorSynthesiser`: the GPS, mag and baro a simulator does not send.
"""

from __future__ import annotations

from firmware_bridge.estimation.attitude import AttitudeParams, MahonyAttitude, attitude_from_accel_mag
from firmware_bridge.estimation.frame import LocalFrame
from firmware_bridge.estimation.navigation import NavigationEstimator, NavigationParams
from firmware_bridge.estimation.position import KalmanPosition, PositionParams
from firmware_bridge.estimation.protocol import (
    Estimator,
    GpsInput,
    ImuInput,
    StateEstimate,
    gps_input_from_message,
    gps_input_from_sample,
    imu_input_from_message,
    imu_input_from_sample,
)
from firmware_bridge.estimation.synthetic import SensorSynthesiser
from firmware_bridge.estimation.truth import TruthEstimator
from quav_sitl.contracts.frames import GeoPoint
from quav_sitl.lockstep.codec import FIELDS_ALL, FIELDS_RESET

STATE_SOURCES = ("estimate", "truth")


def make_estimator(state_source: str, *, home: GeoPoint | None = None) -> Estimator:
    """``estimate`` → `NavigationEstimator`, ``truth`` → `TruthEstimator` (``--state-source``)."""
    if state_source == "estimate":
        return NavigationEstimator(home=home)
    if state_source == "truth":
        return TruthEstimator(home=home)
    raise ValueError(f"unknown state source '{state_source}' (expected one of {', '.join(STATE_SOURCES)})")


__all__ = [
    "FIELDS_ALL",
    "FIELDS_RESET",
    "STATE_SOURCES",
    "AttitudeParams",
    "Estimator",
    "GpsInput",
    "ImuInput",
    "KalmanPosition",
    "LocalFrame",
    "MahonyAttitude",
    "NavigationEstimator",
    "NavigationParams",
    "PositionParams",
    "SensorSynthesiser",
    "StateEstimate",
    "TruthEstimator",
    "attitude_from_accel_mag",
    "gps_input_from_message",
    "gps_input_from_sample",
    "imu_input_from_message",
    "imu_input_from_sample",
    "make_estimator",
]
