"""arsquad.sim.frames: ENU/FLU <-> NED/FRD and the quaternion helpers, checked against hand-worked
cases and against rotation matrices built independently here.

Quaternions are wxyz, Hamilton, body->world. All comparisons are float64 round-off (1e-12).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from arsquad.sim import frames as F

ATOL = 1e-12  # every function here is a handful of float64 products: round-off is ~1e-16


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# ---- vectors ------------------------------------------------------------------------------------
def test_world_and_body_vectors_hand_worked():
    # ENU (east, north, up) -> NED (north, east, down)
    np.testing.assert_array_equal(F.enu_to_ned((1.0, 2.0, 3.0)), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(F.ned_to_enu((2.0, 1.0, -3.0)), [1.0, 2.0, 3.0])
    # FLU (forward, left, up) -> FRD (forward, right, down)
    np.testing.assert_array_equal(F.flu_to_frd((1.0, 2.0, 3.0)), [1.0, -2.0, -3.0])
    np.testing.assert_array_equal(F.frd_to_flu((1.0, -2.0, -3.0)), [1.0, 2.0, 3.0])
    # batched over any leading shape
    v = np.arange(2 * 5 * 3, dtype=float).reshape(2, 5, 3)
    assert F.enu_to_ned(v).shape == (2, 5, 3)
    np.testing.assert_array_equal(F.ned_to_enu(F.enu_to_ned(v)), v)
    np.testing.assert_array_equal(F.frd_to_flu(F.flu_to_frd(v)), v)


def test_frame_quaternion_constants_are_the_vector_maps(rng):
    v = rng.normal(size=(20, 3))
    np.testing.assert_allclose(F.quat_rotate(F.Q_NED_ENU, v), F.enu_to_ned(v), atol=ATOL)
    np.testing.assert_allclose(F.quat_rotate(F.Q_FLU_FRD, v), F.frd_to_flu(v), atol=ATOL)


# ---- quaternion algebra -------------------------------------------------------------------------
def test_quat_to_matrix_hand_worked_and_orthonormal(rng):
    # +90 deg about z (ENU: a vehicle turned from facing east to facing north) maps x to y
    q = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    np.testing.assert_allclose(F.quat_to_matrix(q), rz(math.pi / 2), atol=ATOL)
    np.testing.assert_allclose(F.quat_rotate(q, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=ATOL)
    # +30 deg about x
    a = math.radians(30)
    q = np.array([math.cos(a / 2), math.sin(a / 2), 0.0, 0.0])
    np.testing.assert_allclose(F.quat_to_matrix(q), rx(a), atol=ATOL)
    R = F.quat_to_matrix(random_quats(rng, 50))
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=ATOL)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=ATOL)


def test_quat_multiply_is_matrix_product(rng):
    a, b = random_quats(rng, 50), random_quats(rng, 50)
    np.testing.assert_allclose(
        F.quat_to_matrix(F.quat_multiply(a, b)), F.quat_to_matrix(a) @ F.quat_to_matrix(b), atol=ATOL
    )
    # Hamilton rules: i j = k, j k = i, k i = j, i i = -1
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_array_equal(F.quat_multiply(i, j), k)
    np.testing.assert_array_equal(F.quat_multiply(j, k), i)
    np.testing.assert_array_equal(F.quat_multiply(k, i), j)
    np.testing.assert_array_equal(F.quat_multiply(i, i), [-1.0, 0.0, 0.0, 0.0])
    # the conjugate of a unit quaternion is its inverse
    np.testing.assert_allclose(F.quat_multiply(a, F.quat_conjugate(a)), np.tile([1.0, 0, 0, 0], (50, 1)), atol=ATOL)


def test_quat_rotate_is_sandwich_product(rng):
    q = random_quats(rng, 30)
    v = rng.normal(size=(30, 3))
    pure = np.column_stack([np.zeros(30), v])
    sandwich = F.quat_multiply(F.quat_multiply(q, pure), F.quat_conjugate(q))
    np.testing.assert_allclose(F.quat_rotate(q, v), sandwich[:, 1:], atol=ATOL)
    np.testing.assert_allclose(sandwich[:, 0], 0.0, atol=ATOL)
    # q and -q are the same rotation; canonical picks w >= 0
    np.testing.assert_allclose(F.quat_rotate(-q, v), F.quat_rotate(q, v), atol=ATOL)
    c = F.quat_canonical(q)
    assert np.all(c[:, 0] >= 0)
    np.testing.assert_allclose(np.abs(np.sum(c * q, axis=1)), 1.0, atol=ATOL)


# ---- Euler angles -------------------------------------------------------------------------------
def test_quat_from_euler_is_z_then_y_then_x(rng):
    for roll, pitch, yaw in rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(20, 3)):
        expected = rz(yaw) @ ry(pitch) @ rx(roll)  # intrinsic z-y'-x''
        np.testing.assert_allclose(F.quat_to_matrix(F.quat_from_euler(roll, pitch, yaw)), expected, atol=ATOL)


def test_euler_round_trip(rng):
    n = 200
    angles = np.column_stack(
        [rng.uniform(-math.pi + 1e-3, math.pi - 1e-3, n), rng.uniform(-1.55, 1.55, n), rng.uniform(-math.pi + 1e-3, math.pi - 1e-3, n)]
    )
    q = F.quat_from_euler(angles[:, 0], angles[:, 1], angles[:, 2])
    assert q.shape == (n, 4)
    # pitch within 1.2 deg of +-90 deg costs precision (asin's slope): 1e-9 is still ample
    np.testing.assert_allclose(F.euler_from_quat(q), angles, atol=1e-9)
    np.testing.assert_allclose(F.euler_from_quat(-q), angles, atol=1e-9)  # sign of q is irrelevant


# ---- ENU/FLU <-> NED/FRD attitudes --------------------------------------------------------------
def _enu_q(roll_deg, pitch_deg, yaw_deg):
    return F.quat_from_euler(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))


def _ned_euler_deg(q_enu):
    return np.degrees(F.euler_from_quat(F.quat_enu_flu_to_ned_frd(q_enu)))


def test_attitude_conversion_hand_worked():
    # level, facing east in ENU (identity): in NED that is heading +90 deg (east)
    q_ned = F.quat_enu_flu_to_ned_frd([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(q_ned, [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)], atol=ATOL)
    np.testing.assert_allclose(_ned_euler_deg([1.0, 0.0, 0.0, 0.0]), [0.0, 0.0, 90.0], atol=1e-9)
    # facing north in ENU (yaw +90 deg about z-up) is the NED/FRD identity
    np.testing.assert_allclose(F.quat_enu_flu_to_ned_frd(_enu_q(0, 0, 90)), [1.0, 0.0, 0.0, 0.0], atol=ATOL)
    # facing west (ENU yaw 180) is NED heading -90 (270); facing south (ENU -90) is NED 180
    np.testing.assert_allclose(_ned_euler_deg(_enu_q(0, 0, 180)), [0.0, 0.0, -90.0], atol=1e-9)
    assert abs(_ned_euler_deg(_enu_q(0, 0, -90))[2]) == pytest.approx(180.0, abs=1e-9)
    # right side down by 30 deg: in FLU a +30 deg rotation about x (left goes up); in FRD roll +30
    np.testing.assert_allclose(_ned_euler_deg(_enu_q(30, 0, 90)), [30.0, 0.0, 0.0], atol=1e-9)
    right_wing_enu = F.quat_rotate(_enu_q(30, 0, 90), [0.0, -1.0, 0.0])
    assert right_wing_enu[2] == pytest.approx(-0.5, abs=ATOL)  # points down: sin 30
    # nose up by 20 deg: -20 deg about y-left in FLU, pitch +20 in FRD
    np.testing.assert_allclose(_ned_euler_deg(_enu_q(0, -20, 90)), [0.0, 20.0, 0.0], atol=1e-9)
    nose_enu = F.quat_rotate(_enu_q(0, -20, 90), [1.0, 0.0, 0.0])
    assert nose_enu[2] == pytest.approx(math.sin(math.radians(20)), abs=ATOL)  # points up


def test_euler_angles_map_roll_same_pitch_negated_yaw_from_north(rng):
    # q_ned_frd = Rz(90 deg - yaw) Ry(-pitch) Rx(roll) for q_enu_flu = Rz(yaw) Ry(pitch) Rx(roll)
    for roll, pitch, yaw in rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(50, 3)):
        ned = F.euler_from_quat(F.quat_enu_flu_to_ned_frd(F.quat_from_euler(roll, pitch, yaw)))
        assert ned[0] == pytest.approx(roll, abs=1e-9)
        assert ned[1] == pytest.approx(-pitch, abs=1e-9)
        dyaw = (ned[2] - (math.pi / 2 - yaw) + math.pi) % (2 * math.pi) - math.pi  # wrap
        assert dyaw == pytest.approx(0.0, abs=1e-9)


def test_attitude_conversion_rotates_body_vectors_consistently(rng):
    # The converted attitude must map a body vector to the same physical world vector:
    # R_ned_frd (flu_to_frd b) == enu_to_ned (R_enu_flu b)
    q_enu = random_quats(rng, 100)
    b_flu = rng.normal(size=(100, 3))
    q_ned = F.quat_enu_flu_to_ned_frd(q_enu)
    np.testing.assert_allclose(
        F.quat_rotate(q_ned, F.flu_to_frd(b_flu)), F.enu_to_ned(F.quat_rotate(q_enu, b_flu)), atol=ATOL
    )
    np.testing.assert_allclose(np.linalg.norm(q_ned, axis=1), 1.0, atol=ATOL)
    assert np.all(q_ned[:, 0] >= 0)


def test_attitude_conversion_round_trips(rng):
    q = random_quats(rng, 100)
    np.testing.assert_allclose(F.quat_ned_frd_to_enu_flu(F.quat_enu_flu_to_ned_frd(q)), F.quat_canonical(q), atol=ATOL)
    np.testing.assert_allclose(F.quat_enu_flu_to_ned_frd(F.quat_ned_frd_to_enu_flu(q)), F.quat_canonical(q), atol=ATOL)
    # batched over extra leading axes
    q3 = q.reshape(4, 25, 4)
    assert F.quat_enu_flu_to_ned_frd(q3).shape == (4, 25, 4)


def test_body_rates_convert_with_the_attitude(rng):
    # A body rate w (FLU) turns the attitude q -> q (x) exp(w dt / 2). In NED/FRD the same motion
    # must be the FRD rate flu_to_frd(w): the conversions of both attitudes differ by it.
    for _ in range(20):
        q = random_quats(rng, 1)[0]
        w = rng.normal(size=3)
        dt = 0.3
        angle = np.linalg.norm(w) * dt
        dq_flu = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * w / np.linalg.norm(w)])
        w_frd = F.flu_to_frd(w)
        dq_frd = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * w_frd / np.linalg.norm(w_frd)])
        lhs = F.quat_enu_flu_to_ned_frd(F.quat_multiply(q, dq_flu))
        rhs = F.quat_canonical(F.quat_multiply(F.quat_enu_flu_to_ned_frd(q), dq_frd))
        np.testing.assert_allclose(lhs, rhs, atol=ATOL)


def test_one_quaternion_gives_the_batched_matrix_bit_for_bit():
    """quat_to_matrix's single-quaternion path (Python floats) is the batched arithmetic."""
    rng = np.random.default_rng(7)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    batched = F.quat_to_matrix(q)
    assert np.array_equal(np.array([F.quat_to_matrix(qi) for qi in q]), batched)
    assert F.quat_to_matrix(q[0]).shape == (3, 3)


def test_one_quaternion_in_floats_converts_bit_for_bit_zero_signs_alike():
    """quat_enu_flu_to_ned_frd_floats (the lockstep servers' path) is the array function exactly:
    random attitudes, and every quaternion of components 0, -0, +-0.5, +-1 (signed zeros and
    the canonical sign flip included)."""
    import itertools

    rng = np.random.default_rng(8)
    q = rng.normal(size=(2000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    grid = np.array(list(itertools.product([0.0, -0.0, 0.5, -0.5, 1.0, -1.0], repeat=4)))
    for qi in np.concatenate([q, grid]):
        got = np.array(F.quat_enu_flu_to_ned_frd_floats(*qi.tolist()))
        want = F.quat_enu_flu_to_ned_frd(qi)
        assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want)), qi
