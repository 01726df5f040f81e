"""The process shell: a stop signal bounds how long a process may take to leave (`stop_on_signals`)."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals and libc")

_SCRIPT = textwrap.dedent(
    """
    import ctypes, signal, sys
    from quav_sitl.tools.process import stop_on_signals

    with stop_on_signals(exit_deadline_s={deadline}) as stop:
        if {preset}:
            stop.set()  # set by the process itself (a duration reached) before any signal
        print("ready", flush=True)
        signal.pause() if {preset} else stop.wait()
        print("stopping", flush=True)
    if {hang}:
        ctypes.PyDLL(None).sleep(60)  # native teardown that never returns, holding the GIL
    print("left", flush=True)
    """
)


def _run(deadline: float | None, *, hang: bool, preset: bool = False) -> tuple[int, str, float]:
    script = _SCRIPT.format(deadline=deadline, hang=hang, preset=preset)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20.0)
        return proc.returncode, out, time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_process_stuck_in_native_teardown_after_sigterm_is_ended_at_its_deadline() -> None:
    code, out, elapsed = _run(0.5, hang=True)
    assert code == -signal.SIGALRM
    assert out.split() == ["stopping"]
    assert 0.4 <= elapsed < 5.0


def test_the_deadline_runs_from_the_first_signal_even_if_the_process_was_already_stopping() -> None:
    code, out, elapsed = _run(0.5, hang=True, preset=True)
    assert code == -signal.SIGALRM
    assert out.split() == ["stopping"]
    assert 0.4 <= elapsed < 5.0


def test_a_process_that_stops_in_time_exits_normally_and_is_not_cut_short() -> None:
    code, out, elapsed = _run(2.0, hang=False)
    assert code == 0
    assert out.split() == ["stopping", "left"]
    assert elapsed < 2.0


def test_without_a_deadline_a_stop_signal_arms_nothing() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", _SCRIPT.format(deadline=None, hang=False, preset=False) + "\nimport signal\n"
         "print(signal.getitimer(signal.ITIMER_REAL)[0], flush=True)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=20.0)
    assert proc.returncode == 0
    assert out.split() == ["stopping", "left", "0.0"]
