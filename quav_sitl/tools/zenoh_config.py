"""How a process joins the zenoh network: `ZenohOptions` (validated) and `build_config` (the zenoh.Config).

See `quav_sitl.tools.zenoh_io` for the stack's use of zenoh; `describe_zenoh_error` is here because
loading a config file is the first place a zenoh error is reported.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import zenoh

MODES: tuple[str, ...] = ("client", "peer", "router")
_ENDPOINT_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*/\S+$")

# zenoh's own retry for links it has opened once (and, in peer mode, for the first connection).
_ZENOH_RETRY_JSON5 = "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}"


@dataclass(frozen=True)
class ZenohOptions:
    """How a process joins the zenoh network; validated on construction.

    Without `config_file`, `connect` and `listen` are applied exactly (an empty `listen` means no
    listener). With `config_file`, the file is loaded first and empty tuples leave its values alone.
    """

    mode: str = "client"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ()
    config_file: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"zenoh mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for field in ("connect", "listen"):
            value = getattr(self, field)
            if isinstance(value, str):
                raise ValueError(f"zenoh {field} must be a sequence of endpoints, got the string {value!r}")
            endpoints = tuple(value)
            for endpoint in endpoints:
                if not isinstance(endpoint, str) or not _ENDPOINT_RE.match(endpoint):
                    raise ValueError(f"zenoh endpoint {endpoint!r} must look like tcp/127.0.0.1:7447")
            object.__setattr__(self, field, endpoints)
        if self.mode == "client" and not self.connect and self.config_file is None:
            raise ValueError("zenoh client mode needs at least one connect endpoint")


def build_config(options: ZenohOptions) -> zenoh.Config:
    """The zenoh configuration for `options`: multicast scouting off, background-friendly retries.

    Client mode: `connect/timeout_ms: 0` so each `zenoh.open` attempt returns at once (`ZenohSession`
    retries), and gossip off. Peer and router modes: `connect/timeout_ms: -1` with
    `connect/exit_on_failure: false`, so zenoh connects in the background, and `scouting/delay: 0` so
    a peer does not wait 500 ms for scouting. These keys, and `connect/retry`, override a config file's.
    Raises ValueError if the config file cannot be loaded.
    """
    if options.config_file is not None:
        try:
            config = zenoh.Config.from_file(options.config_file)
        except (zenoh.ZError, OSError) as exc:
            raise ValueError(
                f"cannot load zenoh config file {options.config_file!r}: {describe_zenoh_error(exc)}"
            ) from None
    else:
        config = zenoh.Config()
    config.insert_json5("mode", json.dumps(options.mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    if options.connect or options.config_file is None:
        config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    if options.listen or options.config_file is None:
        config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
    config.insert_json5("connect/retry", _ZENOH_RETRY_JSON5)
    if options.mode == "client":
        config.insert_json5("connect/timeout_ms", "0")
        config.insert_json5("scouting/gossip/enabled", "false")
    else:
        config.insert_json5("connect/timeout_ms", "-1")
        config.insert_json5("connect/exit_on_failure", "false")
        config.insert_json5("scouting/delay", "0")
    return config


_SOURCE_LOCATION_RE = re.compile(r"\s+at \S+\.rs:\d+\.?")


def describe_zenoh_error(exc: BaseException) -> str:
    """A zenoh error message without its Rust source locations."""
    return _SOURCE_LOCATION_RE.sub("", str(exc)).strip()
