"""The parameter table and protocol (firmware_bridge.gcs.params) and the controllers' set_gains.

Messages are real pymavlink ones, packed by one MAVLink endpoint and parsed by another, as a link
would deliver them.
"""

from __future__ import annotations

import dataclasses
import math
import re
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common

from firmware_bridge.control import ControlCommand, ReferencePoint, VehicleState, make_controller
from firmware_bridge.gcs.params import (
    AUTOSTART_QUAD_PLUS,
    AUTOSTART_QUAD_X,
    PARAMS,
    ParameterTable,
    SetResult,
    autostart_for,
    decode_int_bytewise,
    encode_int_bytewise,
)
from firmware_bridge.settings import FlightSettings
from quav_sitl.contracts.params import (
    ControllerGains,
    PidGains,
    Se3Gains,
    SmcGains,
    load_gains,
    load_setup,
    load_vehicle,
)

SETUP = load_setup("sitl-time-varying")
SYSID = 1
REAL32, INT32 = common.MAV_PARAM_TYPE_REAL32, common.MAV_PARAM_TYPE_INT32


def _controller(spec: str = "smc") -> Any:
    return make_controller(spec, gains=SETUP.gains, vehicle=SETUP.vehicle, rate_hz=250, mode="realistic")


def _table(controller: Any = None, *, spec: str = "smc") -> ParameterTable:
    ctrl = _controller(spec) if controller is None else controller
    return ParameterTable(settings=FlightSettings(), gains=SETUP.gains, controller=ctrl, system_id=SYSID)


def _over_the_link(msg: Any) -> Any:
    """``msg`` packed by a ground station (255/190) and parsed by the vehicle, as a link delivers it."""
    data = msg.pack(common.MAVLink(None, 255, 190))
    received = common.MAVLink(None, SYSID, 1).parse_buffer(data)
    assert received is not None and len(received) == 1
    return received[0]


def _replies_over_the_link(replies: list[Any]) -> list[Any]:
    """Replies packed by the vehicle and parsed by a ground station."""
    enc = common.MAVLink(None, SYSID, 1)
    dec = common.MAVLink(None, 255, 190)
    out = []
    for m in replies:
        out += dec.parse_buffer(m.pack(enc)) or []
    return out


def _param_set(
    name: str, value: float, param_type: int = REAL32, *, target: int = SYSID, comp: int = 1
) -> Any:
    return _over_the_link(
        common.MAVLink_param_set_message(
            target_system=target,
            target_component=comp,
            param_id=name.encode("ascii"),
            param_value=value,
            param_type=param_type,
        )
    )


def _read(*, index: int = -1, name: str = "", target: int = SYSID) -> Any:
    return _over_the_link(
        common.MAVLink_param_request_read_message(
            target_system=target, target_component=1, param_id=name.encode("ascii"), param_index=index
        )
    )


def _list(*, target: int = SYSID, comp: int = 1) -> Any:
    return _over_the_link(
        common.MAVLink_param_request_list_message(target_system=target, target_component=comp)
    )


def _hover_state(t_s: float = 0.0) -> VehicleState:
    z = (0.0, 0.0, 0.0)
    return VehicleState(t_s, (0.0, 0.0, 2.0), z, z, z, z)


def _flying_state(k: int) -> VehicleState:
    """A varying state off the reference (so integrators, m̂, d̂_F and differentiators all move)."""
    t = 0.004 * k
    return VehicleState(
        t,
        (0.3 + 0.1 * math.sin(t), -0.2 + 0.05 * k * 0.004, 1.5),
        (0.1, 0.02 * math.cos(3 * t), -0.2),
        (0.05 * math.sin(5 * t), -0.02, 0.4),
        (0.1, 0.0, 0.01),
        (0.1, 0.01 * k % 3, 0.0),
    )


