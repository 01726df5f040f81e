"""The controller process's parameter table and the MAVLink parameter protocol, PX4-style.

`ParameterTable` binds MAVLink parameter ids to three sources and answers PARAM_REQUEST_LIST,
PARAM_REQUEST_READ and PARAM_SET with PARAM_VALUE messages (pymavlink objects, sent by the glue in
`firmware_bridge.gcs.station`) plus warnings for a STATUSTEXT. Its order, `ParameterTable.names`, is
the param_index: the flight settings, the identity, then the SMC, PID and SE(3) gains, each in the
order of its dataclass's fields.

**Flight settings** (`firmware_bridge.settings.FlightSettings`, mutable, read by the commander on
every tick) under PX4's names and meanings, so that MAVSDK and QGroundControl read and write them
unmodified. Where PX4 encodes a choice as an integer the table maps it onto FlightSettings' strings:
COM_OBL_ACT 0 land, 1 hold, 2 return; NAV_DLL_ACT 0 disabled, 1 hold, 2 return, 3 land. PX4's
"negative disables" values of COM_DISARM_LAND, COM_DISARM_PRFLT and BAT1_CAPACITY (−1) are outside
the ranges here: FlightSettings gives them no such meaning. BAT1_V_EMPTY must stay below
BAT1_V_CHARGED.

**Identity**, read-only: MAV_SYS_ID (the vehicle's system id), MAV_TYPE (2, MAV_TYPE_QUADROTOR) and
SYS_AUTOSTART (PX4's airframe number: 4001 "Generic Quadcopter" (X) by default; `autostart_for` gives
5001, "Generic Quadcopter +", for a vehicle whose rotors sit on the body axes).

**Gains** (`quav_sitl.contracts.params.ControllerGains`): every numeric field of `SmcGains` under ``SMC_``,
`PidGains` under ``PID_``, `Se3Gains` under ``SE3_`` (string fields, e.g. attitude_gain_scaling, are
not parameters). The name is prefix + the field's abbreviation from the table below (units dropped,
upper case), and a Vec3 field becomes three parameters with the suffixes ``_X``, ``_Y``, ``_Z``: the
world (ENU) x, y, z axes for position-loop gains, roll, pitch, yaw (body x, y, z) for attitude and
rate gains and inertias. Every name is at most 16 characters (MAVLink's param_id).

    SMC_  c1 C1 · lambda1 LAM1 · gamma1 GAM1 · gamma2 GAM2 · c2 C2 · eta2 ETA2 · lambda2 LAM2 ·
          boundary_layer BND_LAYER · mass_min_kg MASS_MIN · mass_max_kg MASS_MAX ·
          mass_hat_initial_kg MASS_INIT · d_hat_max_n DHAT_MAX · tilt_max_rad TILT_MAX ·
          differentiator_eps_s DIFF_EPS · nominal_inertia_kg_m2 INERTIA
    PID_  pos_p POS_P · vel_p VEL_P · vel_i VEL_I · vel_d VEL_D · vel_max_mps VEL_MAX ·
          vel_i_max_mps2 VEL_I_MAX · att_p ATT_P · rate_max_rad_s RATE_MAX · rate_p RATE_P ·
          rate_i RATE_I · rate_d RATE_D · rate_i_max_rad_s2 RATE_I_MAX · tilt_max_rad TILT_MAX ·
          hover_mass_kg HOVER_MASS · nominal_inertia_kg_m2 INERTIA
    SE3_  k_x KX · k_v KV · k_i KI · i_max_mps2 I_MAX · k_r KR · k_w KW · k_ri KRI ·
          ri_max_rad_s2 RI_MAX · tilt_max_rad TILT_MAX · mass_kg MASS · nominal_inertia_kg_m2 INERTIA

A gain is set by building new gains with `dataclasses.replace`, so the dataclass's own validation
applies (its refusal is the PARAM_SET's refusal), and handing them to ``controller.set_gains``, which
takes effect on the next control step without resetting the controller. A controller without
``set_gains`` (a user's own class) cannot change gains in flight: the PARAM_SET is refused and the
value in force stays (the table always shows what the controller runs). With ``controller=None`` (no
controller running yet) gains are only stored; the glue builds the next controller from `gains`.

Protocol details, as PX4 does them:

- Floats are MAV_PARAM_TYPE_REAL32. Integers are MAV_PARAM_TYPE_INT32 in PX4's BYTEWISE encoding
  (the int32's four bytes read as the float32 param_value: `encode_int_bytewise`,
  `decode_int_bytewise`); a PARAM_SET is decoded by the parameter's own type, whatever its
  param_type says.
- PARAM_SET of an unknown name: no reply (PX4 ignores it), a warning. Refused (read-only, not
  finite, out of range, not one of an enumeration's values, refused by the gains' dataclass, or a
  controller that cannot take new gains): PARAM_VALUE with the value still in force, and a warning.
  Accepted: PARAM_VALUE with the new value. A PARAM_SET that echoes the float32 image of the value in
  force (a ground station writing back what it read) keeps the exact value in force.
- Float ranges are checked against the bounds and their float32 images, so a bound written through
  the float32 wire is accepted.
- PARAM_REQUEST_READ of an unknown name or index: no reply and no warning (ground stations probe).
- Messages for another system (target_system not 0 or ours) or component (not 0 or 1) are ignored.
- PARAM_REQUEST_LIST answers with every parameter at once; pacing them on the link is the glue's job.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal, Protocol, runtime_checkable

from pymavlink.dialects.v20 import common

from firmware_bridge.settings import FlightSettings
from quav_sitl.contracts.config import InvalidValue
from quav_sitl.contracts.params import ControllerGains, Vehicle

ParamKind = Literal["real32", "int32"]
Source = Literal["settings", "identity", "smc", "pid", "se3"]
GainGroup = Literal["smc", "pid", "se3"]

MAV_TYPE_QUADROTOR = 2
AUTOSTART_QUAD_X = 4001  # PX4 "Generic Quadcopter"
AUTOSTART_QUAD_PLUS = 5001  # PX4 "Generic Quadcopter +"
PARAM_ID_MAX_LEN = 16
AXES = ("X", "Y", "Z")

# read-only mappings: no mutable module globals
OFFBOARD_LOSS_ACTIONS: Mapping[int, str] = MappingProxyType(
    {0: "land", 1: "hold", 2: "return"}
)  # COM_OBL_ACT
DATALINK_LOSS_ACTIONS: Mapping[int, str] = MappingProxyType(
    {0: "disabled", 1: "hold", 2: "return", 3: "land"}
)  # NAV_DLL_ACT

# PX4 name, FlightSettings field, kind, min, max, meaning
_SETTINGS: tuple[tuple[str, str, ParamKind, float, float, str], ...] = (
    ("MIS_TAKEOFF_ALT", "takeoff_alt_m", "real32", 0.5, 100.0, "take-off height above home, m"),
    ("RTL_RETURN_ALT", "rtl_return_alt_m", "real32", 0.0, 150.0, "return climbs to this above home, m"),
    ("NAV_ACC_RAD", "acceptance_radius_m", "real32", 0.05, 200.0, "waypoint acceptance radius, m"),
    ("MPC_XY_CRUISE", "cruise_speed_mps", "real32", 0.1, 20.0, "mission/return/reposition speed, m/s"),
    ("MPC_XY_VEL_MAX", "max_speed_mps", "real32", 0.1, 20.0, "fastest offboard setpoint followed, m/s"),
    ("MPC_TKO_SPEED", "takeoff_speed_mps", "real32", 0.1, 5.0, "take-off climb rate, m/s"),
    ("MPC_LAND_SPEED", "land_speed_mps", "real32", 0.1, 3.0, "landing descent rate, m/s"),
    ("COM_OF_LOSS_T", "offboard_loss_timeout_s", "real32", 0.0, 60.0, "offboard setpoint loss time, wall s"),
    ("COM_OBL_ACT", "offboard_loss_action", "int32", 0, 2, "offboard loss: 0 land, 1 hold, 2 return"),
    ("COM_DL_LOSS_T", "datalink_loss_timeout_s", "real32", 5.0, 300.0, "GCS heartbeat loss time, wall s"),
    (
        "NAV_DLL_ACT",
        "datalink_loss_action",
        "int32",
        0,
        3,
        "datalink loss: 0 disabled, 1 hold, 2 return, 3 land",
    ),
    ("COM_DISARM_LAND", "disarm_land_s", "real32", 0.0, 20.0, "disarm this long after landing, sim s"),
    ("COM_DISARM_PRFLT", "disarm_preflight_s", "real32", 0.0, 30.0, "disarm if idle on ground, sim s"),
    ("BAT1_CAPACITY", "battery_capacity_mah", "real32", 1.0, 100000.0, "battery capacity, mAh"),
    ("BAT1_N_CELLS", "battery_cells", "int32", 1, 16, "battery cells in series"),
    ("BAT1_V_CHARGED", "battery_v_charged", "real32", 3.0, 5.0, "cell voltage when full, V"),
    ("BAT1_V_EMPTY", "battery_v_empty", "real32", 2.5, 4.5, "cell voltage when empty, V"),
    ("MIS_DIST_1WP", "mission_first_wp_max_m", "real32", 0.0, 1e4, "first item from home, at most m; 0: off"),
    ("MIS_DIST_WPS", "mission_between_wps_max_m", "real32", 0.0, 1e4, "items apart, at most m; 0: off"),
)
_ENUMS: Mapping[str, Mapping[int, str]] = MappingProxyType(
    {"COM_OBL_ACT": OFFBOARD_LOSS_ACTIONS, "NAV_DLL_ACT": DATALINK_LOSS_ACTIONS}
)

# per group: field, abbreviation, Vec3?, min, max, meaning, in the dataclass's field order
_GAINS: tuple[tuple[GainGroup, tuple[tuple[str, str, bool, float, float, str], ...]], ...] = (
    (
        "smc",
        (
            ("c1", "C1", False, 0.0, 100.0, "outer-loop gain c1, 1/s"),
            ("lambda1", "LAM1", True, 0.0, 100.0, "position surface slope λ1, 1/s"),
            ("gamma1", "GAM1", False, 0.0, 100.0, "d̂_F adaptation rate γ1"),
            ("gamma2", "GAM2", False, 0.0, 100.0, "m̂ adaptation rate γ2"),
            ("c2", "C2", False, 0.0, 1000.0, "inner-loop gain c2"),
            ("eta2", "ETA2", False, 0.0, 1000.0, "switching gain η2"),
            ("lambda2", "LAM2", True, 0.0, 1000.0, "attitude surface slope λ2 (roll/pitch/yaw), 1/s"),
            ("boundary_layer", "BND_LAYER", False, 0.0, 100.0, "boundary layer Φ of sat(σ2/Φ)"),
            ("mass_min_kg", "MASS_MIN", False, 0.0, 100.0, "m̂ lower bound, kg"),
            ("mass_max_kg", "MASS_MAX", False, 0.0, 100.0, "m̂ upper bound, kg"),
            ("mass_hat_initial_kg", "MASS_INIT", False, 0.0, 100.0, "m̂ at reset, kg"),
            ("d_hat_max_n", "DHAT_MAX", True, 0.0, 1000.0, "d̂_F box bound (ENU), N"),
            ("tilt_max_rad", "TILT_MAX", False, 0.0, 1.5, "commanded tilt limit, rad"),
            ("differentiator_eps_s", "DIFF_EPS", False, 0.0, 1.0, "differentiator ε (eq. 59), s"),
            (
                "nominal_inertia_kg_m2",
                "INERTIA",
                True,
                0.0,
                10.0,
                "nominal inertia I0 (roll/pitch/yaw), kg·m²",
            ),
        ),
    ),
    (
        "pid",
        (
            ("pos_p", "POS_P", True, 0.0, 100.0, "position P (ENU), 1/s"),
            ("vel_p", "VEL_P", True, 0.0, 100.0, "velocity P (ENU), 1/s"),
            ("vel_i", "VEL_I", True, 0.0, 1000.0, "velocity I (ENU), 1/s²"),
            ("vel_d", "VEL_D", True, 0.0, 100.0, "velocity D (ENU)"),
            ("vel_max_mps", "VEL_MAX", True, 0.0, 50.0, "velocity setpoint limit (ENU), m/s"),
            ("vel_i_max_mps2", "VEL_I_MAX", False, 0.0, 100.0, "velocity integrator bound, m/s²"),
            ("att_p", "ATT_P", True, 0.0, 100.0, "attitude P (roll/pitch/yaw), 1/s"),
            ("rate_max_rad_s", "RATE_MAX", True, 0.0, 50.0, "rate setpoint limit (roll/pitch/yaw), rad/s"),
            ("rate_p", "RATE_P", True, 0.0, 1000.0, "rate P (roll/pitch/yaw), 1/s"),
            ("rate_i", "RATE_I", True, 0.0, 10000.0, "rate I (roll/pitch/yaw), 1/s²"),
            ("rate_d", "RATE_D", True, 0.0, 100.0, "rate D (roll/pitch/yaw)"),
            ("rate_i_max_rad_s2", "RATE_I_MAX", False, 0.0, 10000.0, "rate integrator bound, rad/s²"),
            ("tilt_max_rad", "TILT_MAX", False, 0.0, 1.5, "tilt limit, rad"),
            ("hover_mass_kg", "HOVER_MASS", False, 0.0, 100.0, "mass of the thrust feed-forward, kg"),
            ("nominal_inertia_kg_m2", "INERTIA", True, 0.0, 10.0, "nominal inertia (roll/pitch/yaw), kg·m²"),
        ),
    ),
    (
        "se3",
        (
            ("k_x", "KX", True, 0.0, 1000.0, "position gain k_x (ENU), 1/s²"),
            ("k_v", "KV", True, 0.0, 1000.0, "velocity gain k_v (ENU), 1/s"),
            ("k_i", "KI", True, 0.0, 1000.0, "position integral gain k_i (ENU), 1/s³"),
            ("i_max_mps2", "I_MAX", False, 0.0, 100.0, "position integrator bound, m/s²"),
            ("k_r", "KR", True, 0.0, 100000.0, "attitude gain k_R (roll/pitch/yaw), 1/s²"),
            ("k_w", "KW", True, 0.0, 10000.0, "rate gain k_Ω (roll/pitch/yaw), 1/s"),
            ("k_ri", "KRI", True, 0.0, 1000000.0, "attitude integral gain k_RI (roll/pitch/yaw), 1/s³"),
            ("ri_max_rad_s2", "RI_MAX", False, 0.0, 10000.0, "attitude integrator bound, rad/s²"),
            ("tilt_max_rad", "TILT_MAX", False, 0.0, 1.5, "tilt limit, rad"),
            ("mass_kg", "MASS", False, 0.0, 100.0, "nominal mass, kg"),
            ("nominal_inertia_kg_m2", "INERTIA", True, 0.0, 10.0, "nominal inertia (roll/pitch/yaw), kg·m²"),
        ),
    ),
)
_GAIN_GROUPS = tuple(group for group, _ in _GAINS)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its MAVLink id, type, range, meaning and where its value lives."""

    name: str
    kind: ParamKind
    min_value: float
    max_value: float
    meaning: str
    source: Source
    field: str  # FlightSettings field, gains field, or the identity's name
    axis: int | None = None  # the component of a Vec3 gain
    choices: Mapping[int, str] | None = None  # an integer enumeration ↔ FlightSettings' strings

    @property
    def read_only(self) -> bool:
        return self.source == "identity"

    @property
    def mav_type(self) -> int:
        return common.MAV_PARAM_TYPE_REAL32 if self.kind == "real32" else common.MAV_PARAM_TYPE_INT32


