"""The real PX4 SITL firmware flies `quav plant` (docs/design.md §5): runs only when PX4_SITL_BIN points at
a PX4 v1.14 `px4` binary built as `px4_sitl_default` (README "Use with PX4"); skipped otherwise.

PX4 binds its MAVLink ports to every interface, so the flight runs in a private network namespace
(`unshare -n`, root) when it can; without one it runs on this host's loopback as PX4's own SITL does.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quav_sitl.contracts.recording import read_csv_recording

PX4 = os.environ.get("PX4_SITL_BIN")
FLIGHT = Path(__file__).parent / "px4" / "flight.py"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not PX4, reason="PX4_SITL_BIN is not set (a px4_sitl_default build of PX4 v1.14)"),
]


def _fly() -> dict:
    quav = shutil.which("quav", path=str(Path(sys.executable).parent)) or "quav"
    cmd = [sys.executable, str(FLIGHT), quav]
    if os.geteuid() == 0 and shutil.which("unshare"):
        cmd = ["unshare", "-n", *cmd, "--in-namespace"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.mark.timeout(300)
def test_px4_arms_takes_off_holds_and_lands_on_the_plant() -> None:
    flight = _fly()
    assert flight["autopilot"] == 12  # MAV_AUTOPILOT_PX4
    assert any("Ready for takeoff" in line for line in flight["px4_log"]), flight["px4_log"][-20:]
    assert flight["arm"] == 0 and flight["takeoff"] == 0 and flight["land"] == 0
    truth = read_csv_recording(flight["truth_csv"])
    z = truth.data["pos_enu_m_2"]
    assert z.max() > 1.0, "PX4 never left the ground"
    assert flight["reposition"] == 0
    # the hold at 2.5 m, in the plant's truth, for 10 s; PX4's own height estimate steady meanwhile (it
    # reads ~0.5 m low here: EKF2's height from our baro and GPS noise, see the README's "Use with PX4")
    hold = np.array([alt for _, alt in flight["hold"]])
    assert len(hold) > 50 and hold.max() - hold.min() < 0.3, flight["hold"]
    near = np.abs(z - 2.5) < 0.4
    longest, run = 0, 0
    for inside in near:
        run = run + 1 if inside else 0
        longest = max(longest, run)
    assert longest / 50 >= 10.0, f"the truth stayed within 0.4 m of 2.5 m for {longest / 50:.1f} s only"
    assert z[-1] < 0.05 and not flight["armed_after"]  # landed and disarmed itself