# near enough that no controller saturates along _flying_state (a saturated U1 hides gain changes)
REF = ReferencePoint(pos_enu_m=(0.5, -0.1, 1.7), vel_enu_mps=(0.1, 0.0, 0.0), yaw_rad=0.3)


def _bits(cmd: ControlCommand) -> tuple[str, ...]:
    """Every number of a command, exactly (NaN-safe: float.hex)."""
    out: list[str] = []
    for f in dataclasses.fields(cmd):
        v = getattr(cmd, f.name)
        out += [float(x).hex() for x in v] if isinstance(v, tuple) else [float(v).hex()]
    return tuple(out)


# ------------------------------------------------------------------------------------ the names


def test_names_are_mavlink_param_ids() -> None:
    names = [p.name for p in PARAMS]
    assert len(names) == len(set(names))
    for name in names:
        assert len(name) <= 16, name
        assert re.fullmatch(r"[A-Z][A-Z0-9_]*", name), name
    assert _table().names == tuple(names)


def test_every_numeric_gain_field_is_a_parameter_and_strings_are_not() -> None:
    names = set(_table().names)
    for prefix, sub in (("SMC_", SETUP.gains.smc), ("PID_", SETUP.gains.pid), ("SE3_", SETUP.gains.se3)):
        exposed = {(p.field, p.axis) for p in PARAMS if p.source == prefix[:3].lower()}
        for f in dataclasses.fields(sub):
            value = getattr(sub, f.name)
            if isinstance(value, str):
                assert not any(p.field == f.name for p in PARAMS)
            elif isinstance(value, tuple):
                assert {(f.name, i) for i in range(3)} <= exposed, f.name
            else:
                assert (f.name, None) in exposed, f.name
        assert all(p.name.startswith(prefix) for p in PARAMS if p.source == prefix[:3].lower())
    assert {"SMC_C1", "SMC_LAM1_X", "SMC_LAM2_Z", "PID_RATE_I_MAX", "SE3_KRI_Y", "SE3_MASS"} <= names
    assert len(PARAMS) == 19 + 3 + 23 + 37 + 25


def test_px4_settings_names_and_identity() -> None:
    table = _table()
    assert table.names[:17] == (
        "MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "NAV_ACC_RAD", "MPC_XY_CRUISE", "MPC_XY_VEL_MAX",
        "MPC_TKO_SPEED", "MPC_LAND_SPEED", "COM_OF_LOSS_T", "COM_OBL_ACT", "COM_DL_LOSS_T", "NAV_DLL_ACT",
        "COM_DISARM_LAND", "COM_DISARM_PRFLT", "BAT1_CAPACITY", "BAT1_N_CELLS", "BAT1_V_CHARGED", "BAT1_V_EMPTY",
    )  # fmt: skip
    assert table.get("MIS_TAKEOFF_ALT") == 2.5
    assert table.get("COM_OBL_ACT") == 1  # hold
    assert table.get("NAV_DLL_ACT") == 2  # return
    assert table.get("BAT1_N_CELLS") == 4
    assert (table.get("MAV_SYS_ID"), table.get("MAV_TYPE"), table.get("SYS_AUTOSTART")) == (1, 2, 4001)
    with pytest.raises(KeyError):
        table.get("NOPE")
    assert autostart_for(load_vehicle("paper-plus")) == AUTOSTART_QUAD_PLUS
    assert autostart_for(load_vehicle("px4-quadx")) == AUTOSTART_QUAD_X


@pytest.mark.parametrize("gains_name", ["paper", "realistic"])
def test_defaults_and_shipped_gains_lie_in_their_ranges(gains_name: str) -> None:
    table = ParameterTable(
        settings=FlightSettings(), gains=load_gains(gains_name), controller=None, system_id=SYSID
    )
    for p in PARAMS:
        if p.source != "identity":
            assert p.min_value <= table.get(p.name) <= p.max_value, p.name


