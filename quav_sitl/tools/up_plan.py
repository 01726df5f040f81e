"""What `quav up` starts: the stack's plan, a pure function of its config (docs/design.md §9).

`plan` turns `quav up`'s validated config into one `ChildSpec` per child process, in the order of the
status table: the router (unless ``--no-router``; meshed with ``--router-connect``'s routers), per
vehicle a plant (``--instance i``, TCP 4560+i), then per vehicle a controller (sysid i+1), then the
predictor (unless ``--no-predictor``; ``--vehicles`` of the stack's own unless ``--predictor-vehicles
all``). A spec is
what to run (``python -m quav_sitl.tools.cli ...``), with what extra environment, and what means ready
(`Readiness`): no processes, no clocks; `quav_sitl.tools.up_supervisor` runs a plan. `START_ORDER` is
the order in which the kinds are started, each group awaited before the next.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

from quav_sitl.tools.options import vehicle_id

__all__ = [
    "CHILD_KINDS",
    "ENDPOINT_RE",
    "START_ORDER",
    "ChildSpec",
    "Readiness",
    "RoleFiles",
    "StackConfig",
    "endpoint_address",
    "plan",
]

CHILD_KINDS = ("router", "plant", "controller", "predictor")
# Started in groups, each group awaited. The predictor (slow to import torch) comes before the plants so
# that it forecasts the whole flight: at --speed max a run starts as soon as its controller connects,
# and the controllers come last.
START_ORDER = ("router", "predictor", "plant", "controller")
ENDPOINT_RE = re.compile(r"^tcp/(?P<host>\[[^\]]+\]|[^:/]+):(?P<port>\d+)$")


class RoleFiles(Protocol):
    """What the plan needs of `quav_sitl.tools.up.ZenohRoleConfig`."""

    @property
    def own_connect(self) -> frozenset[str]: ...

    def file(self, kind: str) -> str | None: ...


class StackConfig(Protocol):
    """What the plan needs of `quav_sitl.tools.up.UpConfig` (validated on construction)."""

    @property
    def scenario(self) -> str: ...
    @property
    def speed(self) -> float | str: ...
    @property
    def state_source(self) -> str: ...
    @property
    def router(self) -> bool: ...
    @property
    def router_connect(self) -> tuple[str, ...]: ...
    @property
    def predictor(self) -> bool: ...
    @property
    def predictor_serves(self) -> tuple[int, ...]: ...
    @property
    def duration_s(self) -> float | None: ...
    @property
    def model(self) -> str | None: ...
    @property
    def log_level(self) -> str: ...
    @property
    def zenoh_role_config(self) -> RoleFiles: ...
    @property
    def instances(self) -> tuple[int, ...]: ...
    @property
    def router_endpoints(self) -> tuple[str, ...]: ...
    @property
    def connect_endpoints(self) -> tuple[str, ...]: ...

    def gcs_urls(self, instance: int) -> tuple[str, ...]: ...


@dataclass(frozen=True)
class Readiness:
    """What means a child is ready: a log line, or a TCP port that accepts connections; and then, if
    given, a zenoh liveliness token that must be alive."""

    line: str | None = None  # a substring of a log line that means ready
    port: tuple[str, int] | None = None  # or a TCP port that accepts connections
    token: str | None = None  # and a zenoh liveliness token that must be alive


@dataclass(frozen=True)
class ChildSpec:
    """One child process to start: its name (the log prefix and the status table's), its kind (one of
    `CHILD_KINDS`), its command line, its environment on top of ours, and its readiness."""

    name: str
    kind: str
    argv: tuple[str, ...]
    readiness: Readiness
    env: Mapping[str, str] = field(default_factory=dict, hash=False)  # added to `quav up`'s own environment


def endpoint_address(endpoint: str) -> tuple[str, int]:
    match = ENDPOINT_RE.match(endpoint)
    if match is None:
        raise ValueError(f"expected tcp/HOST:PORT, got {endpoint!r}")
    return match["host"].strip("[]"), int(match["port"])


def _zenoh_arguments(config: StackConfig, kind: str) -> list[str]:
    """The zenoh flags of a child of ``kind``: its kind's config file, if any; the router listens on
    the stack's endpoints; a client connects to them unless its file names its own."""
    roles = config.zenoh_role_config
    path = roles.file(kind)
    args = [] if path is None else ["--zenoh-config", path]
    if kind == "router":
        listen = [a for endpoint in config.router_endpoints for a in ("--zenoh-listen", endpoint)]
        mesh = [a for endpoint in config.router_connect for a in ("--zenoh-connect", endpoint)]
        return [*args, *listen, *mesh]
    if kind in roles.own_connect:
        return [*args, "--set", "zenoh.connect=[]"]  # with a config file, no endpoints keep the file's
    return [*args, *(a for endpoint in config.connect_endpoints for a in ("--zenoh-connect", endpoint))]


def plan(config: StackConfig) -> list[ChildSpec]:
    """The children of the stack: router, plants, controllers, predictor (started in `START_ORDER`:
    router first, then the predictor, the plants and the controllers)."""
    base = [sys.executable, "-m", "quav_sitl.tools.cli"]
    zenoh_args = {kind: _zenoh_arguments(config, kind) for kind in CHILD_KINDS}
    common = ["--log-level", config.log_level]
    duration = [] if config.duration_s is None else ["--duration", repr(config.duration_s)]
    children: list[ChildSpec] = []
    if config.router:
        address = endpoint_address(config.router_endpoints[0])
        argv = [*base, "router", *zenoh_args["router"], *common]
        children.append(ChildSpec("router", "router", tuple(argv), Readiness(port=address)))
    for i in config.instances:
        argv = [*base, "plant", "--instance", str(i), "--scenario", config.scenario,
                "--speed", str(config.speed), *duration, *zenoh_args["plant"], *common]  # fmt: skip
        children.append(
            ChildSpec(f"plant-{i + 1}", "plant", tuple(argv), Readiness(line="plant listening on tcp"))
        )
    for i in config.instances:
        gcs = [a for url in config.gcs_urls(i) for a in ("--gcs", url)] or ["--no-gcs"]
        argv = [*base, "controller", "--instance", str(i), "--scenario", config.scenario,
                "--state-source", config.state_source, *gcs, *duration, *zenoh_args["controller"],
                *common]  # fmt: skip
        children.append(ChildSpec(
            f"controller-{i + 1}", "controller", tuple(argv),
            Readiness(line="connected to the plant", token=f"quav/{vehicle_id(i)}/alive/controller"),
        ))  # fmt: skip
    if config.predictor:
        model = [] if config.model is None else ["--model", config.model]
        serves = config.predictor_serves
        vehicles = ["--vehicles", ",".join(map(str, serves))] if serves else []
        argv = [*base, "predictor", *model, *vehicles, *zenoh_args["predictor"], *common]
        children.append(ChildSpec("predictor", "predictor", tuple(argv), Readiness(line="serving")))
    return children
