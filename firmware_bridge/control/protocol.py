"""The controller contract: what a controller reads, what it returns, and the `Controller` Protocol.

Every controller (the SMC of the seed paper, the PX4-shaped PID cascade, the SE(3) geometric
controller, a user's own class loaded by import path) is constructed by the harness as

    Class(gains=ControllerGains, vehicle=Vehicle, rate_hz=int, mode="paper" | "realistic")

and then driven once per control tick with ``update(state, reference) -> ControlCommand``. ``reset()``
forgets all internal state (integrators, adaptive estimates, differentiators) so that the next
``update`` behaves like the first one of a fresh instance. Optionally, ``set_mass_estimate(mass_kg)``
makes it fly on a measured mass until the next ``reset()``: a controller that joins a flight in
progress measures the mass while it holds hover thrust (`firmware_bridge.flight`) and calls it if the
class has it. The shipped three do.

All vectors are plain tuples of floats (the hot path is scalar Python: NumPy on 3-element arrays
costs microseconds per call). Frames: ENU world, FLU body, ZYX Euler angles (docs/design.md §2).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the controller knows about the vehicle: the exact state in `paper` mode, truth or the
    estimator's output in `realistic` mode."""

    t_s: float
    pos_enu_m: Vec3
    vel_enu_mps: Vec3
    euler_rad: Vec3  # roll φ, pitch θ, yaw ψ (ZYX)
    euler_rate_rad_s: Vec3  # Θ̇ = W⁻¹·ω
    rates_flu_rad_s: Vec3  # body rates ω (FLU)
    armed: bool = True
    on_ground: bool = False


@dataclass(frozen=True, slots=True)
class ReferencePoint:
    """A flat-output sample of the reference trajectory: position and its derivatives up to snap, yaw
    and its first two derivatives."""

    pos_enu_m: Vec3
    vel_enu_mps: Vec3 = ZERO3
    acc_enu_mps2: Vec3 = ZERO3
    jerk_enu_mps3: Vec3 = ZERO3
    snap_enu_mps4: Vec3 = ZERO3
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    yaw_acc_rad_s2: float = 0.0


@dataclass(frozen=True, slots=True)
class ControlCommand:
    """A wrench (U1 along body z, body torque τ = W⁻ᵀ·U2) plus what the controller wants to show.

    ``u2_nm`` is the torque in Euler-angle coordinates (the U2 of eq. 2); for controllers that do not
    work in those coordinates it is Wᵀ·τ. ``thrust_saturated`` says the commanded force was limited
    (U_z floor, tilt limit or the thrust ceiling).
    """

    u1_n: float
    torque_flu_nm: Vec3
    u2_nm: Vec3 = ZERO3
    euler_cmd_rad: Vec3 = ZERO3
    mass_hat_kg: float = float("nan")
    d_hat_f_n: Vec3 = (float("nan"), float("nan"), float("nan"))
    sigma1: Vec3 = ZERO3
    sigma2: Vec3 = ZERO3
    thrust_saturated: bool = False


def inputs_finite(state: VehicleState, reference: ReferencePoint) -> bool:
    """True when every number a controller reads is finite (NaN and ±inf propagate through the sum)."""
    p, v, e, r, w = (
        state.pos_enu_m,
        state.vel_enu_mps,
        state.euler_rad,
        state.euler_rate_rad_s,
        state.rates_flu_rad_s,
    )
    rp, rv, ra, rj = (
        reference.pos_enu_m,
        reference.vel_enu_mps,
        reference.acc_enu_mps2,
        reference.jerk_enu_mps3,
    )
    total = (
        p[0] + p[1] + p[2] + v[0] + v[1] + v[2] + e[0] + e[1] + e[2] + r[0] + r[1] + r[2] + w[0] + w[1] + w[2]
        + rp[0] + rp[1] + rp[2] + rv[0] + rv[1] + rv[2] + ra[0] + ra[1] + ra[2] + rj[0] + rj[1] + rj[2]
        + reference.yaw_rad + reference.yaw_rate_rad_s + reference.yaw_acc_rad_s2
    )  # fmt: skip
    return total - total == 0.0


class FiniteInputsGuard:
    """The shell of the shipped controllers' ``update``: a tick with a non-finite input is counted in
    ``invalid_inputs`` and answered with the last command (zero before the first), so bad input never
    reaches the integrators; every other tick goes to ``_update``."""

    invalid_inputs: int
    last_command: ControlCommand

    def update(self, state: VehicleState, reference: ReferencePoint) -> ControlCommand:
        if not inputs_finite(state, reference):
            self.invalid_inputs += 1
            return self.last_command
        self.last_command = self._update(state, reference)
        return self.last_command

    def _update(self, state: VehicleState, reference: ReferencePoint) -> ControlCommand:
        raise NotImplementedError


@runtime_checkable
class Controller(Protocol):
    """One control law. Pure: no clocks, sockets, files or globals; the time step is ``1/rate_hz``."""

    name: str

    def reset(self) -> None:
        """Forget all internal state."""
        ...

    def update(self, state: VehicleState, reference: ReferencePoint) -> ControlCommand:
        """One control tick: the command to hold until the next tick.

        A state or reference with a non-finite number must not reach the controller's internal state:
        the built-in controllers then repeat their last command (zero before the first) and count the
        tick in ``invalid_inputs``.
        """
        ...
