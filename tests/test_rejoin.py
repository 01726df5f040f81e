"""A controller restarted mid-flight after a payload drop holds the vehicle (issue 10: kill -9 and restart
the controller mid-flight; docs/design.md §5).

The loopback link drives the plant's `SimulatorCore` and the firmware exactly as the TCP link does
(bit for bit, tests/test_sitl_link.py), so replacing the `FlightSoftware` object mid-run is what a new
`quav controller` process sees when it connects to a plant waiting in lockstep. Found by the soak
(tests/test_soak.py): the new controller's m̂ started from the configured take-off mass (3.5 kg) on a
vehicle that had dropped to 1.8 or 0.9 kg, and the vehicle was lost within seconds.
"""

from __future__ import annotations

import numpy as np
import pytest

from firmware_bridge.flight import FlightSoftware
from firmware_bridge.lockstep import loopback
from quav_sitl.contracts.params import load_setup
from quav_sitl.lockstep.core import SimulatorCore

HOLD_S = 10.0


def _fly_and_rejoin(kill_at_s: float, controller: str = "smc") -> tuple[float, FlightSoftware, np.ndarray]:
    """Fly until `kill_at_s`, replace the controller, fly HOLD_S more: (the mass at the join, the new
    controller, its track as rows of t, x, y, z)."""
    setup = load_setup("sitl-time-varying", overrides={"duration_s": kill_at_s + HOLD_S})
    core = SimulatorCore(setup, vehicle_id=1, seed=1)
    first = FlightSoftware(setup, controller=controller, state_source="estimate", vehicle_id=1)
    loopback.drive(core, first, lambda _: core.t_us / 1e6 >= kill_at_s)  # then the controller dies
    mass_kg = core.truth().mass_kg
    second = FlightSoftware(setup, controller=controller, state_source="estimate", vehicle_id=1)
    track: list[tuple[float, ...]] = []
    loopback.drive(core, second, lambda _: track.append((core.t_us / 1e6, *core.truth().pos_enu_m)))
    return mass_kg, second, np.array(track)


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["smc", "pid", "se3"])
@pytest.mark.parametrize(("kill_at_s", "mass_kg"), [(25.0, 1.8), (50.0, 0.9)])
def test_a_controller_joining_after_a_payload_drop_measures_the_mass_and_holds(
    kill_at_s: float, mass_kg: float, controller: str
) -> None:
    """Every shipped controller flies on the measured mass (`set_mass_estimate`); without it the PID,
    whose nominal mass is the 3.5 kg take-off mass, strayed 1.01 m at 0.9 kg."""
    mass_at_join, second, track = _fly_and_rejoin(kill_at_s, controller)
    assert mass_at_join == pytest.approx(mass_kg)
    assert second.counters["joined_in_flight"] == 1
    assert second.join_mass_kg == pytest.approx(mass_kg, rel=0.1)  # thrust hold: T / specific force
    assert track[-1, 0] == pytest.approx(kill_at_s + HOLD_S)
    drift = np.linalg.norm(track[:, 1:] - track[0, 1:], axis=1)
    assert drift.max() < 1.0, f"the vehicle strayed {drift.max():.2f} m from where the controller joined"
    assert track[:, 3].min() > 1.0  # never fell
