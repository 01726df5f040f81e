"""Controller gains from the airframe: the vehicle file decides what the fixed gains files cannot.

``gains/realistic.toml`` was tuned on the paper's airframe (3.5 kg, inertia 0.0038/0.0038/0.008 kg·m²,
motor time constant 25 ms at 3.5 kg and 29 ms at 0.9 kg, 250 Hz control). Its gains are at
acceleration level (``attitude_gain_scaling = "inertia"``: U2 = J0·(Θ̈_r − c2·σ2 − η2·sat(σ2/Φ)) + C0·Θ̇),
so they carry over to another airframe once J0 and the mass are that airframe's, except where the motors
are slower than those the gains were tuned behind. `gains_for_airframe` applies this rule, in realistic
mode only (paper mode keeps the paper's gains, docs/design.md §3 item 9):

1. **Inertia.** A controller's nominal inertia (the SMC's J0, the PID's and SE(3)'s torque scale) that
   is more than a factor 2 from the vehicle file's ``inertia_kg_m2`` on any axis was tuned for another
   airframe: it becomes the vehicle's. With the paper's 0.0038 kg·m² on a 0.025 kg·m² airframe the
   attitude loop would run 6.6 times slower than designed, below the position loop. Within the factor
   the file's (or the operator's) J0 is kept: a nominal model that differs from the plant is a
   legitimate choice (docs/design.md §3 item 4).
2. **Mass.** Likewise, for gains tuned for another airframe (rule 1 binds for that controller), the
   SMC's initial m̂, the PID's hover mass and SE(3)'s mass, when more than a factor 2 from the vehicle's
   ``mass_kg``, become ``mass_kg`` (the SMC's adaptive range [m_min, m_max] widened to hold it if
   needed). On the gains' own airframe the configured take-off mass is kept, however far from the
   vehicle file's: it is the operator's payload (paper-plus flies 0.9–3.5 kg). Replacing it there
   started a 1.16 kg take-off from m̂ = 3.5 kg, and in estimate mode a quarter of `quav dataset`'s
   randomised light flights ran away within 3.5 s (8 of 35 `hover` variants; 0 of them with the mass
   kept).
3. **Motor lag.** The σ2 loop is a first-order loop behind the motor lag τm and one control tick: the
   sweep that chose c2 = 40 s⁻¹ was stable to c2 = 50 and diverged at 60 with τm = 29 ms, i.e. it needs
   c2·(τm + dt) ≲ 1.6–2; the shipped gains sit at c2·(τm + dt) = 40·(0.029 + 0.004) = 1.32. With τm
   the vehicle's motor time constant at its hover speed (eq. 8 linearised, `Motor.time_constant_s`), a
   slower airframe gets c2 = 1.32/(τm + dt) and λ2, η2 scaled by the same factor s = c2_new/c2 (the
   boundary layer Φ kept, so c2 + η2/Φ scales with it). The baselines' attitude loops are scaled alike:
   PID rate P, I, D and attitude P by s, s², 1, s; SE(3) k_w, k_r, k_ri by s, s², s³. Never faster
   than the file (s ≤ 1).
4. **Thrust margin.** The tilt limit keeps 20 % of the rotors' total thrust (``thrust_coeff``·
   ``speed_max``², every rotor) in reserve at the nominal mass: tilt_max ≤ acos(1.2·m·g/T_max).
5. **Angular authority.** α = τ_max/I about roll and pitch: the torque the rotors give about each axis
   at hover with every rotor moved by ΔF = min(F_max − F_hover, F_hover) (arms from the rotor
   positions, I from ``inertia_kg_m2``), the smaller of the two. The attitude loop's demand for a step of
   the full tilt limit, c2·λ2·tilt_max + η2 (rad/s²), must stay within 1.2·α: beyond, the rotors
   saturate on every large manoeuvre and the loop, behind the motor lag, limit-cycles (on the foreign
   double's airframe, α = 67 rad/s²: c2 = 17.5, λ2 = 8.75, η2 = 17.5 settle a 1 m step in 1.6 s, c2 = 20,
   λ2 = 10, η2 = 20 limit-cycle). c2, λ2 and η2 are scaled by the one factor s that meets the bound.
   Yaw is left alone: the allocation gives way on yaw first, by design.

Rules 3 and 5 both give a factor; the smaller is used (1 when neither binds).

Drag: vehicle files carry no drag coefficient (our plant has none); a simulator's drag is rejected as
a slow disturbance by the SMC's d̂_F (the baselines' velocity integrators), not fed forward.

On the shipped airframes (paper-plus, px4-quadx: τm = 25 ms at 3.5 kg) no rule binds: the gains are the
file's exactly, so their flights are unchanged bit for bit; px4-iris (inertia 7.7 times the paper's,
α = 61 rad/s²) gets its own inertia and mass and an attitude loop slowed to s = 0.35.
"""

