"""Texts for the ground station: STATUSTEXT, and the predictor's alerts forwarded as STATUSTEXT.

- `StatusTexts.messages(text, severity)`: the STATUSTEXT messages of one text; one longer than 50
  bytes goes in chunks sharing a MAVLink 2 ``id`` (``chunk_seq`` counting up), a single one has id 0.
- `decode(samples, vehicle=, counters=, warned=)`: the alerts for this vehicle among the samples of a
  ``quav/{v}/alerts`` subscriber; a malformed payload is skipped, counted and logged once.
- `as_text(alert)`: the alert's STATUSTEXT and severity.

No sockets and no clock: the caller sends the messages.
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Iterable, Iterator
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from quav_sitl.contracts import schema

log = logging.getLogger("quav.controller.gcs")

STATUSTEXT_LEN = 50
SEVERITY = {
    "emergency": mavlink.MAV_SEVERITY_EMERGENCY,
    "critical": mavlink.MAV_SEVERITY_CRITICAL,
    "warning": mavlink.MAV_SEVERITY_WARNING,
    "notice": mavlink.MAV_SEVERITY_NOTICE,
    "info": mavlink.MAV_SEVERITY_INFO,
}


class StatusTexts:
    """STATUSTEXT messages; holds the id of the last chunked text (1..65535, then 1 again)."""

    def __init__(self) -> None:
        self.last_id = 0

    def messages(self, text: str, severity: str) -> list[Any]:
        """STATUSTEXT; a text longer than 50 characters goes in chunks (MAVLink 2 id/chunk_seq)."""
        data = text.encode("utf-8", "replace")
        chunks = [data[i : i + STATUSTEXT_LEN] for i in range(0, max(len(data), 1), STATUSTEXT_LEN)]
        text_id = 0
        if len(chunks) > 1:
            self.last_id = self.last_id % 65535 + 1
            text_id = self.last_id
        return [
            mavlink.MAVLink_statustext_message(
                SEVERITY.get(severity, mavlink.MAV_SEVERITY_INFO), chunk, text_id, k
            )
            for k, chunk in enumerate(chunks)
        ]


def decode(
    samples: Iterable[Any], *, vehicle: int, counters: collections.Counter[str], warned: set[str]
) -> Iterator[schema.Alert]:
    """The alerts for ``vehicle`` among zenoh samples, one by one as they are decoded; malformed ones
    count as ``alerts_malformed`` (logged once: ``warned`` holds what has been)."""
    for sample in samples:
        try:
            alert = schema.decode(sample.payload.to_bytes(), schema.Alert)
        except schema.SchemaError as exc:
            counters["alerts_malformed"] += 1
            if "alerts_malformed" not in warned:
                warned.add("alerts_malformed")
                log.warning("malformed alert payload skipped (%s); further ones are only counted", exc)
            continue
        if alert.vehicle == vehicle:
            yield alert


def as_text(alert: schema.Alert) -> tuple[str, str]:
    """(text, severity) of the STATUSTEXT that forwards ``alert``."""
    severity = {"warning": "warning", "critical": "critical"}.get(alert.level, "info")
    return f"Predictor: {alert.message}", severity
