"""Ground-station endpoint URLs, as pymavlink's ``mavutil.mavlink_connection`` spells them.

A contract of `quav controller` (``--gcs``) that `quav up` checks before it starts anything; the
endpoints themselves are `firmware_bridge.gcs.link`'s.
"""

from __future__ import annotations

from dataclasses import dataclass


class UrlError(ValueError):
    """A ground-station URL that names no endpoint."""


@dataclass(frozen=True)
class Url:
    kind: str  # udpout, udpin, tcp, tcpin
    host: str
    port: int

    @staticmethod
    def parse(text: str) -> Url:
        kind, _, rest = text.partition(":")
        host, _, port_text = rest.rpartition(":")
        kind = {"udp": "udpin"}.get(kind, kind)
        if kind not in ("udpout", "udpin", "tcp", "tcpin") or not host or not port_text.isdigit():
            raise UrlError(
                f"ground-station URL '{text}': expected udpout:HOST:PORT, udpin:HOST:PORT, "
                "tcp:HOST:PORT or tcpin:HOST:PORT"
            )
        port = int(port_text)
        if not 0 < port < 65536:
            raise UrlError(f"ground-station URL '{text}': port {port} is not in 1..65535")
        return Url(kind, host, port)

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"
