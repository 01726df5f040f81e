"""The compiled closed loop's array layouts, shared by the kernels (`closed_loop_kernels`, which read
them as compile-time constants) and their Python driver (`closed_loop`). No numba here."""

from __future__ import annotations

# per-vehicle integers (the ``iv`` array)
I_STEP, I_GROUND, I_STATUS, I_TICKS, I_SAT, I_INVALID_CMD, I_REC, I_HZ = range(8)
N_INTS = 8
DIVERGED = 1
DIVERGED_POS_M = 1.0e6  # a run whose position leaves this box diverged (this loop and simulate's)
# the reference (``trs``): kind, then Spiral's r, ω, centre (3), climb, ψ_d, r·ω, r·ω², r·ω³ or Hover's
# point (3), ψ_d
T_KIND, T_SPIRAL, T_HOVER = 0, 0.0, 1.0
N_REF = 12
# a full recorded row: `simulate.run_setup`'s columns, vectors flattened
COLUMNS: tuple[tuple[str, int], ...] = (
    ("t_s", 1), ("t_us", 1), ("pos_enu_m", 3), ("vel_enu_mps", 3), ("ref_enu_m", 3), ("err_enu_m", 3),
    ("err_norm_m", 1), ("euler_rad", 3), ("euler_cmd_rad", 3), ("u1_n", 1), ("u2_nm", 3),
    ("torque_flu_nm", 3), ("mass_hat_kg", 1), ("d_hat_f_n", 3), ("sigma1", 3), ("sigma2", 3),
    ("thrust_saturated", 1), ("armed", 1), ("true_mass_kg", 1), ("true_d_f_n", 3), ("true_d_tau_nm", 3),
)  # fmt: skip
R_FULL = sum(n for _, n in COLUMNS)
SENSOR_LEN = 49  # quav_sitl.physics.compiled._S_LEN (`now` writes there); a test holds the two equal