def test_settings_with_an_action_outside_the_enumeration_are_refused_at_construction() -> None:
    with pytest.raises(ValueError) as err:
        ParameterTable(
            settings=FlightSettings(offboard_loss_action="disabled"),
            gains=SETUP.gains,
            controller=None,
            system_id=SYSID,
        )
    assert str(err.value) == (
        "FlightSettings.offboard_loss_action = 'disabled' has no COM_OBL_ACT value (0 land, 1 hold, 2 return)"
    )
    with pytest.raises(ValueError, match=r"^system_id must be in \[1, 255\], got 0$"):
        ParameterTable(settings=FlightSettings(), gains=SETUP.gains, controller=None, system_id=0)


# ----------------------------------------------------------------------------------- list / read


def test_list_returns_every_param_once_with_index_and_count() -> None:
    table = _table()
    replies, warnings = table.handle(_list())
    assert warnings == []
    got = _replies_over_the_link(replies)
    n = len(table.names)
    assert [m.param_index for m in got] == list(range(n))
    assert [m.param_id for m in got] == list(table.names)
    assert {m.param_count for m in got} == {n}
    assert {m.get_type() for m in got} == {"PARAM_VALUE"}
    for m, p in zip(got, PARAMS, strict=True):
        assert m.param_type == (INT32 if p.kind == "int32" else REAL32)
        value = decode_int_bytewise(m.param_value) if p.kind == "int32" else m.param_value
        assert value == pytest.approx(table.get(p.name), rel=1e-7)
    assert table.counters["param_list"] == 1
    # a broadcast (target 0, component 0) is answered too
    assert len(table.handle(_list(target=0, comp=0))[0]) == n


def test_read_by_index_and_by_id() -> None:
    table = _table()
    i = table.names.index("SMC_C1")
    by_index, _ = table.handle(_read(index=i))
    by_id, _ = table.handle(_read(name="SMC_C1"))
    for replies in (by_index, by_id):
        (m,) = _replies_over_the_link(replies)
        assert (m.param_id, m.param_value, m.param_type, m.param_index, m.param_count) == (
            "SMC_C1", 4.0, REAL32, i, len(table.names)
        )  # fmt: skip
    (m,) = _replies_over_the_link(table.handle(_read(name="NAV_DLL_ACT"))[0])
    assert m.param_type == INT32 and decode_int_bytewise(m.param_value) == 2
    # param_id with trailing NULs, as a hand-built message may carry it
    raw = common.MAVLink_param_request_read_message(SYSID, 1, b"SMC_C1\x00\x00", -1)
    assert table.handle(raw)[0][0].param_index == i
    assert table.counters["param_read"] == 4


def test_read_of_unknown_name_or_index_is_silent() -> None:
    table = _table()
    assert table.handle(_read(name="NOPE")) == ([], [])
    assert table.handle(_read(index=len(table.names))) == ([], [])
    assert table.counters["param_unknown"] == 2


def test_messages_for_another_system_or_component_are_ignored() -> None:
    table = _table()
    assert table.handle(_list(target=2)) == ([], [])
    assert table.handle(_list(comp=5)) == ([], [])
    assert table.handle(_param_set("SMC_C1", 5.0, target=2)) == ([], [])
    assert table.handle(_read(name="SMC_C1", target=7)) == ([], [])
    assert table.gains.smc.c1 == 4.0
    assert table.counters["param_other_target"] == 4
    heartbeat = common.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    assert table.handle(_over_the_link(heartbeat)) == ([], [])


# --------------------------------------------------------------------------------------- set gains


