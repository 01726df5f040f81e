"""The vehicle side of the MAVLink mission protocol (https://mavlink.io/en/services/mission.html).

Pure logic: `MissionProtocol.handle(msg, now_s=...)` takes one decoded pymavlink message and returns the
replies (pymavlink message objects, for the caller to send) and warnings (for the caller to send as
STATUSTEXT); `poll(now_s=...)` drives the retransmission timer. No sockets and no clock: ``now_s`` is the
caller's monotonic wall time (docs/design.md §2: the peer is a wall-clock ground station).

What a ground station sees, following PX4's ``mavlink_mission.cpp``:

- Upload: MISSION_COUNT → the vehicle asks for every item in order with MISSION_REQUEST_INT (always the
  _INT request), takes MISSION_ITEM_INT or the legacy MISSION_ITEM (float degrees) as the answer, and
  after the last item answers MISSION_ACK(ACCEPTED); only then does the new mission replace the old
  one (PX4's second dataman slot). A repeat of the previous item is ignored and the expected item asked
  for again; any other sequence number, an unsupported command (NAV_WAYPOINT, NAV_RETURN_TO_LAUNCH,
  NAV_LAND and NAV_TAKEOFF are supported), an unsupported frame, an invalid position or too many items
  end the transfer with the matching MAV_MISSION_RESULT and a warning; the old mission stays. A
  request unanswered for ``timeout_s`` is sent again; after ``max_retries`` the transfer ends with
  MISSION_ACK(OPERATION_CANCELLED). MISSION_COUNT 0 clears the mission. A new MISSION_COUNT from the
  same partner restarts the upload; a MISSION_ACK that is not ACCEPTED from the partner cancels it.
- Download: MISSION_REQUEST_LIST → MISSION_COUNT; MISSION_REQUEST_INT → MISSION_ITEM_INT and the legacy
  MISSION_REQUEST → MISSION_ITEM (as the message definition and PX4 do); a sequence number out of range
  → MISSION_ACK(INVALID_SEQUENCE); the ground station's MISSION_ACK ends it. The download is served
  from a snapshot of the mission taken at MISSION_REQUEST_LIST.
- One transfer at a time: while an upload or a download runs, MISSION_COUNT, MISSION_REQUEST_LIST and
  MISSION_CLEAR_ALL from another partner (sysid, compid) get MISSION_ACK(DENIED). A download whose
  items have all been sent (only its final ACK missing, e.g. lost) no longer blocks anyone, as in PX4.
  A download partner that stays silent for ``timeout_s * (max_retries + 1)`` is dropped.
- Fence and rally points are not supported, but QGroundControl asks for them on every connection and
  uploads them (empty) with every plan: REQUEST_LIST → MISSION_COUNT 0, an upload of 0 items →
  ACCEPTED, of more → UNSUPPORTED, CLEAR_ALL → ACCEPTED. These answers need no transfer state, so they
  are given at any time. Every reply carries the mission_type it answers.
- MISSION_CLEAR_ALL (MISSION or ALL) → empty mission, MISSION_ACK(ACCEPTED). MISSION_SET_CURRENT → the
  ``on_set_current`` callback; out of range or refused → a warning only (PX4 sends a STATUSTEXT).
- Addressing: a message counts if its target_system is ours or 0 (broadcast; PX4 wants its own) and its
  target_component is 0 (MAV_COMP_ID_ALL), ours, or MAV_COMP_ID_MISSIONPLANNER (as PX4); messages to
  anyone else are ignored. Replies go to the sender's (sysid, compid).

Items: take-off and land with x = y = 0 (or INT32_MAX, MAVLink's "unset" for int fields) or NaN latitude
and longitude mean "at the current position" (NaN in `MissionItem`); a waypoint needs a position (0, 0 is
one for a waypoint, as in PX4). Parameters 1-4 are kept as received. NAV_RETURN_TO_LAUNCH has no
position; PX4 takes it only in MAV_FRAME_MISSION, this module also in the global frames
(pymavlink/MAVProxy waypoint files often carry it in frame 0 or 3). A downloaded item's frame is the one
received, written as PX4 writes it: the _INT frame (5, 6) in MISSION_ITEM_INT, the float frame (0, 3) in
MISSION_ITEM, so that MAVSDK, which reads only GLOBAL_RELATIVE_ALT_INT, can download a mission that
QGroundControl uploaded in GLOBAL_RELATIVE_ALT.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
ALL = mavlink.MAV_MISSION_TYPE_ALL
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally", ALL: "all"}

CMD_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT  # 16
CMD_RTL = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
CMD_LAND = mavlink.MAV_CMD_NAV_LAND  # 21
CMD_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF  # 22
SUPPORTED_COMMANDS = frozenset({CMD_WAYPOINT, CMD_RTL, CMD_LAND, CMD_TAKEOFF})
HERE_COMMANDS = frozenset({CMD_LAND, CMD_TAKEOFF})  # may leave the position to the vehicle

FRAME_MISSION = mavlink.MAV_FRAME_MISSION  # 2: no position (RTL)
GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,  # 0
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,  # 3
        mavlink.MAV_FRAME_GLOBAL_INT,  # 5
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,  # 6
    }
)
SUPPORTED_FRAMES = GLOBAL_FRAMES | {FRAME_MISSION}
RELATIVE_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)
# how a frame is written in a downloaded MISSION_ITEM_INT / MISSION_ITEM (PX4's format_mavlink_mission_item)
_INT_FRAME = {0: 5, 3: 6, 5: 5, 6: 6, 2: 2}
_FLOAT_FRAME = {0: 0, 3: 3, 5: 0, 6: 3, 2: 2}

INT32_MAX = 2**31 - 1
DEG_E7 = 1e7

# MAV_MISSION_RESULT value -> "unsupported_frame", ... (the counters' suffixes)
RESULT_NAMES = {
    value: entry.name.removeprefix("MAV_MISSION_").lower()
    for value, entry in mavlink.enums["MAV_MISSION_RESULT"].items()
    if entry.name != "MAV_MISSION_RESULT_ENUM_END"
}


def _result_name(result: int) -> str:
    return RESULT_NAMES.get(result, str(result))


def _type_name(mission_type: int) -> str:
    return TYPE_NAMES.get(mission_type, f"type {mission_type}")


class MissionItemRejected(ValueError):
    """A mission item the vehicle cannot fly; ``result`` is the MAV_MISSION_RESULT to answer with."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result
        self.reason = reason