def _build_specs() -> tuple[ParamSpec, ...]:
    specs = [
        ParamSpec(name, kind, lo, hi, meaning, "settings", field, choices=_ENUMS.get(name))
        for name, field, kind, lo, hi, meaning in _SETTINGS
    ]
    specs += [
        ParamSpec("MAV_SYS_ID", "int32", 1, 255, "MAVLink system id (read-only)", "identity", "system_id"),
        ParamSpec("MAV_TYPE", "int32", 0, 255, "MAV_TYPE: 2 quadrotor (read-only)", "identity", "mav_type"),
        ParamSpec(
            "SYS_AUTOSTART", "int32", 0, 9_999_999, "PX4 airframe (read-only)", "identity", "autostart"
        ),
    ]
    for group, rows in _GAINS:
        prefix = group.upper() + "_"
        for field, abbrev, is_vec, lo, hi, meaning in rows:
            if is_vec:
                specs += [
                    ParamSpec(f"{prefix}{abbrev}_{ax}", "real32", lo, hi, meaning, group, field, axis=i)
                    for i, ax in enumerate(AXES)
                ]
            else:
                specs.append(ParamSpec(prefix + abbrev, "real32", lo, hi, meaning, group, field))
    return tuple(specs)


PARAMS: tuple[ParamSpec, ...] = _build_specs()