def test_set_gain_changes_the_controller_and_its_next_output() -> None:
    ctrl, twin = _controller(), _controller()
    table = _table(ctrl)
    for k in range(10):
        assert _bits(ctrl.update(_flying_state(k), REF)) == _bits(twin.update(_flying_state(k), REF))
    m_hat = ctrl.position.m_hat
    replies, warnings = table.handle(_param_set("SMC_C1", 5.0))
    assert warnings == []
    (m,) = _replies_over_the_link(replies)
    assert (m.param_id, m.param_value, m.param_index) == ("SMC_C1", 5.0, table.names.index("SMC_C1"))
    assert table.gains.smc.c1 == 5.0 and table.get("SMC_C1") == 5.0
    assert ctrl.gains.c1 == 5.0 and ctrl.position.gains.c1 == 5.0
    assert ctrl.position.m_hat == m_hat  # no reset
    cmd, twin_cmd = ctrl.update(_flying_state(10), REF), twin.update(_flying_state(10), REF)
    assert not cmd.thrust_saturated and cmd.u1_n != twin_cmd.u1_n
    assert table.counters["param_set_accepted"] == 1


def test_set_vector_gain_component() -> None:
    ctrl = _controller()
    table = _table(ctrl)
    assert table.set("SMC_LAM2_Y", 25.0) == SetResult(True, 25.0, "")
    assert table.gains.smc.lambda2 == (20.0, 25.0, 20.0)
    assert ctrl.attitude.gains.lambda2 == (20.0, 25.0, 20.0)


def test_float32_values_from_the_wire_are_stored_as_sent() -> None:
    table = _table()
    replies, _ = table.handle(_param_set("SMC_GAM1", 0.6))
    f32 = struct.unpack("<f", struct.pack("<f", 0.6))[0]
    assert table.gains.smc.gamma1 == f32
    assert _replies_over_the_link(replies)[0].param_value == f32
    # writing back the float32 image of the value in force keeps the exact value (0.15, not 0.15000000596)
    gamma2_f32 = struct.unpack("<f", struct.pack("<f", 0.15))[0]
    assert table.handle(_param_set("SMC_GAM2", gamma2_f32))[1] == []
    assert table.gains.smc.gamma2 == 0.15


def test_out_of_range_is_refused_with_the_old_value_echoed() -> None:
    ctrl, twin = _controller(), _controller()
    table = _table(ctrl)
    replies, warnings = table.handle(_param_set("SMC_C1", -1.0))
    (m,) = _replies_over_the_link(replies)
    assert (m.param_id, m.param_value) == ("SMC_C1", 4.0)
    assert warnings == ["PARAM_SET SMC_C1=-1 refused: out of range [0, 100]; kept 4"]
    assert table.gains is SETUP.gains and ctrl.gains is SETUP.gains.smc
    assert _bits(ctrl.update(_flying_state(0), REF)) == _bits(twin.update(_flying_state(0), REF))
    assert table.counters["param_set_refused"] == 1


def test_refusals_of_the_gains_dataclass() -> None:
    table = _table()
    assert table.set("SMC_C1", 0.0) == SetResult(False, 4.0, "must be > 0, got 0.0")
    assert table.set("SMC_LAM1_Y", 0.0) == SetResult(False, 3.0, "must be > 0, got 0.0")
    # a cross-field rule names the parameter it guards
    assert table.set("SMC_MASS_MIN", 6.0) == SetResult(False, 0.5, "SMC_MASS_MAX must be > mass_min_kg (6.0)")
    assert table.set("SMC_MASS_MIN", 4.0) == SetResult(
        False, 0.5, "SMC_MASS_INIT must lie in [mass_min_kg, mass_max_kg] = [4.0, 5.0]"
    )
    assert table.set("SMC_MASS_MAX", 0.4) == SetResult(False, 5.0, "must be > mass_min_kg (0.5)")
    assert table.set("PID_TILT_MAX", 1.5) == SetResult(True, 1.5, "")
    _, warnings = table.handle(_param_set("SMC_C1", 0.0))
    assert warnings == ["PARAM_SET SMC_C1=0 refused: must be > 0, got 0.0; kept 4"]
    assert table.gains.smc == SETUP.gains.smc


