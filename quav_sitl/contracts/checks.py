"""Value checks shared by the parameter dataclasses' ``__post_init__`` (`vehicle`, `gains`, `noise`,
`scenario`): each raises `InvalidValue` naming the key, which `from_mapping` turns into a `ConfigError`
naming the file too (see `quav_sitl.contracts.config`)."""

from __future__ import annotations

from quav_sitl.contracts.config import InvalidValue

Vec3 = tuple[float, float, float]


def positive(key: str, value: float) -> None:
    if not value > 0:
        raise InvalidValue(key, f"must be > 0, got {value!r}")


def non_negative(key: str, value: float) -> None:
    if not value >= 0:
        raise InvalidValue(key, f"must be >= 0, got {value!r}")


def positive_vec(key: str, values: tuple[float, ...]) -> None:
    for i, v in enumerate(values):
        if not v > 0:
            raise InvalidValue(f"{key}[{i}]", f"must be > 0, got {v!r}")


def non_negative_vec(key: str, values: tuple[float, ...]) -> None:
    for i, v in enumerate(values):
        if not v >= 0:
            raise InvalidValue(f"{key}[{i}]", f"must be >= 0, got {v!r}")
