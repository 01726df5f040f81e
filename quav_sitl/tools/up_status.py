"""`quav up`'s status table (docs/design.md §9): pure formatting, printed once the stack is ready.

The processes (name, pid, state), the plants' speed and why, then the URLs a user needs: the stack's
zenoh endpoints (and the routers its own meshes with), each vehicle's MAVLink sysid, ground-station URLs
and home, the vehicles its predictor forecasts, how to attach a ground station, `quav alerts`, and how
to stop.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from quav_sitl.tools.options import GCS_PORT, Pacing, home_for_instance, vehicle_id
from quav_sitl.tools.up_plan import CHILD_KINDS, StackConfig

__all__ = ["StatusConfig", "format_status_table"]


class StatusConfig(StackConfig, Protocol):
    """What the table needs of `quav_sitl.tools.up.UpConfig`."""

    @property
    def no_gcs(self) -> bool: ...


def format_status_table(
    config: StatusConfig, rows: Sequence[tuple[str, str, str]], *, speed: Pacing | None = None
) -> str:
    """The table printed once the stack is ready: processes (``rows`` of name, pid, state), then the
    plants' ``speed`` and why (if given), then the URLs a user needs."""
    table = [("PROCESS", "PID", "STATE"), *rows]
    width = [max(len(r[k]) for r in table) for k in range(3)]
    lines = ["quav up: the stack is ready", ""]
    lines += [f"  {r[0]:<{width[0]}}  {r[1]:>{width[1]}}  {r[2]}" for r in table]
    zenoh = ", ".join(config.connect_endpoints)
    if config.router and config.router_connect:
        zenoh += f" (this stack's router, meshed with {', '.join(config.router_connect)})"
    lines.append("")
    if speed is not None:
        lines.append(f"  speed:          {str(speed).removeprefix('speed ')}")
    lines.append(f"  zenoh:          {zenoh}")
    for i in config.instances:
        home = home_for_instance(i)
        urls = ", ".join(config.gcs_urls(i)) or "none (--no-gcs)"
        lines.append(
            f"  {f'vehicle {vehicle_id(i)}:':<16}MAVLink sysid {vehicle_id(i)} to {urls}; "
            f"home {home.lat_deg:.6f}, {home.lon_deg:.6f}"
        )
    if config.predictor:
        serves = config.predictor_serves
        what = f"vehicles {', '.join(map(str, serves))}" if serves else "every vehicle on the zenoh network"
        lines.append(f"  forecasts:      {what} (quav/{{v}}/forecast, quav/{{v}}/alerts)")
    if not config.no_gcs:
        lines.append(
            f"  ground station: QGroundControl listens on udp {GCS_PORT} already; "
            f"mavproxy.py --master=udpin:127.0.0.1:{GCS_PORT}"
        )
    alerts = f"quav alerts --zenoh-connect {config.connect_endpoints[0]}"
    if any(config.zenoh_role_config.file(kind) is not None for kind in CHILD_KINDS):
        alerts += " --zenoh-config FILE (an observer's credentials, e.g. examples/zenoh/acl/observer.json5)"
    lines.append(f"  alerts:         {alerts}")
    lines.append("  stop:           Ctrl-C")
    return "\n".join(lines) + "\n"
