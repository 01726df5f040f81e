"""Wall-clock rates of the ground-station link: the outgoing streams and the limits on what comes in.

- Streams: `DEFAULT_RATES_HZ` per message (PX4's "normal" link profile, roughly), one `Stream` per
  link and message; `due(streams, now)` yields the messages whose time has come and schedules their
  next one; `set_interval` is MAV_CMD_SET_MESSAGE_INTERVAL on one link's streams (at most `MAX_RATE_HZ`).
- Limits: what a ground station may send per link and wall second, a token bucket (`Bucket`) per kind
  in `RATE_LIMITS`; `over_limit` names the kind of a message beyond it, which the caller drops and
  counts, so that a flood cannot stall the lockstep loop.

No sockets and no clock: ``now`` is the caller's monotonic wall time (docs/design.md §2).
"""

from __future__ import annotations

from collections.abc import Iterator

from pymavlink.dialects.v20 import common as mavlink

# Streams per wall-clock second (PX4's "normal" link profile, roughly)
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
MAX_RATE_HZ = 200.0

# What a ground station may send per link and wall second (a token bucket: rate, burst); beyond it the
# messages are dropped and counted, so that a flood cannot stall the lockstep loop.
RATE_LIMITS: dict[str, tuple[float, float]] = {"commands": (50.0, 50.0), "setpoints": (100.0, 50.0)}
RATE_LIMITED: dict[int, str] = {
    mavlink.MAVLINK_MSG_ID_COMMAND_LONG: "commands",
    mavlink.MAVLINK_MSG_ID_COMMAND_INT: "commands",
    mavlink.MAVLINK_MSG_ID_PARAM_SET: "commands",
    mavlink.MAVLINK_MSG_ID_MISSION_COUNT: "commands",
    mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: "commands",
    mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT: "commands",
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: "setpoints",
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: "setpoints",
}


class Bucket:
    """A token bucket: ``rate`` tokens per wall second, at most ``burst``; it starts full."""

    __slots__ = ("burst", "level", "rate", "t")

    def __init__(self, rate: float, burst: float, now: float) -> None:
        self.rate, self.burst, self.level, self.t = rate, burst, burst, now

    def take(self, now: float) -> bool:
        self.level = min(self.burst, self.level + max(0.0, now - self.t) * self.rate)
        self.t = now
        if self.level >= 1.0:
            self.level -= 1.0
            return True
        return False


class Stream:
    """One message streamed on one link: every ``interval_s`` wall seconds, next at ``next_s``."""

    __slots__ = ("interval_s", "next_s")

    def __init__(self, interval_s: float, now: float) -> None:
        self.interval_s = interval_s
        self.next_s = now


def buckets(now: float) -> dict[str, Bucket]:
    """One link's buckets, full, one per kind in `RATE_LIMITS`."""
    return {kind: Bucket(rate, burst, now) for kind, (rate, burst) in RATE_LIMITS.items()}


def default_streams(now: float) -> dict[int, Stream]:
    """One link's streams at `DEFAULT_RATES_HZ`, all due at ``now``."""
    return {msg_id: Stream(1.0 / hz, now) for msg_id, hz in DEFAULT_RATES_HZ.items()}


def over_limit(link_buckets: dict[str, Bucket], msg_id: int, now: float) -> str | None:
    """The kind of a message beyond its link's rate limit (it takes a token otherwise), or None."""
    kind = RATE_LIMITED.get(msg_id)
    if kind is not None and not link_buckets[kind].take(now):
        return kind
    return None


def due(streams: dict[int, Stream], now: float) -> Iterator[int]:
    """The messages of one link whose time has come, in the streams' order; each is rescheduled as it is
    yielded (a late stream catches up by at most one interval)."""
    for msg_id, stream in streams.items():
        if now < stream.next_s:
            continue
        stream.next_s = max(stream.next_s + stream.interval_s, now - stream.interval_s)
        yield msg_id


def set_interval(streams: dict[int, Stream], msg_id: int, interval_us: float, now: float) -> None:
    """MAV_CMD_SET_MESSAGE_INTERVAL on one link: < 0 stops the stream, 0 restores its default rate (or
    stops it when it has none), > 0 sets it (at most `MAX_RATE_HZ`)."""
    if interval_us < 0:
        streams.pop(msg_id, None)
        return
    if interval_us == 0:
        hz = DEFAULT_RATES_HZ.get(msg_id)
        if hz is None:
            streams.pop(msg_id, None)
            return
        interval_s = 1.0 / hz
    else:
        interval_s = max(interval_us / 1e6, 1.0 / MAX_RATE_HZ)
    streams[msg_id] = Stream(interval_s, now)
