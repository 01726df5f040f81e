"""Where a lockstep tick's wall time goes, stage by stage, in the real processes (benchmarks/lockstep.py).

A process's tick loop calls ``profile.lap("stage")`` at the end of each stage: the wall time since the
previous lap is added to that stage, so the stages of one loop iteration add up to its whole wall
time. ``profile.tick()`` counts a flown tick; `TickProfile.per_tick_us` divides each stage's total by
the ticks. ``wait`` is the time a process spends blocked in ``recv``: its peer's work plus the
transport.

Off unless ``QUAV_TICK_PROFILE=1`` is set in a process's environment (`from_environment`): then the
process logs one ``tick profile: {...}`` JSON line when it stops. Off, every call is a no-op method
(about 40 ns a call, a dozen calls a tick).
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable, Mapping

ENV_VAR = "QUAV_TICK_PROFILE"


class TickProfile:
    """Wall time per stage, summed over a process's life."""

    enabled = True

    def __init__(self, *, clock: Callable[[], int] = time.perf_counter_ns) -> None:
        self._clock = clock
        self._last = clock()
        self.ns: Counter[str] = Counter()
        self.ticks = 0

    def restart(self) -> None:
        """Forget what was measured: the flight starts now (the hold before it is not a tick's time)."""
        self.ns.clear()
        self.ticks = 0
        self._last = self._clock()

    def lap(self, stage: str) -> None:
        """The time since the last lap was stage ``stage``."""
        now = self._clock()
        self.ns[stage] += now - self._last
        self._last = now

    def tick(self) -> None:
        self.ticks += 1

    def per_tick_us(self) -> dict[str, float]:
        """µs per flown tick for each stage, in the order the stages first appeared."""
        n = max(self.ticks, 1)
        return {stage: round(ns / n / 1000.0, 2) for stage, ns in self.ns.items()}

    def summary(self) -> str:
        """The JSON object a process logs when it stops: ticks, then µs per tick per stage."""
        return json.dumps({"ticks": self.ticks, "us_per_tick": self.per_tick_us()})


class _Off:
    """The profile of a process that does not profile: every call does nothing."""

    enabled = False
    ticks = 0

    def restart(self) -> None:
        pass

    def lap(self, stage: str) -> None:
        pass

    def tick(self) -> None:
        pass


OFF = _Off()


def from_environment(environ: Mapping[str, str]) -> TickProfile | _Off:
    """A `TickProfile` if ``QUAV_TICK_PROFILE`` is ``1``, else `OFF`."""
    return TickProfile() if environ.get(ENV_VAR) == "1" else OFF


def parse_summary(line: str) -> dict[str, object] | None:
    """The JSON object of a ``tick profile: {...}`` log line, or None if the line is not one."""
    marker = "tick profile: "
    at = line.find(marker)
    if at < 0:
        return None
    return json.loads(line[at + len(marker) :])
