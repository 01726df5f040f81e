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
  end the transfer with the matching MAV_MISSION_RESULT and a warning; the old mission stays. So does
  a complete upload that the ``check`` callback refuses (feasibility, `mission_check`: below home,
  beyond MIS_DIST_1WP / MIS_DIST_WPS), with the result and reason it gives. A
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
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.gcs.mission_check import Refusal

# the item rules and the transfer bookkeeping live in mission_items / mission_transfer; every name this
# module had stays importable from here
from firmware_bridge.gcs.mission_items import (  # noqa: F401
    _FLOAT_FRAME,
    _INT_FRAME,
    ALL,
    CMD_LAND,
    CMD_RTL,
    CMD_TAKEOFF,
    CMD_WAYPOINT,
    DEG_E7,
    FENCE,
    FRAME_MISSION,
    GLOBAL_FRAMES,
    HERE_COMMANDS,
    INT32_MAX,
    MISSION,
    RALLY,
    RELATIVE_FRAMES,
    RESULT_NAMES,
    SUPPORTED_COMMANDS,
    SUPPORTED_FRAMES,
    TYPE_NAMES,
    MissionItem,
    MissionItemRejected,
    _result_name,
    _type_name,
)
from firmware_bridge.gcs.mission_transfer import (
    MissionTransfers,
    Partner,
    _Download,
    _Out,
    _partner_name,
    _Upload,
)


class MissionProtocol(MissionTransfers):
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
        check: Callable[[tuple[MissionItem, ...]], Refusal | None] | None = None,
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
        self.check = check  # feasibility of a complete upload (`mission_check`): a refusal, or None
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
        refusal = self.check(tuple(up.items)) if self.check is not None else None
        if refusal is not None:
            self._fail_upload(refusal.result, refusal.reason, out)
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