from __future__ import annotations

import dataclasses
import math

from quav_sitl.contracts.params import ControllerGains, Vehicle

# The σ2 loop's product c2·(τm + dt) of the shipped realistic gains (c2 = 40 s⁻¹, τm = 29 ms, dt = 4 ms).
SIGMA2_LOOP_PRODUCT = 40.0 * (0.029 + 0.004)
THRUST_RESERVE = 1.2  # the tilt limit keeps this factor of the weight within the rotors' total thrust
AUTHORITY_MARGIN = 1.2  # the attitude loop's full-tilt-step demand may reach this multiple of α (rule 5)
MISMATCH_FACTOR = 2.0  # a nominal inertia or mass this far from the airframe's was tuned for another one


def _far(value: float, target: float) -> bool:
    return not (target / MISMATCH_FACTOR <= value <= target * MISMATCH_FACTOR)


def _tuned_elsewhere(nominal: tuple[float, ...], inertia: tuple[float, ...]) -> bool:
    """Rule 1's test: ``nominal`` is more than the factor from the airframe's inertia on some axis."""
    return any(_far(n, i) for n, i in zip(nominal, inertia, strict=True))


def _own_inertia(nominal: tuple[float, ...], inertia: tuple[float, ...]) -> tuple[float, ...]:
    """The vehicle's inertia if ``nominal`` is far from it on any axis, else ``nominal`` (rule 1)."""
    return inertia if _tuned_elsewhere(nominal, inertia) else tuple(nominal)


def _own_mass(nominal: float, mass: float, tuned_elsewhere: bool) -> float:
    """Rule 2, only for gains tuned for another airframe (rule 1 binds): on their own airframe a
    take-off mass far from the vehicle file's is the operator's payload (paper-plus flies 0.9-3.5 kg)."""
    return mass if tuned_elsewhere and _far(nominal, mass) else nominal


def hover_speed_rad_s(vehicle: Vehicle, mass_kg: float | None = None) -> float:
    """The rotor speed that holds ``mass_kg`` (the vehicle's own by default) with every rotor equal."""
    m = vehicle.mass_kg if mass_kg is None else mass_kg
    motor = vehicle.motor
    w = math.sqrt(m * vehicle.gravity_mps2 / (len(vehicle.rotors) * motor.thrust_coeff_n_per_rad2_s2))
    return min(w, motor.speed_max_rad_s)


def hover_time_constant_s(vehicle: Vehicle, mass_kg: float | None = None) -> float:
    """The motor time constant (eq. 8 linearised) at the hover speed."""
    return vehicle.motor.time_constant_s(hover_speed_rad_s(vehicle, mass_kg))


def lag_scale(vehicle: Vehicle, control_hz: int, c2: float) -> float:
    """s ≤ 1: how much the attitude loop must slow down for this airframe's motors (rule 3)."""
    c2_max = SIGMA2_LOOP_PRODUCT / (hover_time_constant_s(vehicle) + 1.0 / control_hz)
    return min(1.0, c2_max / c2)


def angular_authority_rad_s2(vehicle: Vehicle, mass_kg: float | None = None) -> tuple[float, float]:
    """α about roll and pitch at hover (rule 5): rad/s²."""
    n = len(vehicle.rotors)
    m = vehicle.mass_kg if mass_kg is None else mass_kg
    f_hover = m * vehicle.gravity_mps2 / n
    df = max(0.0, min(vehicle.motor.thrust_max_n - f_hover, f_hover))
    ix, iy, _ = vehicle.inertia_kg_m2
    roll = sum(abs(r.position_m[1]) for r in vehicle.rotors) * df / ix
    pitch = sum(abs(r.position_m[0]) for r in vehicle.rotors) * df / iy
    return roll, pitch


