"""Frames and rotations: the one place where ENU/FLU (inside arsquad) meets NED/FRD (MAVLink).

Inside arsquad the world is ENU (x east, y north, z up) and the body is FLU (x forward, y left,
z up). MAVLink and PX4 use NED (x north, y east, z down) and FRD (x forward, y right, z down).
Quaternions are (w, x, y, z), Hamilton convention, rotating body vectors into the world frame.
Every function works on one vector (3,) / quaternion (4,) or a batch (..., 3) / (..., 4).
"""

from __future__ import annotations

import numpy as np

_SQRT_HALF = np.sqrt(0.5)
# q_ned_enu rotates ENU vectors into NED: pi about the axis (1, 1, 0)/sqrt(2), i.e. swap x/y, flip z
Q_NED_ENU = np.array([0.0, _SQRT_HALF, _SQRT_HALF, 0.0])
# q_flu_frd rotates FRD vectors into FLU: pi about the x axis (flip y and z)
Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b of (..., 4) wxyz quaternions."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_canonical(q: np.ndarray) -> np.ndarray:
    """The same rotation with w >= 0 (q and -q are one rotation)."""
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:
        return -q if q[0] < 0 else q
    return np.where(q[..., :1] < 0, -q, q)


def quat_matrix_rows(w, x, y, z) -> list:
    """The rotation matrix of quaternion (w, x, y, z) as a list of 3 rows: floats or arrays alike
    (in Python floats it is `quat_to_matrix` of one quaternion without making an array)."""
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) unit quaternions."""
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:  # one quaternion (the MAVLink and SITL servers, every step): the same
        # arithmetic in Python floats, without a dozen small-array operations
        return np.array(quat_matrix_rows(*q.tolist()))
    rows = quat_matrix_rows(*np.moveaxis(q, -1, 0))
    return np.stack([np.stack(row, -1) for row in rows], axis=-2)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), np.asarray(v, dtype=float))


def quat_from_euler(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """Quaternion of intrinsic z-y'-x'' Euler angles (yaw, then pitch, then roll)."""
    cr, sr = np.cos(np.asarray(roll_rad) / 2), np.sin(np.asarray(roll_rad) / 2)
    cp, sp = np.cos(np.asarray(pitch_rad) / 2), np.sin(np.asarray(pitch_rad) / 2)
    cy, sy = np.cos(np.asarray(yaw_rad) / 2), np.sin(np.asarray(yaw_rad) / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def euler_from_quat(q: np.ndarray) -> np.ndarray:
    """(..., 3) roll, pitch, yaw (rad) of (..., 4) quaternions, z-y'-x'' convention."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


# ---- the MAVLink boundary ---------------------------------------------------------------------
# Each map below is linear; written as an index and a sign (vectors) or a constant 4x4 matrix
# sampled from the Hamilton products that define it (quaternions), so one vector costs one or two
# numpy operations (the MAVLink vehicle and pilot convert every message).
_SWAP_XY = [1, 0, 2]
_FLIP_Z = np.array([1.0, 1.0, -1.0])
_FLIP_YZ = np.array([1.0, -1.0, -1.0])


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    """A world vector (position, velocity, acceleration) from ENU to NED: swap x/y, flip z."""
    return np.asarray(v_enu, dtype=float)[..., _SWAP_XY] * _FLIP_Z


ned_to_enu = enu_to_ned  # the map swaps x/y and flips z: it is its own inverse


def flu_to_frd(v_flu: np.ndarray) -> np.ndarray:
    """A body vector (body rates, specific force, torque) from FLU to FRD: flip y and z."""
    return np.asarray(v_flu, dtype=float) * _FLIP_YZ


frd_to_flu = flu_to_frd  # its own inverse too


def _sampled(f) -> np.ndarray:
    return np.stack([f(e) for e in np.eye(4)], axis=1)


# q_ned_frd = q_ned_enu (x) q_enu_flu (x) q_flu_frd, a linear (orthogonal) map of q_enu_flu
_M_ENU_FLU_TO_NED_FRD = _sampled(lambda q: quat_multiply(quat_multiply(Q_NED_ENU, q), Q_FLU_FRD))
_M_NED_FRD_TO_ENU_FLU = _M_ENU_FLU_TO_NED_FRD.T


def quat_enu_flu_to_ned_frd(q_enu_flu: np.ndarray) -> np.ndarray:
    """Attitude body(FLU)->world(ENU) as body(FRD)->world(NED): q_ned_enu (x) q (x) q_flu_frd."""
    return quat_canonical(np.asarray(q_enu_flu, dtype=float) @ _M_ENU_FLU_TO_NED_FRD.T)


_ENU_FLU_TO_NED_FRD_ROWS = tuple(tuple(float(v) for v in row) for row in _M_ENU_FLU_TO_NED_FRD)


def quat_enu_flu_to_ned_frd_floats(w: float, x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """`quat_enu_flu_to_ned_frd` of one quaternion in Python floats, bit for bit and zero signs
    alike (each component the dot product from 0.0 in column order, as numpy's matrix product
    adds it): what the lockstep servers convert thousands of times a second."""
    out = [(((0.0 + a * w) + b * x) + c * y) + d * z for a, b, c, d in _ENU_FLU_TO_NED_FRD_ROWS]
    return tuple(-v for v in out) if out[0] < 0 else tuple(out)


def quat_ned_frd_to_enu_flu(q_ned_frd: np.ndarray) -> np.ndarray:
    """Attitude body(FRD)->world(NED) as body(FLU)->world(ENU): the inverse map."""
    return quat_canonical(np.asarray(q_ned_frd, dtype=float) @ _M_NED_FRD_TO_ENU_FLU.T)
