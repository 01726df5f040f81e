"""`TruthEstimator`: the `Estimator` interface fed by ground truth (``--state-source truth``).

The controller shell decodes HIL_STATE_QUATERNION (or ODOMETRY for the precise position), converts it
to ENU/FLU with `quav_sitl.contracts.frames` and calls ``update_truth``. ``update_imu`` only keeps the time
(and
counts bad samples); ``update_gps`` ignores fixes. Non-finite truth is counted and ignored.
"""

from __future__ import annotations

import math

from firmware_bridge.estimation.protocol import GpsInput, ImuInput, StateEstimate
from quav_sitl.contracts.frames import GeoPoint, quat_to_euler
from quav_sitl.lockstep.codec import FIELDS_RESET

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)


class TruthEstimator:
    """Passes ground truth through: the estimate is the last ``update_truth``."""

    name = "truth"

    def __init__(self, *, home: GeoPoint | None = None) -> None:
        self.home = home
        self.reset()

    def reset(self, *, home: GeoPoint | None = None) -> None:
        if home is not None:
            self.home = home
        self.t_us = 0
        self.rejected_imu = 0
        self.rejected_gps = 0
        self.rejected_truth = 0
        self._pos: Vec3 = _ZERO3
        self._vel: Vec3 = _ZERO3
        self._q: Quat = (1.0, 0.0, 0.0, 0.0)
        self._omega: Vec3 = _ZERO3
        self._have = False

    @property
    def initialised(self) -> bool:
        return self._have

    def update_imu(self, sample: ImuInput, dt_s: float) -> None:
        if int(sample.fields_updated) & FIELDS_RESET and self._have:
            self.reset()
        t = sample.time_usec
        if not (0.0 < dt_s < math.inf) or not (isinstance(t, int) or math.isfinite(t)):
            self.rejected_imu += 1
            return
        self.t_us = int(t)

    def update_gps(self, sample: GpsInput) -> None:
        """Truth needs no GPS."""

    def update_truth(self, pos_enu_m: Vec3, vel_enu_mps: Vec3, q_wxyz: Quat, omega_body_rad_s: Vec3) -> None:
        """Ground truth in ENU/FLU (q_wxyz body FLU → world ENU, normalised here)."""
        values = (*pos_enu_m, *vel_enu_mps, *q_wxyz, *omega_body_rad_s)
        if len(values) != 13 or not all(math.isfinite(v) for v in values):
            self.rejected_truth += 1
            return
        w, x, y, z = q_wxyz
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if n < 1e-6:
            self.rejected_truth += 1
            return
        if w < 0.0:
            n = -n
        self._pos = (float(pos_enu_m[0]), float(pos_enu_m[1]), float(pos_enu_m[2]))
        self._vel = (float(vel_enu_mps[0]), float(vel_enu_mps[1]), float(vel_enu_mps[2]))
        self._q = (w / n, x / n, y / n, z / n)
        self._omega = (float(omega_body_rad_s[0]), float(omega_body_rad_s[1]), float(omega_body_rad_s[2]))
        self._have = True

    def estimate(self) -> StateEstimate:
        from firmware_bridge.estimation.navigation import _euler_rates

        euler = quat_to_euler(self._q)
        return StateEstimate(
            t_us=self.t_us,
            pos_enu_m=self._pos,
            vel_enu_mps=self._vel,
            q_wxyz=self._q,
            euler_rad=euler,
            omega_body_rad_s=self._omega,
            euler_rate_rad_s=_euler_rates(euler[0], euler[1], self._omega),
            initialised=self._have,
            attitude_valid=self._have,
            position_valid=self._have,
            rejected_imu=self.rejected_imu,
            rejected_gps=self.rejected_gps + self.rejected_truth,
        )
