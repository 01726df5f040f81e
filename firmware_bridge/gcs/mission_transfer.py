"""The mission protocol's transfer records and the bookkeeping its handlers share (no timing decisions).

`_Upload` and `_Download` are the one transfer in progress; `MissionTransfers` is the base of
`firmware_bridge.gcs.mission.MissionProtocol`: who is busy, how a partner's own transfer ends, committing
a mission, addressing, and the MISSION_ACK / MISSION_COUNT / MISSION_REQUEST_INT replies. It reads and
writes the attributes `MissionProtocol.__init__` sets.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.gcs.mission_items import MISSION, MissionItem

Partner = tuple[int, int]  # (sysid, compid) of the ground station


@dataclass
class _Upload:
    partner: Partner
    count: int
    last_sent_s: float  # when the pending MISSION_REQUEST_INT went out
    items: list[MissionItem] = field(default_factory=list)
    retries: int = 0  # retransmissions of the pending request


@dataclass
class _Download:
    partner: Partner
    items: tuple[MissionItem, ...]  # the mission as it was at MISSION_REQUEST_LIST
    last_recv_s: float
    next_seq: int = 0  # one past the highest item sent

    @property
    def all_sent(self) -> bool:
        return self.next_seq >= len(self.items)


@dataclass
class _Out:
    replies: list[Any] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def result(self) -> tuple[list[Any], list[str]]:
        return self.replies, self.warnings


class MissionTransfers:
    """The shared state and helpers of `MissionProtocol` (a mixin: `MissionProtocol.__init__` sets them)."""

    system_id: int
    component_id: int
    on_mission: Callable[[tuple[MissionItem, ...]], None] | None
    mission: tuple[MissionItem, ...]
    counters: collections.Counter[str]
    _transfer: _Upload | _Download | None
    _last_upload: tuple[Partner, int] | None

    def _addressed_to_us(self, msg: Any) -> bool:
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        return target_system in (0, self.system_id) and target_component in (
            mavlink.MAV_COMP_ID_ALL,
            self.component_id,
            mavlink.MAV_COMP_ID_MISSIONPLANNER,  # PX4 accepts it too (CHECK_SYSID_COMPID_MISSION)
        )

    def _busy_for(self, src: Partner, what: str, mission_type: int, out: _Out) -> bool:
        """True (and DENIED sent) if another partner's transfer runs; a finished download gives way."""
        tr = self._transfer
        if tr is None or tr.partner == src:
            return False
        if isinstance(tr, _Download) and tr.all_sent:
            self._transfer = None  # only its final ACK is missing: done, as PX4 treats it
            self.counters["download_done_without_ack"] += 1
            return False
        self.counters[f"{what}_denied_busy"] += 1
        out.replies.append(self._ack(src, mavlink.MAV_MISSION_DENIED, mission_type))
        kind = "an upload from" if isinstance(tr, _Upload) else "a download to"
        out.warnings.append(f"Mission {what} refused: busy with {kind} {_partner_name(tr.partner)}")
        return True

    def _end_own_transfer(self, out: _Out, *, restart: bool) -> None:
        """The partner starts something new: its own transfer in progress ends (old mission intact)."""
        tr = self._transfer
        self._transfer = None
        self._last_upload = None
        if isinstance(tr, _Upload):
            if restart:
                self.counters["upload_restarted"] += 1
            else:
                self.counters["upload_failed_abandoned"] += 1
                out.warnings.append(f"Mission upload abandoned at item {len(tr.items)} of {tr.count}")
        elif isinstance(tr, _Download):
            self.counters["download_abandoned"] += 1

    def _unknown_type(self, src: Partner, mission_type: int, what: str, out: _Out) -> None:
        self.counters["unsupported_mission_type"] += 1
        out.replies.append(self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mission_type))
        out.warnings.append(f"Mission {what} refused: unsupported mission type {mission_type}")

    def _commit(self, items: tuple[MissionItem, ...]) -> None:
        self.mission = items
        if not items:
            self._last_upload = None
        if self.on_mission is not None:
            self.on_mission(items)

    @staticmethod
    def _ack(dst: Partner, result: int, mission_type: int) -> mavlink.MAVLink_mission_ack_message:
        return mavlink.MAVLink_mission_ack_message(dst[0], dst[1], result, mission_type)

    @staticmethod
    def _count(dst: Partner, count: int, mission_type: int) -> mavlink.MAVLink_mission_count_message:
        return mavlink.MAVLink_mission_count_message(dst[0], dst[1], count, mission_type)

    @staticmethod
    def _request(dst: Partner, seq: int) -> mavlink.MAVLink_mission_request_int_message:
        return mavlink.MAVLink_mission_request_int_message(dst[0], dst[1], seq, MISSION)


def _partner_name(partner: Partner) -> str:
    return f"{partner[0]}/{partner[1]}"