def test_nan_and_infinity_are_refused() -> None:
    table = _table()
    for bad in (math.nan, math.inf, -math.inf):
        replies, warnings = table.handle(_param_set("SE3_KX_X", bad))
        assert _replies_over_the_link(replies)[0].param_value == 18.75
        assert warnings == [f"PARAM_SET SE3_KX_X={bad:.7g} refused: not a finite number; kept 18.75"]
    assert table.set("MIS_TAKEOFF_ALT", math.nan) == SetResult(False, 2.5, "not a finite number")
    assert table.gains is SETUP.gains


def test_read_only_params_are_refused() -> None:
    table = _table()
    for name, value in (("MAV_SYS_ID", 1), ("MAV_SYS_ID", 7), ("MAV_TYPE", 3), ("SYS_AUTOSTART", 5001)):
        replies, warnings = table.handle(_param_set(name, encode_int_bytewise(value), INT32))
        (m,) = _replies_over_the_link(replies)
        assert decode_int_bytewise(m.param_value) == table.get(name)
        assert warnings == [f"PARAM_SET {name}={value} refused: read-only; kept {table.get(name)}"]
    assert table.get("MAV_SYS_ID") == SYSID


def test_unknown_name_gets_no_reply_but_a_warning() -> None:
    table = _table()
    assert table.handle(_param_set("SMC_NOPE", 1.0)) == (
        [],
        ["PARAM_SET SMC_NOPE: unknown parameter, ignored"],
    )
    assert table.counters["param_unknown"] == 1
    with pytest.raises(KeyError):
        table.set("SMC_NOPE", 1.0)


class _FixedGainController:
    """A user's controller without set_gains."""

    name = "mine"

    def reset(self) -> None:
        pass

    def update(self, state: VehicleState, reference: ReferencePoint) -> ControlCommand:
        return ControlCommand(0.0, (0.0, 0.0, 0.0))


def test_a_controller_without_set_gains_refuses_live_changes() -> None:
    table = _table(_FixedGainController())
    _, warnings = table.handle(_param_set("PID_RATE_P_X", 30.0))
    assert warnings == [
        "PARAM_SET PID_RATE_P_X=30 refused: controller 'mine' cannot change gains in flight (no set_gains); kept 40"
    ]
    assert table.gains is SETUP.gains
    # settings still change
    assert table.set("MIS_TAKEOFF_ALT", 5.0).accepted
    # no controller yet: gains are stored for the next one
    idle = ParameterTable(settings=FlightSettings(), gains=SETUP.gains, controller=None, system_id=SYSID)
    assert idle.set("PID_RATE_P_X", 30.0).accepted and idle.gains.pid.rate_p == (30.0, 40.0, 20.0)


@pytest.mark.parametrize(("spec", "name"), [("pid", "PID_POS_P_X"), ("se3", "SE3_KX_Y")])
def test_baseline_gains_reach_their_controller(spec: str, name: str) -> None:
    ctrl, twin = _controller(spec), _controller(spec)
    table = _table(ctrl)
    for k in range(5):
        ctrl.update(_flying_state(k), REF)
        twin.update(_flying_state(k), REF)
    assert table.set(name, 2.0 * table.get(name)).accepted
    assert _bits(ctrl.update(_flying_state(5), REF)) != _bits(twin.update(_flying_state(5), REF))


# ------------------------------------------------------------------------------------ settings


