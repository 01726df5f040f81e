"""Derived input features: functions of telemetry fields, defined once for training and for the service.

A model's features are recording columns (``err_enu_m_0`` …, docs/design.md §7) or one of `DERIVED`, computed
from such columns by the same scalar function on one telemetry record's floats (`alerting.feature_reader`,
online) and, element by element, on a recording's columns (`Derived.on_arrays`, in `data.load_flights`
for training), so that both give the same bits. They are horizontal magnitudes: a lateral
disturbance may come from any heading, and what brings a runaway closer is how far the commanded tilt and
the disturbance estimate d̂_F have grown, not their direction.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

__all__ = ["DERIVED", "Derived"]


@dataclass(frozen=True)
class Derived:
    """``fn(*inputs)`` of the named input columns, on floats."""

    inputs: tuple[str, ...]
    fn: Callable[..., float]
    description: str

    def on_arrays(self, *columns: np.ndarray) -> np.ndarray:
        """``fn`` element by element (the same bits as online), float64."""
        with np.errstate(invalid="ignore"):  # NaN cells (rows without a value) stay NaN
            return np.frompyfunc(self.fn, len(self.inputs), 1)(*columns).astype(np.float64)


_hypot = math.hypot

DERIVED: Mapping[str, Derived] = MappingProxyType(
    {
        "tilt_cmd_rad": Derived(
            ("euler_cmd_rad_0", "euler_cmd_rad_1"), _hypot, "|(roll, pitch)| commanded, rad (≈ the tilt)"
        ),
        "d_hat_f_h_n": Derived(("d_hat_f_n_0", "d_hat_f_n_1"), _hypot, "horizontal |d̂_F|, N"),
        "err_h_m": Derived(("err_enu_m_0", "err_enu_m_1"), _hypot, "horizontal tracking error, m"),
        "vel_h_mps": Derived(("vel_enu_mps_0", "vel_enu_mps_1"), _hypot, "horizontal speed, m/s"),
    }
)
