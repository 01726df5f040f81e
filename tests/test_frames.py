"""Round trips and consistency of quav_sitl.contracts.frames (Hypothesis)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from quav_sitl.contracts import frames as fr

angle = st.floats(-math.pi + 1e-6, math.pi - 1e-6)
pitch = st.floats(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
eulers = st.tuples(angle, pitch, angle)
coord = st.floats(-1e4, 1e4)
vec3 = st.tuples(coord, coord, coord)
unit = st.floats(-1.0, 1.0)
quats = (
    st.tuples(unit, unit, unit, unit).filter(lambda q: sum(v * v for v in q) > 1e-3).map(fr.quat_normalize)
)


def mat(r: fr.Mat3) -> np.ndarray:
    return np.array(r)


def close_q(p: fr.Quat, q: fr.Quat, tol: float = 1e-9) -> bool:
    return np.allclose(p, q, atol=tol) or np.allclose(p, [-v for v in q], atol=tol)


@given(vec3)
def test_vector_frame_round_trips(v: fr.Vec3) -> None:
    assert fr.ned_to_enu(fr.enu_to_ned(v)) == v
    assert fr.frd_to_flu(fr.flu_to_frd(v)) == v
    assert fr.enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)


@given(eulers)
def test_euler_quat_round_trip(e: fr.Vec3) -> None:
    back = fr.quat_to_euler(fr.euler_to_quat(e))
    assert np.allclose(back, e, atol=1e-9)
    assert np.allclose(fr.rotation_to_euler(fr.euler_to_rotation(e)), e, atol=1e-9)


@given(eulers)
def test_euler_matrix_is_eq36_and_matches_quaternion(e: fr.Vec3) -> None:
    phi, theta, psi = e
    rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
    ry = np.array([[math.cos(theta), 0, math.sin(theta)], [0, 1, 0], [-math.sin(theta), 0, math.cos(theta)]])
    rx = np.array([[1, 0, 0], [0, math.cos(phi), -math.sin(phi)], [0, math.sin(phi), math.cos(phi)]])
    r = mat(fr.euler_to_rotation(e))
    assert np.allclose(r, rz @ ry @ rx, atol=1e-12)
    assert np.allclose(r, mat(fr.quat_to_rotation(fr.euler_to_quat(e))), atol=1e-12)


def test_eq3_typo_is_the_only_difference_from_eq36() -> None:
    phi, theta, psi = 0.3, -0.2, 1.1
    sf, cf, stt, ct, sp, cp = (
        math.sin(phi),
        math.cos(phi),
        math.sin(theta),
        math.cos(theta),
        math.sin(psi),
        math.cos(psi),
    )
    eq3 = np.array(
        [
            [ct * cp, stt * sf * cp - cf * sp, cf * stt * cp + sf * sp],
            [ct * sp, sf * stt * sp + cf * sp, cf * stt * sp - sf * cp],  # R(2,2) as printed
            [-stt, sf * ct, cf * ct],
        ]
    )
    diff = np.abs(eq3 - mat(fr.euler_to_rotation((phi, theta, psi)))) > 1e-12
    assert diff.tolist() == [[False] * 3, [False, True, False], [False] * 3]


@given(quats)
def test_quat_matrix_round_trip(q: fr.Quat) -> None:
    r = fr.quat_to_rotation(q)
    assert np.allclose(mat(r) @ mat(r).T, np.eye(3), atol=1e-12)
    assert close_q(fr.rotation_to_quat(r), q)


@given(quats, quats, vec3)
def test_quat_multiply_composes_and_rotates(p: fr.Quat, q: fr.Quat, v: fr.Vec3) -> None:
    pq = fr.quat_multiply(p, q)
    assert np.allclose(
        mat(fr.quat_to_rotation(pq)), mat(fr.quat_to_rotation(p)) @ mat(fr.quat_to_rotation(q)), atol=1e-12
    )
    assert np.allclose(fr.quat_rotate(q, v), mat(fr.quat_to_rotation(q)) @ np.array(v), atol=1e-8)
    assert np.allclose(fr.quat_rotate_inverse(q, fr.quat_rotate(q, v)), v, atol=1e-8)


@given(quats)
def test_enu_flu_to_ned_frd_quaternion(q: fr.Quat) -> None:
    t = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    d = np.diag([1, -1, -1])
    qn = fr.q_enu_flu_to_ned_frd(q)
    assert np.allclose(mat(fr.quat_to_rotation(qn)), t @ mat(fr.quat_to_rotation(q)) @ d, atol=1e-12)
    assert close_q(fr.q_ned_frd_to_enu_flu(qn), q)


@given(eulers)
def test_euler_ned_frd_conversion_agrees_with_quaternion_path(e: fr.Vec3) -> None:
    en = fr.euler_enu_flu_to_ned_frd(e)
    qn = fr.q_enu_flu_to_ned_frd(fr.euler_to_quat(e))
    assert close_q(fr.euler_to_quat(en), qn, tol=1e-9)
    assert np.allclose(fr.euler_ned_frd_to_enu_flu(en)[:2], e[:2], atol=1e-12)
    assert abs(fr.wrap_pi(fr.euler_ned_frd_to_enu_flu(en)[2] - e[2])) < 1e-12


@settings(max_examples=50)
@given(st.tuples(st.floats(-5e3, 5e3), st.floats(-5e3, 5e3), st.floats(-100, 1e3)))
def test_geodetic_round_trip(p: fr.Vec3) -> None:
    point = fr.enu_to_geodetic(fr.ZURICH, p)
    assert np.allclose(fr.geodetic_to_enu(fr.ZURICH, point), p, atol=1e-6)
    # one degree of latitude is ~111.2 km
    assert abs(fr.enu_to_geodetic(fr.ZURICH, (0.0, 111_194.93, 0.0)).lat_deg - fr.ZURICH.lat_deg - 1.0) < 1e-6


@given(st.floats(-100, 100))
def test_wrap_pi(a: float) -> None:
    w = fr.wrap_pi(a)
    assert -math.pi < w <= math.pi
    assert abs(math.sin(w) - math.sin(a)) < 1e-9 and abs(math.cos(w) - math.cos(a)) < 1e-9