def test_settings_params_write_into_flight_settings() -> None:
    table = _table()
    s = table.settings
    assert table.handle(_param_set("MIS_TAKEOFF_ALT", 4.0))[1] == []
    assert s.takeoff_alt_m == 4.0
    assert table.handle(_param_set("COM_DL_LOSS_T", 30.0))[1] == []
    assert s.datalink_loss_timeout_s == 30.0
    for value, action in ((0, "disabled"), (1, "hold"), (3, "land"), (2, "return")):
        replies, warnings = table.handle(_param_set("NAV_DLL_ACT", encode_int_bytewise(value), INT32))
        assert warnings == [] and s.datalink_loss_action == action
        (m,) = _replies_over_the_link(replies)
        assert m.param_type == INT32 and decode_int_bytewise(m.param_value) == value
    for value, action in ((0, "land"), (2, "return"), (1, "hold")):
        assert table.handle(_param_set("COM_OBL_ACT", encode_int_bytewise(value), INT32))[1] == []
        assert s.offboard_loss_action == action
    assert table.handle(_param_set("BAT1_N_CELLS", encode_int_bytewise(6), INT32))[1] == []
    assert s.battery_cells == 6 and isinstance(s.battery_cells, int)


def test_settings_refusals() -> None:
    table = _table()
    s = table.settings
    cases = [
        ("NAV_DLL_ACT", 4, "not one of 0 disabled, 1 hold, 2 return, 3 land; kept 2"),
        ("COM_OBL_ACT", 3, "not one of 0 land, 1 hold, 2 return; kept 1"),
        ("COM_OBL_ACT", -1, "not one of 0 land, 1 hold, 2 return; kept 1"),
        ("BAT1_N_CELLS", 0, "out of range [1, 16]; kept 4"),
    ]
    for name, value, tail in cases:
        _, warnings = table.handle(_param_set(name, encode_int_bytewise(value), INT32))
        assert warnings == [f"PARAM_SET {name}={value} refused: {tail}"]
    _, warnings = table.handle(_param_set("COM_DL_LOSS_T", 1.0))
    assert warnings == ["PARAM_SET COM_DL_LOSS_T=1 refused: out of range [5, 300]; kept 10"]
    assert table.set("MIS_TAKEOFF_ALT", 0.4) == SetResult(False, 2.5, "out of range [0.5, 100]")
    assert table.set("BAT1_V_EMPTY", 4.3) == SetResult(False, 3.5, "must be < BAT1_V_CHARGED (4.2)")
    assert table.set("BAT1_V_CHARGED", 3.4) == SetResult(False, 4.2, "must be > BAT1_V_EMPTY (3.5)")
    assert table.set("BAT1_N_CELLS", 4.5) == SetResult(False, 4, "not an integer")
    assert s == FlightSettings()


def test_a_bound_sent_through_float32_is_accepted() -> None:
    table = _table()
    assert table.handle(_param_set("NAV_ACC_RAD", 0.05))[1] == []  # float32(0.05) > 0.05
    assert table.settings.acceptance_radius_m == pytest.approx(0.05)


def test_int_param_set_is_decoded_by_the_params_own_type() -> None:
    table = _table()
    # the bytewise encoding of 3 sent with param_type REAL32 still means 3 for an INT32 parameter
    assert table.handle(_param_set("NAV_DLL_ACT", encode_int_bytewise(3), REAL32))[1] == []
    assert table.settings.datalink_loss_action == "land"
    # a C-cast 3.0 is not PX4's encoding: its bytes are 1077936128, not an action
    _, warnings = table.handle(_param_set("NAV_DLL_ACT", 3.0, INT32))
    assert warnings == [
        "PARAM_SET NAV_DLL_ACT=1077936128 refused: not one of 0 disabled, 1 hold, 2 return, 3 land; kept 3"
    ]


# ------------------------------------------------------------------------------------ encoding


def _representable(v: int) -> bool:
    u = v & 0xFFFFFFFF
    return not ((u & 0x7F800000) == 0x7F800000 and not u & 0x00400000 and u & 0x003FFFFF)


@given(st.integers(min_value=-(2**31), max_value=2**31 - 1).filter(_representable))
def test_int_bytewise_round_trip(value: int) -> None:
    encoded = encode_int_bytewise(value)
    assert struct.pack("<f", encoded) == struct.pack("<i", value)
    assert decode_int_bytewise(encoded) == value


