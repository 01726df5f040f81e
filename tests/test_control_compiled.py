"""When the controllers' compiled kernels (`firmware_bridge.control.compiled`) are built: never at import,
before the first control tick, once per process, from numba's cache after the first start."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import samples

_PROBE = """
import json, sys
{setup}
from firmware_bridge.control import compiled
steps = compiled.differentiator_steps
signatures = [*getattr(compiled.dispatcher, "signatures", ()), *getattr(steps, "signatures", ())]
print(json.dumps({{"numba_imported": "numba" in sys.modules, "signatures": len(signatures),
                   "steps": None if steps is None else type(steps).__name__, **({extra})}}))
"""


def _probe(setup: str, extra: str = "{}", *, env: dict[str, str] | None = None) -> dict:
    base = {k: v for k, v in os.environ.items() if k != "QUAV_PHYSICS"}
    done = subprocess.run(
        [sys.executable, "-c", _PROBE.format(setup=setup, extra=extra)],
        capture_output=True, text=True, timeout=60, env={**base, **(env or {})},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_importing_the_smc_compiles_nothing() -> None:
    got = _probe("import firmware_bridge.control.smc")
    assert got == {"numba_imported": False, "signatures": 0, "steps": "_Steps"}


def test_make_controller_builds_the_kernel_before_the_first_tick() -> None:
    setup = """
from firmware_bridge.control import make_controller
from quav_sitl.contracts.params import load_setup
s = load_setup("hover")
ctrl = make_controller("smc", gains=s.gains, vehicle=s.vehicle, rate_hz=s.scenario.rates.control_hz,
                       mode=s.scenario.mode)
from firmware_bridge.control import compiled
built_before_tick = compiled.dispatcher is not None and compiled.differentiator_steps._fn is compiled.dispatcher
"""
    got = _probe(setup, '{"built_before_tick": built_before_tick, "state": compiled.ensure_compiled()}')
    assert got == {
        "numba_imported": True, "signatures": 1, "steps": "_Steps", "built_before_tick": True, "state": "compiled",
    }  # fmt: skip


def test_a_controller_without_the_differentiator_compiles_nothing() -> None:
    setup = """
from firmware_bridge.control import make_controller
from quav_sitl.contracts.params import load_setup
s = load_setup("hover")
make_controller("pid", gains=s.gains, vehicle=s.vehicle, rate_hz=s.scenario.rates.control_hz, mode=s.scenario.mode)
"""
    got = _probe(setup, '{"differentiator": "firmware_bridge.control.differentiator" in sys.modules}')
    assert got["differentiator"] is False, (
        "pid now imports the differentiator: this test needs another controller"
    )
    assert (got["numba_imported"], got["signatures"]) == (False, 0)


def test_the_reference_switch_compiles_nothing_and_says_so() -> None:
    setup = "import firmware_bridge.control.smc"
    got = _probe(setup, '{"state": compiled.ensure_compiled()}', env={"QUAV_PHYSICS": "reference"})
    assert got == {
        "numba_imported": False, "signatures": 0, "steps": None, "state": "reference (QUAV_PHYSICS=reference)",
    }  # fmt: skip


def test_a_kernel_that_cannot_compile_falls_back_to_the_same_loop_in_python() -> None:
    setup = """
from firmware_bridge.control import compiled
def boom():
    raise RuntimeError("no LLVM here")
compiled._compile = boom
from firmware_bridge.control.differentiator import FiniteTimeDifferentiator
fast, slow = FiniteTimeDifferentiator(compiled=True), FiniteTimeDifferentiator(compiled=False)
same = all(repr(fast.update(v, 0.004)) == repr(slow.update(v, 0.004)) for v in (0.0, 0.3, -1.2, 2.5, 2.4))
"""
    got = _probe(setup, '{"same": same, "state": compiled.ensure_compiled(), "fn": steps._fn.__name__}')
    assert got == {
        "numba_imported": False, "signatures": 0, "steps": "_Steps", "same": True,
        "state": "reference (RuntimeError: no LLVM here)", "fn": "python_steps",
    }  # fmt: skip


@pytest.mark.slow
def test_the_second_start_loads_the_kernel_from_numbas_cache(tmp_path: Path) -> None:
    """A closure over numba's ExternalFunction missed the cache on every start (a new file each time)."""
    env = {"NUMBA_CACHE_DIR": str(tmp_path), "NUMBA_DEBUG_CACHE": "1"}
    setup = "from firmware_bridge.control import compiled; compiled.ensure_compiled()"
    for _ in range(2):
        assert _probe(setup, env=env)["signatures"] == 1
    files = sorted(p.name for p in tmp_path.rglob("*") if p.is_file())
    # one entry (an index and one compiled file) per kernel: the allocation and the differentiator
    assert [f.rsplit(".", 2)[-1] for f in files] == ["nbc", "nbi", "nbc", "nbi"], files


@pytest.mark.slow
def test_quav_controller_compiles_before_it_connects_and_says_how_long_it_took() -> None:
    port = samples.free_port()  # nothing listens: the controller waits for the plant
    cmd = [sys.executable, "-m", "firmware_bridge", "--port", str(port), "--no-telemetry", "--no-gcs"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []

    def read() -> None:
        for line in proc.stderr:  # type: ignore[union-attr]
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        samples.wait_until(
            lambda: any("waiting for the plant" in line for line in lines), "the plant wait", 60
        )
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        reader.join(timeout=10)
    text = "\n".join(lines)
    first = text.index("loading the controller's kernels (a first start compiles them: a few seconds)")
    ready = text.index("controller's kernels ready in ")
    assert first < ready < text.index("waiting for the plant"), text
    ready_line = next(line for line in lines if "kernels ready in" in line).rstrip()
    assert ready_line.endswith(("s (compiled)", "s (from numba's cache)")), text
