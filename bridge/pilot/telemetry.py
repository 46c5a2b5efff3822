"""Telemetry -> state (pure): what the autopilot reports, as the simulator's state row (ENU/FLU)."""

from __future__ import annotations

import collections

import struct

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import frames
from arsquad.sim.dynamics import make_state
from arsquad.sim.layout import S


POSITION_VELOCITY_SPAN_S = 0.1  # the window of position_velocity_ned: 5-6 samples at 50 Hz, about 50 ms of lag
MIN_POSITION_SAMPLES = 3


def state_from_telemetry(lpn, aq, actuators=None, max_rotor_speed_rad_s: float = 0.0,
                         velocity_ned_m_s=None) -> np.ndarray:  # fmt: skip
    """A state row (1, S.SIZE), ENU/FLU, from LOCAL_POSITION_NED and ATTITUDE_QUATERNION, and
    the rotor speeds from arsquad's ACTUATOR_OUTPUT_STATUS (fraction of max) when given, else NaN
    (unknown: PX4 and ArduCopter send no rotor speeds; recordings then show none, not zero). The
    rate controller's memory is not in the telemetry: zero. velocity_ned_m_s, when given (e.g.
    position_velocity_ned of the recent positions), replaces LOCAL_POSITION_NED's own velocity."""
    p_ned = np.array([lpn.x, lpn.y, lpn.z], dtype=float)
    v_ned = np.array([lpn.vx, lpn.vy, lpn.vz] if velocity_ned_m_s is None else velocity_ned_m_s, dtype=float)
    if v_ned.shape != (3,):
        raise ValueError(f"velocity_ned_m_s must have 3 components, got shape {v_ned.shape}")
    q_ned_frd = np.array([aq.q1, aq.q2, aq.q3, aq.q4], dtype=float)
    w_frd = np.array([aq.rollspeed, aq.pitchspeed, aq.yawspeed], dtype=float)
    return make_state(
        1,
        position_enu_m=frames.ned_to_enu(p_ned),
        velocity_enu_m_s=frames.ned_to_enu(v_ned),
        quaternion_wxyz=frames.quat_ned_frd_to_enu_flu(q_ned_frd),
        body_rates_flu_rad_s=frames.frd_to_flu(w_frd),
        rotor_speeds_rad_s=(np.asarray(actuators.actuator[:4], dtype=float) * max_rotor_speed_rad_s
                            if actuators is not None else np.nan),
    )  # fmt: skip


def position_velocity_ned(time_boot_ms, positions_ned_m, span_s: float = POSITION_VELOCITY_SPAN_S):
    """The velocity (NED, m/s) that the recent positions themselves show: the least-squares slope
    of position over time across the samples no older than span_s before the newest (one sample per
    time stamp; times in the autopilot's ms since boot, any order). None with fewer than
    MIN_POSITION_SAMPLES there.

    Why: on PX4 SIH (1.16) LOCAL_POSITION_NED's velocity disagrees with its own position and with
    SIH's truth by a bias of up to 0.5 m/s held for seconds (EKF2's GNSS velocity innovation stays
    at that size), while its position follows the truth within about 0.1 m; the slope of that
    position is within 0.05 m/s of the truth on average (bridge/pilot/README.md, "PX4 SIH")."""
    t_ms = np.asarray(time_boot_ms, dtype=float)
    p = np.asarray(positions_ned_m, dtype=float)
    if t_ms.ndim != 1 or p.shape != (len(t_ms), 3):
        raise ValueError(f"need n times and (n, 3) positions, got {t_ms.shape} and {p.shape}")
    if span_s <= 0:
        raise ValueError(f"span_s must be > 0, got {span_s}")
    if len(t_ms) < MIN_POSITION_SAMPLES:
        return None
    _, first = np.unique(t_ms, return_index=True)  # a repeated message counts once
    t_ms, p = t_ms[first], p[first]
    recent = t_ms >= t_ms[-1] - 1000.0 * span_s
    if np.count_nonzero(recent) < MIN_POSITION_SAMPLES:
        return None
    t = t_ms[recent]
    dt = (t - t.mean()) / 1000.0
    return (dt @ (p[recent] - p[recent].mean(axis=0))) / (dt @ dt)


class PositionHistory:
    """The recent LOCAL_POSITION_NED positions (one per time stamp, up to `size`), and the
    velocity they show (position_velocity_ned)."""

    def __init__(self, size: int) -> None:
        self._samples: collections.deque = collections.deque(maxlen=size)  # (time_boot_ms, NED m)

    def add(self, lpn) -> None:
        if not self._samples or self._samples[-1][0] != lpn.time_boot_ms:
            self._samples.append((lpn.time_boot_ms, (lpn.x, lpn.y, lpn.z)))

    def covered_s(self) -> float:
        """Seconds from the oldest sample kept to the newest (0 with fewer than two)."""
        return (self._samples[-1][0] - self._samples[0][0]) / 1000.0 if self._samples else 0.0

    def velocity_ned(self, span_s: float = POSITION_VELOCITY_SPAN_S):
        """position_velocity_ned of the samples kept (None with too few)."""
        return position_velocity_ned(*zip(*self._samples), span_s=span_s) if self._samples else None


def heading_aligned(state: np.ndarray, yaw_offset_rad: float, pivot_enu_m) -> np.ndarray:
    """The state turned by -yaw_offset_rad about the vertical through pivot_enu_m (ENU; yaw
    counter-clockwise seen from above): the task frame of a vehicle that faces yaw_offset_rad
    further than the task's start heading. Gravity is the only world direction of the dynamics and
    of hover's reward, so the turned flight is the same flight; body rates and rotor speeds are
    body quantities and stay as they are."""
    turn_enu = frames.quat_from_euler(0.0, 0.0, -float(yaw_offset_rad))
    pivot = np.asarray(pivot_enu_m, dtype=float)
    out = np.array(state, dtype=float, copy=True)
    out[:, S.POS] = pivot + frames.quat_rotate(turn_enu, out[:, S.POS] - pivot)
    out[:, S.VEL] = frames.quat_rotate(turn_enu, out[:, S.VEL])
    out[:, S.QUAT] = frames.quat_canonical(frames.quat_multiply(turn_enu, out[:, S.QUAT]))
    return out


def yaw_enu_rad(state: np.ndarray) -> float:
    """The heading (ENU yaw, rad) of a state row's attitude."""
    return float(frames.euler_from_quat(np.asarray(state)[0, S.QUAT])[2])


def param_value(msg, bytewise: bool = True) -> float:
    """A PARAM_VALUE's value. Integers travel bytewise in the float field where the autopilot
    says MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE (PX4, arsquad), as plain float values
    otherwise (ArduPilot's C cast)."""
    if bytewise and msg.param_type in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32,
                          mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16,
                          mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8):  # fmt: skip
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return float(msg.param_value)