@dataclass(frozen=True)
class MissionItem:
    """One accepted mission item, in degrees and metres (lat/lon NaN: no position, or "here")."""

    seq: int
    command: int  # MAV_CMD_NAV_WAYPOINT (16), NAV_RETURN_TO_LAUNCH (20), NAV_LAND (21), NAV_TAKEOFF (22)
    frame: int  # as received
    lat_deg: float  # NaN: no position (RTL), or "at the current position" (take-off, land)
    lon_deg: float
    alt_m: float  # as sent: above home if relative_alt, else AMSL
    relative_alt: bool  # True for GLOBAL_RELATIVE_ALT(_INT)
    param1: float
    param2: float
    param3: float
    param4: float  # yaw, deg (NaN: keep)
    autocontinue: bool

    @property
    def has_position(self) -> bool:
        return not (math.isnan(self.lat_deg) or math.isnan(self.lon_deg))

    @classmethod
    def from_message(cls, msg: Any) -> MissionItem:
        """Parse a MISSION_ITEM_INT (x, y in degE7) or a legacy MISSION_ITEM (x, y in degrees).

        Raises `MissionItemRejected` with the MAV_MISSION_RESULT for what PX4 would refuse.
        """
        is_int = msg.get_type() == "MISSION_ITEM_INT"
        seq, frame, command = int(msg.seq), int(msg.frame), int(msg.command)
        if frame not in SUPPORTED_FRAMES:
            raise MissionItemRejected(mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"has unsupported frame {frame}")
        if command not in SUPPORTED_COMMANDS:
            raise MissionItemRejected(mavlink.MAV_MISSION_UNSUPPORTED, f"has unsupported command {command}")
        alt_m = float(msg.z)
        lat_deg = lon_deg = math.nan
        if command != CMD_RTL:
            if frame == FRAME_MISSION:
                raise MissionItemRejected(
                    mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                    f"has frame {frame} but command {command} needs a position",
                )
            x, y = msg.x, msg.y
            if is_int:
                here = (x == 0 and y == 0) or (x == INT32_MAX and y == INT32_MAX)
                lat, lon = x / DEG_E7, y / DEG_E7
            else:
                here = (x == 0 and y == 0) or (math.isnan(x) and math.isnan(y))
                lat, lon = float(x), float(y)
            if not (here and command in HERE_COMMANDS):
                if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
                    raise MissionItemRejected(
                        mavlink.MAV_MISSION_INVALID_PARAM5_X, f"has invalid latitude {lat}"
                    )
                if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
                    raise MissionItemRejected(
                        mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"has invalid longitude {lon}"
                    )
                lat_deg, lon_deg = lat, lon
            if not math.isfinite(alt_m):
                raise MissionItemRejected(mavlink.MAV_MISSION_INVALID_PARAM7, f"has invalid altitude {alt_m}")
        return cls(
            seq=seq,
            command=command,
            frame=frame,
            lat_deg=lat_deg,
            lon_deg=lon_deg,
            alt_m=alt_m,
            relative_alt=frame in RELATIVE_FRAMES,
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            autocontinue=bool(msg.autocontinue),
        )

    def to_message(
        self, target_system: int, target_component: int
    ) -> mavlink.MAVLink_mission_item_int_message:
        """This item as a MISSION_ITEM_INT for a download (x, y in degE7; 0, 0 without a position)."""
        x, y = (round(self.lat_deg * DEG_E7), round(self.lon_deg * DEG_E7)) if self.has_position else (0, 0)
        return self._message(
            mavlink.MAVLink_mission_item_int_message, _INT_FRAME, target_system, target_component, x, y
        )

    def to_legacy_message(
        self, target_system: int, target_component: int
    ) -> mavlink.MAVLink_mission_item_message:
        """This item as a legacy MISSION_ITEM (x, y in float degrees), the answer to MISSION_REQUEST."""
        x, y = (self.lat_deg, self.lon_deg) if self.has_position else (0.0, 0.0)
        return self._message(
            mavlink.MAVLink_mission_item_message, _FLOAT_FRAME, target_system, target_component, x, y
        )

    def _message(
        self, cls: Any, frames: Mapping[int, int], target_system: int, target_component: int, x: Any, y: Any
    ) -> Any:
        return cls(
            target_system, target_component, self.seq, frames[self.frame], self.command, 0,
            int(self.autocontinue), self.param1, self.param2, self.param3, self.param4, x, y, self.alt_m,
            MISSION,
        )  # fmt: skip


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