@given(st.integers(min_value=-(2**31), max_value=2**31 - 1).filter(_representable))
@settings(max_examples=50)
def test_int_bytewise_round_trip_over_the_link(value: int) -> None:
    msg = common.MAVLink_param_value_message(b"X", encode_int_bytewise(value), INT32, 1, 0)
    (got,) = _replies_over_the_link([msg])
    assert decode_int_bytewise(got.param_value) == value


def test_encode_rejects_what_a_python_float_cannot_hold() -> None:
    with pytest.raises(ValueError, match=r"^2139095041 is a float32 signalling NaN bytewise"):
        encode_int_bytewise(0x7F800001)
    with pytest.raises(ValueError, match=r"^2147483648 is not an int32$"):
        encode_int_bytewise(2**31)
    assert encode_int_bytewise(1) == 2.0**-149 and decode_int_bytewise(2.0**-149) == 1


@given(index=st.integers(min_value=0, max_value=len(PARAMS) - 1), wire=st.floats(width=32))
@settings(max_examples=200)
def test_any_param_set_answers_with_the_value_in_force(index: int, wire: float) -> None:
    table = _table()
    name = table.names[index]
    replies, warnings = table.handle(_param_set(name, wire))
    (m,) = _replies_over_the_link(replies)
    expected = table.get(name)
    got = decode_int_bytewise(m.param_value) if PARAMS[index].kind == "int32" else m.param_value
    assert got == pytest.approx(expected, rel=1e-7)
    assert len(warnings) <= 1
    # whatever happened, the gains are still valid dataclasses
    SmcGains(**dataclasses.asdict(table.gains.smc))
    PidGains(**dataclasses.asdict(table.gains.pid))
    Se3Gains(**dataclasses.asdict(table.gains.se3))


# ------------------------------------------------------------------------------ set_gains itself


SPECS = ["smc", "pid", "se3"]


def _copy(gains: ControllerGains) -> ControllerGains:
    """Equal gains, every dataclass a distinct object."""
    return dataclasses.replace(
        gains,
        smc=dataclasses.replace(gains.smc),
        pid=dataclasses.replace(gains.pid),
        se3=dataclasses.replace(gains.se3),
    )


def _scaled(sub: Any, k: float) -> Any:
    """Every numeric field multiplied by k (valid for k = 1.1: the bounds keep their order)."""
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(sub):
        v = getattr(sub, f.name)
        if isinstance(v, tuple):
            changes[f.name] = tuple(k * x for x in v)
        elif isinstance(v, float):
            changes[f.name] = k * v
    return dataclasses.replace(sub, **changes)


def _internal_state(ctrl: Any) -> dict[str, list[float]]:
    """What set_gains must keep: integrators, m̂, d̂_F, the differentiators and the D terms' memory."""
    if ctrl.name == "smc":
        d1, d2 = ctrl.attitude.diff_phi, ctrl.attitude.diff_theta
        return {
            "m_hat": [ctrl.position.m_hat],
            "d_hat": list(ctrl.position.d_hat),
            "diff": [d1.x1, d1.x2, d1.x3, d1.v_prev, d2.x1, d2.x2, d2.x3, d2.v_prev],
        }
    names = (
        ("vel_int", "rate_int", "acc_filt", "prev_rate", "prev_vel")
        if ctrl.name == "pid"
        else ("pos_int", "att_int")
    )
    return {name: list(getattr(ctrl, name)) for name in names}


@pytest.mark.parametrize("spec", SPECS)
def test_set_gains_with_the_same_gains_is_bit_identical(spec: str) -> None:
    ctrl, twin = _controller(spec), _controller(spec)
    for k in range(25):
        ctrl.update(_flying_state(k), REF)
        twin.update(_flying_state(k), REF)
    ctrl.set_gains(_copy(SETUP.gains))
    for k in range(25, 60):
        assert _bits(ctrl.update(_flying_state(k), REF)) == _bits(twin.update(_flying_state(k), REF)), k


