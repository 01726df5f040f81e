"""Key names of the QUAV stack on zenoh (docs/design.md §6): `quav/{v}/telemetry`, `.../alive/{component}`.

Pure string work, no zenoh: the key builders, `vehicle_from_key` and the checks the helpers in
`quav_sitl.tools.zenoh_io` apply to every key expression.
"""

from __future__ import annotations

import re

_VEHICLE_KEY_RE = re.compile(r"^quav/([1-9][0-9]*)/[^/]+(?:/[^/]+)*$")
_CHUNK_FORBIDDEN = frozenset("/*$?#")


def telemetry_key(v: int) -> str:
    """`quav/{v}/telemetry`: the controller's telemetry for vehicle `v`."""
    return f"quav/{_checked_vehicle(v)}/telemetry"


def truth_key(v: int) -> str:
    """`quav/{v}/truth`: the plant's true state for vehicle `v`."""
    return f"quav/{_checked_vehicle(v)}/truth"


def forecast_key(v: int) -> str:
    """`quav/{v}/forecast`: the predictor's tracking-error forecast for vehicle `v`."""
    return f"quav/{_checked_vehicle(v)}/forecast"


def alerts_key(v: int) -> str:
    """`quav/{v}/alerts`: the predictor's alerts for vehicle `v`."""
    return f"quav/{_checked_vehicle(v)}/alerts"


def alive_key(v: int, component: str) -> str:
    """`quav/{v}/alive/{component}`: the liveliness token of one process."""
    if not isinstance(component, str) or not component or _CHUNK_FORBIDDEN.intersection(component):
        raise ValueError(f"component must be a non-empty name without / * $ ? #, got {component!r}")
    return f"quav/{_checked_vehicle(v)}/alive/{component}"


def vehicle_from_key(key: str) -> int | None:
    """The vehicle number in `quav/{v}/...`, or None if `key` does not have that form."""
    if not isinstance(key, str):
        return None
    match = _VEHICLE_KEY_RE.match(key)
    return int(match.group(1)) if match else None


def _checked_vehicle(v: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"vehicle must be a positive integer, got {v!r}")
    return v


def _checked_key(key: str) -> str:
    if not isinstance(key, str) or not key or key.startswith("/") or key.endswith("/") or "//" in key:
        raise ValueError(f"zenoh key expression must be non-empty without empty chunks, got {key!r}")
    return key
