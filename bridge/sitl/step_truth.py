"""The truth of one vehicle in MAVLink's frames, in Python floats: what the lockstep servers read
every step (pure).

`bridge.messages.Truth` converts a state row lazily with numpy operations on 3- and 4-vectors;
for one vehicle at thousands of steps a second those small-array operations were most of the
server's time. `StepTruth` has the same fields (same names, NED/FRD, SI) as tuples of floats and
the same values: every conversion is arsquad.sim.frames' own, either called (its float paths
`quat_enu_flu_to_ned_frd_floats`, `quat_matrix_rows`) or sampled once from it (its vector maps only
permute and negate components, so each output is one input component times +1 or -1, exactly as
frames computes it). tests/sitl/test_step_truth.py holds it equal to `Truth`.
"""

from __future__ import annotations

import numpy as np

from arsquad.sim import frames
from arsquad.sim.layout import S
from bridge.messages import EARTH_FIELD_NED_GAUSS


def _sampled_signed_permutation(f) -> tuple[tuple[int, float], ...]:
    """(input index, sign) of each output component of the linear map f of 3-vectors, read from
    f's images of the unit vectors; ValueError unless f only permutes and negates components."""
    m = np.stack([f(e) for e in np.eye(3)], axis=1)  # column j: the image of e_j
    out = []
    for row in m:
        (j,) = np.flatnonzero(row)
        if abs(row[j]) != 1.0:
            raise ValueError(f"{f.__name__} is not a signed permutation: row {row}")
        out.append((int(j), float(row[j])))
    return tuple(out)


_ENU_TO_NED = _sampled_signed_permutation(frames.enu_to_ned)
_FLU_TO_FRD = _sampled_signed_permutation(frames.flu_to_frd)
_MAG_NED = tuple(float(v) for v in EARTH_FIELD_NED_GAUSS)
_POS0, _VEL0, _RATES0, _QUAT0 = S.POS.start, S.VEL.start, S.RATES.start, S.QUAT.start


# the state row's position and velocity (ENU -> NED) and body rates (FLU -> FRD) as 9 picks
_ROW_PICKS = tuple(
    (offset + i, sign) for offset, perm in ((_POS0, _ENU_TO_NED), (_VEL0, _ENU_TO_NED), (_RATES0, _FLU_TO_FRD)) for i, sign in perm
)


class StepTruth:
    """`bridge.messages.Truth` of one state row, computed at once in floats (module doc)."""

    __slots__ = ("time_us", "p_ned_m", "v_ned_m_s", "a_ned_m_s2", "q_ned_frd", "rates_frd_rad_s",
                 "specific_force_frd_m_s2", "mag_frd_gauss")  # fmt: skip

    def __init__(self, time_us: int, state_row: np.ndarray, accel_enu_m_s2, gravity_m_s2: float) -> None:
        """`truth_ned_frd`'s arguments (but the rotor speed bound, which no field here needs);
        accel_enu_m_s2 a sequence of 3 floats (numpy scalars would work, slowly)."""
        row = state_row.tolist()
        self.time_us = int(time_us)
        p0, p1, p2, v0, v1, v2, w0, w1, w2 = [row[i] * sign for i, sign in _ROW_PICKS]
        self.p_ned_m, self.v_ned_m_s, self.rates_frd_rad_s = (p0, p1, p2), (v0, v1, v2), (w0, w1, w2)
        self.a_ned_m_s2 = a = tuple([accel_enu_m_s2[i] * sign for i, sign in _ENU_TO_NED])
        self.q_ned_frd = q = frames.quat_enu_flu_to_ned_frd_floats(*row[_QUAT0:_QUAT0 + 4])
        # specific force (acceleration - gravity) and the Earth's field rotated from NED into the
        # body: by the transpose of q's matrix, which is bit for bit the matrix of q's conjugate
        (r00, r10, r20), (r01, r11, r21), (r02, r12, r22) = frames.quat_matrix_rows(*q)
        # (the sums in the order numpy's einsum adds them here, so the values are Truth's bit for
        # bit on this numpy; the test holds them equal to 1e-12 whatever the order)
        fx, fy, fz = a[0] - 0.0, a[1] - 0.0, a[2] - gravity_m_s2
        self.specific_force_frd_m_s2 = (
            (r00 * fx + r02 * fz) + r01 * fy, (r10 * fx + r12 * fz) + r11 * fy, (r20 * fx + r22 * fz) + r21 * fy
        )
        mx, my, mz = _MAG_NED
        self.mag_frd_gauss = ((r00 * mx + r02 * mz) + r01 * my, (r10 * mx + r12 * mz) + r11 * my, (r20 * mx + r22 * mz) + r21 * my)