@pytest.mark.parametrize("spec", SPECS)
def test_set_gains_keeps_state_and_changes_the_next_output(spec: str) -> None:
    ctrl, twin = _controller(spec), _controller(spec)
    for k in range(25):
        ctrl.update(_flying_state(k), REF)
        twin.update(_flying_state(k), REF)
    before = _internal_state(ctrl)
    # every gain 10 % larger: the bounds only grow, so no state is clipped
    changed = dataclasses.replace(SETUP.gains, **{spec: _scaled(getattr(SETUP.gains, spec), 1.1)})
    ctrl.set_gains(changed)
    assert _internal_state(ctrl) == before
    assert _bits(ctrl.update(_flying_state(25), REF)) != _bits(twin.update(_flying_state(25), REF))


@pytest.mark.parametrize("spec", SPECS)
def test_set_gains_then_reset_is_a_fresh_controller_with_those_gains(spec: str) -> None:
    """set_gains updates every value the constructor derives from the gains (every field changed)."""
    sub = _scaled(getattr(SETUP.gains, spec), 1.1)
    if spec == "smc":
        sub = dataclasses.replace(sub, attitude_gain_scaling="absolute")
    new = dataclasses.replace(SETUP.gains, **{spec: sub})
    ctrl = _controller(spec)
    for k in range(10):
        ctrl.update(_flying_state(k), REF)
    ctrl.set_gains(new)
    ctrl.reset()
    fresh = make_controller(spec, gains=new, vehicle=SETUP.vehicle, rate_hz=250, mode="realistic")
    for k in range(30):
        assert _bits(ctrl.update(_flying_state(k), REF)) == _bits(fresh.update(_flying_state(k), REF)), k
    if spec == "smc":
        assert ctrl.position.tan_tilt_max == math.tan(sub.tilt_max_rad)
        assert ctrl.position.u_z_min_n == 0.05 * sub.mass_min_kg * SETUP.vehicle.gravity_mps2
        assert ctrl.attitude.inertia == sub.nominal_inertia_kg_m2 and not ctrl.attitude.scale_by_inertia
        assert ctrl.attitude.diff_phi.eps_s == ctrl.attitude.diff_theta.eps_s == sub.differentiator_eps_s
    else:
        assert ctrl.inertia == sub.nominal_inertia_kg_m2


def test_set_gains_clips_the_estimates_into_new_bounds() -> None:
    ctrl = _controller("smc")
    ctrl.position.m_hat, ctrl.position.d_hat[:] = 4.5, [4.0, -4.0, 1.0]
    g = SETUP.gains
    ctrl.set_gains(
        dataclasses.replace(g, smc=dataclasses.replace(g.smc, mass_max_kg=4.0, d_hat_max_n=(3.0, 3.0, 3.0)))
    )
    assert (ctrl.position.m_hat, ctrl.position.d_hat) == (4.0, [3.0, -3.0, 1.0])
    pid = _controller("pid")
    pid.vel_int[:] = [5.0, -5.0, 1.0]
    pid.set_gains(dataclasses.replace(g, pid=dataclasses.replace(g.pid, vel_i_max_mps2=2.0)))
    assert pid.vel_int == [2.0, -2.0, 1.0]


def test_hover_is_unchanged_by_a_no_op_set() -> None:
    ctrl = _controller()
    table = _table(ctrl)
    first = ctrl.update(_hover_state(), ReferencePoint(pos_enu_m=(0.0, 0.0, 2.0)))
    assert table.set("SMC_C1", 4.0) == SetResult(True, 4.0, "")
    assert table.counters["param_set_accepted"] == 0  # nothing changed, nothing counted
    assert ctrl.update(_hover_state(0.004), ReferencePoint(pos_enu_m=(0.0, 0.0, 2.0))).u1_n == first.u1_n