def authority_scale(vehicle: Vehicle, c2: float, lambda2_rp: float, eta2: float, tilt_rad: float) -> float:
    """s ≤ 1 with s²·c2·λ2·tilt + s·η2 ≤ 1.2·α (rule 5)."""
    alpha = AUTHORITY_MARGIN * min(angular_authority_rad_s2(vehicle))
    a, b = c2 * lambda2_rp * tilt_rad, eta2
    if a + b <= alpha:
        return 1.0
    if a <= 0.0:
        return alpha / b
    return (-b + math.sqrt(b * b + 4.0 * a * alpha)) / (2.0 * a)


def gains_for_airframe(
    gains: ControllerGains, vehicle: Vehicle, *, mode: str, control_hz: int
) -> ControllerGains:
    """``gains`` with what the airframe decides (the module's rules); paper mode: ``gains`` itself."""
    if str(mode) != "realistic":
        return gains
    inertia = tuple(float(v) for v in vehicle.inertia_kg_m2)
    mass = float(vehicle.mass_kg)
    thrust_max = len(vehicle.rotors) * vehicle.motor.thrust_max_n
    ratio = THRUST_RESERVE * mass * vehicle.gravity_mps2 / thrust_max
    tilt_cap = math.acos(ratio) if ratio < 1.0 else 0.1

    smc = gains.smc
    tilt = min(smc.tilt_max_rad, tilt_cap)
    s = min(
        lag_scale(vehicle, control_hz, smc.c2),
        authority_scale(vehicle, smc.c2, max(smc.lambda2[0], smc.lambda2[1]), smc.eta2, tilt),
    )
    m_min, m_max = smc.mass_min_kg, smc.mass_max_kg
    m_hat = _own_mass(smc.mass_hat_initial_kg, mass, _tuned_elsewhere(smc.nominal_inertia_kg_m2, inertia))
    if m_hat < m_min:
        m_min = 0.5 * m_hat
    if m_hat > m_max:
        m_max = 2.0 * m_hat
    smc_changes: dict = {
        "nominal_inertia_kg_m2": _own_inertia(smc.nominal_inertia_kg_m2, inertia), "mass_min_kg": m_min,
        "mass_max_kg": m_max, "mass_hat_initial_kg": m_hat, "tilt_max_rad": tilt,
    }  # fmt: skip
    if s < 1.0:
        smc_changes.update(
            c2=smc.c2 * s, eta2=smc.eta2 * s, lambda2=tuple(v * s for v in smc.lambda2),
        )  # fmt: skip
    pid = gains.pid
    pid_changes: dict = {
        "nominal_inertia_kg_m2": _own_inertia(pid.nominal_inertia_kg_m2, inertia),
        "hover_mass_kg": _own_mass(
            pid.hover_mass_kg, mass, _tuned_elsewhere(pid.nominal_inertia_kg_m2, inertia)
        ),
        "tilt_max_rad": min(pid.tilt_max_rad, tilt_cap),
    }  # fmt: skip
    se3 = gains.se3
    se3_changes: dict = {
        "nominal_inertia_kg_m2": _own_inertia(se3.nominal_inertia_kg_m2, inertia),
        "mass_kg": _own_mass(se3.mass_kg, mass, _tuned_elsewhere(se3.nominal_inertia_kg_m2, inertia)),
        "tilt_max_rad": min(se3.tilt_max_rad, tilt_cap),
    }  # fmt: skip
    if s < 1.0:
        pid_changes.update(
            rate_p=tuple(v * s for v in pid.rate_p), rate_i=tuple(v * s * s for v in pid.rate_i),
            att_p=tuple(v * s for v in pid.att_p),
        )  # fmt: skip
        se3_changes.update(
            k_w=tuple(v * s for v in se3.k_w), k_r=tuple(v * s * s for v in se3.k_r),
            k_ri=tuple(v * s**3 for v in se3.k_ri),
        )  # fmt: skip
    return dataclasses.replace(
        gains,
        smc=_replace_changed(smc, smc_changes),
        pid=_replace_changed(pid, pid_changes),
        se3=_replace_changed(se3, se3_changes),
    )


def _replace_changed(obj: object, changes: dict) -> object:
    """``obj`` with the changes that differ from its values (the very object when none does)."""
    diff = {k: v for k, v in changes.items() if getattr(obj, k) != v}
    return dataclasses.replace(obj, **diff) if diff else obj
