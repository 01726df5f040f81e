"""`TruthEstimator`: the `Estimator` interface fed by ground truth (``--state-source truth``).

The controller shell decodes HIL_STATE_QUATERNION (or ODOMETRY for the precise position), converts it
to ENU/FLU with `quav_sitl.contracts.frames` and calls ``update_truth``. ``update_imu`` keeps the time and
the HIL_SENSOR gyro (FRD → FLU), and counts bad samples; ``update_gps`` ignores fixes. Non-finite truth is
counted and ignored.

Body rates come from the gyro (issue 18): a simulator's HIL_STATE_QUATERNION may carry its rates in the
wrong frame (a real one sends FLU), and PX4 never flies on them either. ``update_truth`` takes rates only
when its caller passes them (ODOMETRY's float rates, requested by our firmware); without them (None) the
last gyro sample is the rate.
"""

from __future__ import annotations

import math

from firmware_bridge.estimation.protocol import GpsInput, ImuInput, StateEstimate
from quav_sitl.contracts.frames import GeoPoint, quat_to_euler
from quav_sitl.lockstep.codec import FIELDS_GYRO, FIELDS_RESET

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
        self._gyro: Vec3 | None = None  # the last HIL_SENSOR gyro, FLU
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
        if (int(sample.fields_updated) & FIELDS_GYRO) == FIELDS_GYRO:
            g = (float(sample.xgyro), -float(sample.ygyro), -float(sample.zgyro))  # FRD → FLU
            if all(abs(v) <= 35.0 for v in g):  # also False for NaN
                self._gyro = g
                self._omega = g

    def update_gps(self, sample: GpsInput) -> None:
        """Truth needs no GPS."""

    def update_truth(
        self, pos_enu_m: Vec3, vel_enu_mps: Vec3, q_wxyz: Quat, omega_body_rad_s: Vec3 | None = None
    ) -> None:
        """Ground truth in ENU/FLU (q_wxyz body FLU → world ENU, normalised here); ``omega_body_rad_s``
        None: the rates are the gyro's."""
        omega = omega_body_rad_s if omega_body_rad_s is not None else (self._gyro or self._omega)
        values = (*pos_enu_m, *vel_enu_mps, *q_wxyz, *omega)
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
        self._omega = (float(omega[0]), float(omega[1]), float(omega[2]))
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