class MissionProtocol:
    """The mission microservice of one vehicle (system ``system_id``, component ``component_id``)."""

    def __init__(
        self,
        *,
        system_id: int,
        component_id: int = 1,
        max_items: int = 500,
        timeout_s: float = 1.0,
        max_retries: int = 5,
        on_mission: Callable[[tuple[MissionItem, ...]], None] | None = None,
        on_set_current: Callable[[int], bool] | None = None,
    ) -> None:
        if not 1 <= system_id <= 255:
            raise ValueError(f"system_id must be in 1..255, got {system_id}")
        if not 1 <= component_id <= 255:
            raise ValueError(f"component_id must be in 1..255, got {component_id}")
        if not 0 <= max_items <= 65535:
            raise ValueError(f"max_items must be in 0..65535, got {max_items}")
        if not timeout_s > 0.0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        if max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        self.system_id = system_id
        self.component_id = component_id
        self.max_items = max_items
        self.timeout_s = timeout_s
        self.max_retries = max_retries
        self.on_mission = on_mission
        self.on_set_current = on_set_current
        self.mission: tuple[MissionItem, ...] = ()
        self.counters: collections.Counter[str] = collections.Counter()
        self._transfer: _Upload | _Download | None = None
        self._last_upload: tuple[Partner, int] | None = None  # (partner, count) of the last upload accepted
        self._handlers: dict[str, Callable[[Any, Partner, float, _Out], None]] = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear_all,
            "MISSION_SET_CURRENT": self._on_set_current,
        }

    @property
    def busy(self) -> bool:
        """True while an upload or a download is in progress."""
        return self._transfer is not None

    # ------------------------------------------------------------------------------------ entry points

    def handle(self, msg: Any, *, now_s: float) -> tuple[list[Any], list[str]]:
        """Answer one received message; messages of other protocols or for other targets give nothing."""
        get_type = getattr(msg, "get_type", None)
        handler = self._handlers.get(get_type()) if callable(get_type) else None
        if handler is None:
            return [], []
        if not self._addressed_to_us(msg):
            self.counters["ignored_other_target"] += 1
            return [], []
        out = _Out()
        handler(msg, (msg.get_srcSystem(), msg.get_srcComponent()), now_s, out)
        return out.result()

    def poll(self, *, now_s: float) -> tuple[list[Any], list[str]]:
        """Retransmit an unanswered request after ``timeout_s``; give up after ``max_retries``."""
        out = _Out()
        tr = self._transfer
        if isinstance(tr, _Upload) and now_s - tr.last_sent_s >= self.timeout_s:
            seq = len(tr.items)
            if tr.retries < self.max_retries:
                tr.retries += 1
                tr.last_sent_s = now_s
                self.counters["retransmit"] += 1
                out.replies.append(self._request(tr.partner, seq))
            else:
                self._transfer = None
                self.counters["upload_failed_timeout"] += 1
                out.replies.append(self._ack(tr.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED, MISSION))
                out.warnings.append(
                    f"Mission upload failed: no answer for item {seq} after {tr.retries} retries"
                )
        elif isinstance(tr, _Download) and now_s - tr.last_recv_s >= self.timeout_s * (self.max_retries + 1):
            self._transfer = None
            if tr.all_sent:
                self.counters["download_done_without_ack"] += 1
            else:
                self.counters["download_failed_timeout"] += 1
                out.warnings.append(
                    f"Mission download abandoned: {_partner_name(tr.partner)} stopped at item {tr.next_seq}"
                )
        return out.result()

    # ---------------------------------------------------------------------------------------- upload

    def _on_count(self, msg: Any, src: Partner, now_s: float, out: _Out) -> None:
        mission_type, count = int(msg.mission_type), int(msg.count)
        if mission_type in (FENCE, RALLY):
            if count == 0:
                self.counters[f"upload_empty_{_type_name(mission_type)}"] += 1
                out.replies.append(self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mission_type))
            else:
                self.counters["upload_failed_unsupported_type"] += 1
                out.replies.append(self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mission_type))
                out.warnings.append(f"Mission upload failed: {_type_name(mission_type)} is not supported")
            return
        if mission_type != MISSION:
            self._unknown_type(src, mission_type, "upload", out)
            return
        if self._busy_for(src, "upload", mission_type, out):
            return
        self._end_own_transfer(out, restart=True)
        if count > self.max_items:
            self.counters["upload_failed_no_space"] += 1
            out.replies.append(self._ack(src, mavlink.MAV_MISSION_NO_SPACE, MISSION))
            out.warnings.append(
                f"Mission upload failed: {count} items, the vehicle takes at most {self.max_items}"
            )
            return
        if count == 0:
            self.counters["upload_empty_mission"] += 1
            self._commit(())
            out.replies.append(self._ack(src, mavlink.MAV_MISSION_ACCEPTED, MISSION))
            return
        self._transfer = _Upload(partner=src, count=count, last_sent_s=now_s)
        out.replies.append(self._request(src, 0))

    def _on_item(self, msg: Any, src: Partner, now_s: float, out: _Out) -> None:
        seq, mission_type = int(msg.seq), int(msg.mission_type)
        up = self._transfer
        if not isinstance(up, _Upload) or up.partner != src:
            if up is None and mission_type == MISSION and self._last_upload == (src, seq + 1):
                # the last item again: the ground station missed our ACK (PX4 answers it again)
                self.counters["upload_ack_resent"] += 1
                out.replies.append(self._ack(src, mavlink.MAV_MISSION_ACCEPTED, MISSION))
            else:
                self.counters["ignored_item_no_transfer" if up is None else "ignored_item_other_partner"] += 1
            return
        if mission_type != MISSION:
            self.counters["ignored_item_wrong_type"] += 1
            return
        expected = len(up.items)
        if seq != expected:
            if seq == expected - 1:
                self.counters["duplicate_item"] += 1
                up.last_sent_s = now_s
                out.replies.append(self._request(src, expected))
            else:
                self._fail_upload(
                    mavlink.MAV_MISSION_INVALID_SEQUENCE, f"expected item {expected}, got item {seq}", out
                )
            return
        try:
            item = MissionItem.from_message(msg)
        except MissionItemRejected as e:
            self._fail_upload(e.result, f"item {seq} {e.reason}", out)
            return
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            up.last_sent_s = now_s
            out.replies.append(self._request(src, len(up.items)))
            return
        self._transfer = None
        self.counters["upload_ok"] += 1
        self._commit(tuple(up.items))
        self._last_upload = (src, up.count)
        out.replies.append(self._ack(src, mavlink.MAV_MISSION_ACCEPTED, MISSION))

    def _fail_upload(self, result: int, reason: str, out: _Out) -> None:
        up = self._transfer
        assert isinstance(up, _Upload)
        self._transfer = None
        self.counters[f"upload_failed_{_result_name(result)}"] += 1
        out.replies.append(self._ack(up.partner, result, MISSION))
        out.warnings.append(f"Mission upload failed: {reason}")

    # -------------------------------------------------------------------------------------- download

    def _on_request_list(self, msg: Any, src: Partner, now_s: float, out: _Out) -> None:
        mission_type = int(msg.mission_type)
        if mission_type in (FENCE, RALLY):
            self.counters[f"download_empty_{_type_name(mission_type)}"] += 1
            out.replies.append(self._count(src, 0, mission_type))
            return
        if mission_type != MISSION:
            self._unknown_type(src, mission_type, "download", out)
            return
        if self._busy_for(src, "download", mission_type, out):
            return
        self._end_own_transfer(out, restart=False)
        self.counters["download"] += 1
        if self.mission:
            self._transfer = _Download(partner=src, items=self.mission, last_recv_s=now_s)
        out.replies.append(self._count(src, len(self.mission), MISSION))

    def _on_request(self, msg: Any, src: Partner, now_s: float, out: _Out) -> None:
        seq, mission_type = int(msg.seq), int(msg.mission_type)
        if mission_type not in (MISSION, FENCE, RALLY):
            self._unknown_type(src, mission_type, "download", out)
            return
        tr = self._transfer
        dl = tr if isinstance(tr, _Download) and tr.partner == src and mission_type == MISSION else None
        # a request outside a download (after a lost MISSION_COUNT, or from a bystander) is answered from
        # the current mission: it changes nothing, and the mission cannot change under a running download
        items = dl.items if dl is not None else self.mission if mission_type == MISSION else ()
        if not 0 <= seq < len(items):
            if dl is not None:
                self._transfer = None
            self.counters["download_failed_invalid_sequence"] += 1
            out.replies.append(self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type))
            what = _type_name(mission_type)
            out.warnings.append(f"Mission download failed: item {seq} requested, the {what} has {len(items)}")
            return
        if dl is not None:
            dl.last_recv_s = now_s
            dl.next_seq = max(dl.next_seq, seq + 1)
        self.counters["download_item"] += 1
        item = items[seq]
        legacy = msg.get_type() == "MISSION_REQUEST"
        out.replies.append(item.to_legacy_message(*src) if legacy else item.to_message(*src))

    def _on_ack(self, msg: Any, src: Partner, now_s: float, out: _Out) -> None:
        result, mission_type = int(msg.type), int(msg.mission_type)
        tr = self._transfer
        if tr is None or tr.partner != src or mission_type != MISSION:
            self.counters["ack_consumed"] += 1
        elif isinstance(tr, _Download):
            self._transfer = None
            self.counters[
                "download_ok" if result == mavlink.MAV_MISSION_ACCEPTED else "download_failed_by_gcs"
            ] += 1
        elif result == mavlink.MAV_MISSION_ACCEPTED:
            self.counters["ack_consumed"] += 1  # an ACCEPTED in the middle of an upload means nothing
        else:
            self._transfer = None
            self.counters["upload_failed_cancelled_by_gcs"] += 1
            out.warnings.append(f"Mission upload cancelled by the ground station ({_result_name(result)})")

    # ------------------------------------------------------------------------------- clear, set current

    def _on_clear_all(self, msg: Any, src: Partner, now_s: float, out: _Out) -> None:
        mission_type = int(msg.mission_type)
        if mission_type in (FENCE, RALLY):
            self.counters[f"clear_{_type_name(mission_type)}"] += 1
            out.replies.append(self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mission_type))
            return
        if mission_type not in (MISSION, ALL):
            self._unknown_type(src, mission_type, "clear", out)
            return
        if self._busy_for(src, "clear", mission_type, out):
            return
        self._end_own_transfer(out, restart=False)
        self.counters["clear"] += 1
        self._commit(())
        out.replies.append(self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mission_type))

    def _on_set_current(self, msg: Any, src: Partner, now_s: float, out: _Out) -> None:
        seq = int(msg.seq)
        if not 0 <= seq < len(self.mission):
            self.counters["set_current_refused"] += 1
            out.warnings.append(
                f"Mission set current refused: item {seq} not in the mission of {len(self.mission)}"
            )
        elif self.on_set_current is not None and self.on_set_current(seq) is False:
            self.counters["set_current_refused"] += 1
            out.warnings.append(f"Mission set current refused: item {seq} refused by the vehicle")
        else:
            self.counters["set_current"] += 1

    # --------------------------------------------------------------------------------------- helpers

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
