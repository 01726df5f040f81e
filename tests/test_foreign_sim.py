"""Issue 18's figures: our firmware flies the foreign PX4-protocol simulator double (tests/foreign_sim.py).

Hover 1.5 m above the start (references anchored at the start point: the double's home is unknown to the
scenario), its airframe (tests/foreign_quad.toml, gains from the airframe), 30 s; then a 1 m step east.
Targets: over the last 10 s of the hover, position RMS against the double's truth ≤ 0.10 m (truth mode)
and ≤ 0.25 m (estimate mode); never more than 0.5 m above the setpoint; the step settles within 5 cm in
5 s with an overshoot ≤ 30 %. In estimate mode the GPS is synthesised (0.2 m of noise, as PX4's
sensor_gps_sim), so the step is judged on what the firmware knows (its estimate) and against truth
within the estimator's error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from foreign_sim import ForeignSim, fly_in_process
from test_frame import foreign_setup

from firmware_bridge.flight import FlightSoftware
from firmware_bridge.trajectories import Setpoints

SETPOINT = (0.0, 0.0, 1.5)
STEP_TO = (1.0, 0.0, 1.5)
STEP_AT_S = 30.0
END_S = 40.0


def fly_foreign(state_source: str, *, seed: int = 0) -> dict[str, float]:
    yaw = math.pi / 2  # the double's vehicle starts facing north (NED yaw 0)
    fw = FlightSoftware(
        foreign_setup(yaw_rad=yaw, duration_s=END_S), state_source=state_source, anchor="start",
        trajectory=Setpoints((0.0, STEP_AT_S), (SETPOINT, STEP_TO), yaw_rad=yaw),
    )  # fmt: skip
    sim = ForeignSim(seed=seed)
    rows: list[tuple[float, ...]] = []

    def record(s: ForeignSim, f: FlightSoftware) -> None:
        e = f.last_state.pos_enu_m if f.last_state is not None else (math.nan,) * 3
        rows.append((f.last_state.t_s if f.last_state is not None else 0.0, *s.truth_enu(), *e))

    fly_in_process(sim, fw, END_S, on_tick=record)
    a = np.array(rows)
    t, truth, est = a[:, 0], a[:, 1:4], a[:, 4:7]
    hover = (t >= STEP_AT_S - 10.0) & (t < STEP_AT_S)
    after = t >= STEP_AT_S

    def settle_s(p: np.ndarray) -> float:
        err = np.hypot(p[after, 0] - STEP_TO[0], p[after, 1] - STEP_TO[1])
        bad = np.nonzero(err >= 0.05)[0]
        return float(t[after][bad[-1]] - STEP_AT_S + fw.dt_s) if len(bad) else 0.0

    return {
        "hover_rms_m": float(np.sqrt(np.mean(np.sum((truth[hover] - SETPOINT) ** 2, axis=1)))),
        "max_above_setpoint_m": float(truth[t < STEP_AT_S, 2].max() - SETPOINT[2]),
        "step_overshoot": float(max(0.0, truth[after, 0].max() - STEP_TO[0]) / 1.0),
        "step_settle_s": settle_s(truth),
        "step_settle_estimate_s": settle_s(est),
        "final_error_m": float(np.linalg.norm(truth[-1] - STEP_TO)),
        "zero_thrust_ticks": sim.zero_thrust_ticks,
    }


@pytest.mark.slow
def test_truth_mode_on_the_foreign_simulator_meets_the_targets() -> None:
    f = fly_foreign("truth")
    assert f["hover_rms_m"] <= 0.10, f
    assert f["max_above_setpoint_m"] <= 0.5, f
    assert f["step_settle_s"] <= 5.0, f
    assert f["step_overshoot"] <= 0.30, f


@pytest.mark.slow
def test_estimate_mode_on_the_foreign_simulator_meets_the_targets() -> None:
    f = fly_foreign("estimate")
    assert f["hover_rms_m"] <= 0.25, f
    assert f["max_above_setpoint_m"] <= 0.5, f
    assert f["step_overshoot"] <= 0.30, f
    assert f["step_settle_estimate_s"] <= 5.0, f  # what the firmware knows settles
    assert f["final_error_m"] <= 0.25, f  # and the truth is there within the estimator's error
