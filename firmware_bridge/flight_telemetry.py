"""The firmware's telemetry sample (`schema.Telemetry`, docs/design.md §6) of one control tick."""

from __future__ import annotations

import math

from firmware_bridge.control.protocol import ControlCommand, ReferencePoint, VehicleState
from quav_sitl.contracts import schema


def telemetry_sample(
    vehicle_id: int,
    run_id: int,
    seq: int,
    t_us: int,
    state: VehicleState,
    ref: ReferencePoint,
    cmd: ControlCommand,
    controls: tuple[float, ...],
    armed: bool,
    mode: str,
    state_source: str,
) -> schema.Telemetry:
    """``t_us``: the flight's time (from RUN_T0); ``seq``: the tick's number in the run. A mass or
    disturbance estimate that is not finite (a controller without one) is left out."""
    p, r = state.pos_enu_m, ref.pos_enu_m
    e = (p[0] - r[0], p[1] - r[1], p[2] - r[2])
    mass = cmd.mass_hat_kg if math.isfinite(cmd.mass_hat_kg) else None
    d_hat = cmd.d_hat_f_n if all(math.isfinite(x) for x in cmd.d_hat_f_n) else None
    return schema.Telemetry(
        vehicle=vehicle_id, run_id=run_id, seq=seq, t_s=t_us / 1e6, t_us=t_us,
        pos_enu_m=p, vel_enu_mps=state.vel_enu_mps, ref_enu_m=r, err_enu_m=e,
        err_norm_m=math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2), euler_rad=state.euler_rad,
        euler_cmd_rad=cmd.euler_cmd_rad, u1_n=cmd.u1_n, u2_nm=cmd.u2_nm, mass_hat_kg=mass,
        d_hat_f_n=d_hat, sigma1=cmd.sigma1, sigma2=cmd.sigma2, motor_cmd=controls, armed=armed,
        mode=mode, state_source=state_source,
    )  # fmt: skip