# ------------------------------------------------------------------------------------- int encoding

_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


def _is_signalling_nan_bits(u: int) -> bool:
    """float32 bits (unsigned) of a signalling NaN: exponent all ones, quiet bit clear, mantissa ≠ 0."""
    return (u & 0x7F800000) == 0x7F800000 and not (u & 0x00400000) and bool(u & 0x003FFFFF)


def encode_int_bytewise(value: int) -> float:
    """PX4's BYTEWISE encoding: the int32's four bytes read as a float32 (the PARAM_VALUE param_value).

    Exact for every int32 except the 2²³−2 whose bytes are a float32 signalling NaN (a Python float
    cannot hold one: converting it sets the quiet bit); those raise ValueError. No parameter's range
    comes near them (|value| ≥ 2,139,095,041).
    """
    if not _INT32_MIN <= value <= _INT32_MAX:
        raise ValueError(f"{value} is not an int32")
    raw = struct.pack("<i", value)
    if _is_signalling_nan_bits(struct.unpack("<I", raw)[0]):
        raise ValueError(f"{value} is a float32 signalling NaN bytewise and cannot be encoded")
    return struct.unpack("<f", raw)[0]


def decode_int_bytewise(value: float) -> int:
    """The inverse of `encode_int_bytewise`: a float32's four bytes read as an int32."""
    try:
        raw = struct.pack("<f", value)
    except OverflowError as exc:  # a double beyond float32: never off the wire
        raise ValueError(f"{value!r} is not a float32") from exc
    return struct.unpack("<i", raw)[0]


