"""A noise file (``noise/<name>.toml``) → `NoiseProfile`: sensor noise per sensor."""

from __future__ import annotations

from dataclasses import dataclass

from quav_sitl.contracts.checks import non_negative, positive


@dataclass(frozen=True)
class SensorNoise:
    """White noise plus a first-order Gauss–Markov bias, per axis (the shape of PX4's Gazebo IMU)."""

    noise_density: float  # unit/√Hz; the white noise σ at rate f is noise_density·√f
    bias_random_walk: float  # unit/√s
    bias_correlation_time_s: float
    turn_on_bias_sigma: float  # σ of the bias at start

    def __post_init__(self) -> None:
        non_negative("noise_density", self.noise_density)
        non_negative("bias_random_walk", self.bias_random_walk)
        positive("bias_correlation_time_s", self.bias_correlation_time_s)
        non_negative("turn_on_bias_sigma", self.turn_on_bias_sigma)


@dataclass(frozen=True)
class GpsNoise:
    """GPS position and velocity noise (white, per sample) and a slow position random walk."""

    horizontal_sigma_m: float
    vertical_sigma_m: float
    velocity_sigma_mps: float
    position_random_walk_m_per_sqrt_s: float

    def __post_init__(self) -> None:
        for name in (
            "horizontal_sigma_m",
            "vertical_sigma_m",
            "velocity_sigma_mps",
            "position_random_walk_m_per_sqrt_s",
        ):
            non_negative(name, getattr(self, name))


@dataclass(frozen=True)
class NoiseProfile:
    """Sensor noise for accelerometer (m/s²), gyro (rad/s), magnetometer (gauss), baro (hPa), GPS."""

    name: str
    accel: SensorNoise
    gyro: SensorNoise
    mag: SensorNoise
    baro: SensorNoise
    gps: GpsNoise
    description: str = ""