def _f32(value: float) -> float:
    """``value`` rounded to float32 (±inf beyond its range)."""
    try:
        return struct.unpack("<f", struct.pack("<f", value))[0]
    except OverflowError:
        return math.copysign(math.inf, value)


def _fmt(value: float) -> str:
    if isinstance(value, int):
        return str(value)
    return f"{value:.7g}"


def autostart_for(vehicle: Vehicle) -> int:
    """SYS_AUTOSTART for a vehicle: 5001 ("+") when every rotor lies on a body axis, else 4001 (X)."""
    plus = all(
        min(abs(r.position_m[0]), abs(r.position_m[1]))
        <= 1e-6 * max(abs(r.position_m[0]), abs(r.position_m[1]))
        for r in vehicle.rotors
    )
    return AUTOSTART_QUAD_PLUS if plus else AUTOSTART_QUAD_X


# ------------------------------------------------------------------------------------------- table


@runtime_checkable
class GainsSettable(Protocol):
    """A controller whose gains can change in flight (the built-in SMC, PID and SE(3))."""

    def set_gains(self, gains: ControllerGains) -> None: ...


@dataclass(frozen=True)
class SetResult:
    """The outcome of a set: the value now in force, and why a refused value was refused."""

    accepted: bool
    value: float | int
    reason: str = ""


class ParameterTable:
    """The parameters of one vehicle and the MAVLink parameter protocol over them (module docstring)."""

    def __init__(
        self,
        *,
        settings: FlightSettings,
        gains: ControllerGains,
        controller: Any,
        system_id: int,
        autostart: int = AUTOSTART_QUAD_X,
    ) -> None:
        if not 1 <= system_id <= 255:
            raise ValueError(f"system_id must be in [1, 255], got {system_id!r}")
        for name, choices in _ENUMS.items():
            field = self._spec_named(name).field
            if getattr(settings, field) not in choices.values():
                raise ValueError(
                    f"FlightSettings.{field} = {getattr(settings, field)!r} has no {name} value "
                    f"({_choices_text(choices)})"
                )
        self.settings = settings
        self.controller = controller
        self.system_id = system_id
        self._identity = {"system_id": system_id, "mav_type": MAV_TYPE_QUADROTOR, "autostart": autostart}
        self._gains = gains
        self.names: tuple[str, ...] = tuple(p.name for p in PARAMS)
        self._index = {p.name: i for i, p in enumerate(PARAMS)}
        # (group, dataclass key as InvalidValue names it) → parameter name, for refusal messages
        self._key_names: dict[tuple[str, str], str] = {
            (p.source, p.field if p.axis is None else f"{p.field}[{p.axis}]"): p.name
            for p in PARAMS
            if p.source in _GAIN_GROUPS
        }
        self.counters: collections.Counter[str] = collections.Counter()

    @staticmethod
    def _spec_named(name: str) -> ParamSpec:
        return next(p for p in PARAMS if p.name == name)

    @property
    def gains(self) -> ControllerGains:
        """The gains in force (after every accepted set)."""
        return self._gains

    def spec(self, name: str) -> ParamSpec:
        """The parameter ``name``'s spec; KeyError for an unknown name."""
        return PARAMS[self._index[name]]

    # ------------------------------------------------------------------------------- get and set

    def get(self, name: str) -> float | int:
        """The value in force; KeyError for an unknown name."""
        return self._value(self.spec(name))

    def _value(self, spec: ParamSpec) -> float | int:
        if spec.source == "identity":
            return self._identity[spec.field]
        if spec.source == "settings":
            raw = getattr(self.settings, spec.field)
            if spec.choices is not None:
                # an action outside the enumeration (set behind the table's back) reads as −1
                return next((k for k, v in spec.choices.items() if v == raw), -1)
            return int(raw) if spec.kind == "int32" else float(raw)
        value = getattr(getattr(self._gains, spec.source), spec.field)
        return float(value if spec.axis is None else value[spec.axis])

    def set(self, name: str, value: float) -> SetResult:
        """Set ``name`` to ``value`` (the real value, not its bytewise encoding); KeyError for an unknown
        name. A refusal leaves everything as it was."""
        spec = self.spec(name)
        current = self._value(spec)
        reason = self._check(spec, value)
        if not reason:
            if value == current or (spec.kind == "real32" and value == _f32(current)):
                return SetResult(True, current)  # unchanged (or the float32 echo of the value in force)
            if spec.source == "settings":
                reason = self._set_setting(spec, value)
            else:
                reason = self._set_gain(spec, float(value))
        if reason:
            self.counters["param_set_refused"] += 1
            return SetResult(False, current, reason)
        self.counters["param_set_accepted"] += 1
        return SetResult(True, self._value(spec))

    def _check(self, spec: ParamSpec, value: float) -> str:
        """Why ``value`` cannot be set, before any dataclass sees it ("" if it may)."""
        if spec.read_only:
            return "read-only"
        if not isinstance(value, int | float) or isinstance(value, bool):
            return "not a number"
        if not math.isfinite(value):
            return "not a finite number"
        if spec.kind == "int32" and value != int(value):
            return "not an integer"
        if spec.choices is not None:
            if int(value) not in spec.choices:
                return f"not one of {_choices_text(spec.choices)}"
            return ""
        lo, hi = spec.min_value, spec.max_value
        if not min(lo, _f32(lo)) <= value <= max(hi, _f32(hi)):
            return f"out of range [{_fmt(lo)}, {_fmt(hi)}]"
        return ""

    def _set_setting(self, spec: ParamSpec, value: float) -> str:
        s = self.settings
        if spec.choices is not None:
            setattr(s, spec.field, spec.choices[int(value)])
            return ""
        if spec.name == "BAT1_V_EMPTY" and not value < s.battery_v_charged:
            return f"must be < BAT1_V_CHARGED ({_fmt(s.battery_v_charged)})"
        if spec.name == "BAT1_V_CHARGED" and not value > s.battery_v_empty:
            return f"must be > BAT1_V_EMPTY ({_fmt(s.battery_v_empty)})"
        setattr(s, spec.field, int(value) if spec.kind == "int32" else float(value))
        return ""

    def _set_gain(self, spec: ParamSpec, value: float) -> str:
        group = getattr(self._gains, spec.source)
        new_field: float | tuple[float, ...] = value
        if spec.axis is not None:
            vec = list(getattr(group, spec.field))
            vec[spec.axis] = value
            new_field = tuple(vec)
        try:
            new_group = dataclasses.replace(group, **{spec.field: new_field})
        except InvalidValue as exc:
            other = self._key_names.get((spec.source, exc.key))
            return exc.message if other in (None, spec.name) else f"{other} {exc.message}"
        except ValueError as exc:
            return str(exc)
        new_gains = dataclasses.replace(self._gains, **{spec.source: new_group})
        if self.controller is not None:
            if not isinstance(self.controller, GainsSettable):
                kind = getattr(self.controller, "name", type(self.controller).__name__)
                return f"controller '{kind}' cannot change gains in flight (no set_gains)"
            try:
                self.controller.set_gains(new_gains)
            except Exception as exc:  # a user's controller: its refusal, never a crash
                return f"controller refused: {exc}"
        self._gains = new_gains
        return ""

    # ---------------------------------------------------------------------------------- protocol

    def value_message(self, index: int) -> common.MAVLink_param_value_message:
        """PARAM_VALUE for the parameter at ``index``."""
        spec = PARAMS[index]
        value = self._value(spec)
        wire = encode_int_bytewise(int(value)) if spec.kind == "int32" else float(value)
        return common.MAVLink_param_value_message(
            param_id=spec.name.encode("ascii"),
            param_value=wire,
            param_type=spec.mav_type,
            param_count=len(PARAMS),
            param_index=index,
        )

    def handle(self, msg: Any) -> tuple[list[Any], list[str]]:
        """Answer one decoded pymavlink message: (PARAM_VALUE replies, warnings for a STATUSTEXT)."""
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return [], []
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, 1):
            self.counters["param_other_target"] += 1
            return [], []
        if kind == "PARAM_REQUEST_LIST":
            self.counters["param_list"] += 1
            return [self.value_message(i) for i in range(len(PARAMS))], []
        if kind == "PARAM_REQUEST_READ":
            return self._read(msg), []
        return self._param_set(msg)

    def _read(self, msg: Any) -> list[Any]:
        if msg.param_index >= 0:
            index: int | None = msg.param_index if msg.param_index < len(PARAMS) else None
        else:  # −1: by param_id
            index = self._index.get(_param_id(msg.param_id))
        if index is None:
            self.counters["param_unknown"] += 1
            return []
        self.counters["param_read"] += 1
        return [self.value_message(index)]

    def _param_set(self, msg: Any) -> tuple[list[Any], list[str]]:
        name = _param_id(msg.param_id)
        index = self._index.get(name)
        if index is None:
            self.counters["param_unknown"] += 1
            return [], [f"PARAM_SET {name}: unknown parameter, ignored"]
        spec = PARAMS[index]
        # decoded by the parameter's own type, whatever param_type says (PX4)
        value: float | int = (
            decode_int_bytewise(msg.param_value) if spec.kind == "int32" else float(msg.param_value)
        )
        result = self.set(name, value)
        warnings = []
        if not result.accepted:
            warnings.append(
                f"PARAM_SET {name}={_fmt(value)} refused: {result.reason}; kept {_fmt(result.value)}"
            )
        return [self.value_message(index)], warnings


def _param_id(raw: str | bytes) -> str:
    """A param_id as pymavlink delivers it (str, or bytes when built by hand), NULs stripped."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


def _choices_text(choices: Mapping[int, str]) -> str:
    return ", ".join(f"{k} {v}" for k, v in choices.items())
