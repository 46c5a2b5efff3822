"""Telemetry -> state (pure): what the autopilot reports, as the simulator's state row (ENU/FLU)."""

from __future__ import annotations

import struct

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import frames
from arsquad.sim.dynamics import make_state
from arsquad.sim.layout import S


def state_from_telemetry(lpn, aq, actuators=None, max_rotor_speed_rad_s: float = 0.0) -> np.ndarray:
    """A state row (1, S.SIZE), ENU/FLU, from LOCAL_POSITION_NED and ATTITUDE_QUATERNION, and
    the rotor speeds from arsquad's ACTUATOR_OUTPUT_STATUS (fraction of max) when given, else NaN
    (unknown: PX4 and ArduCopter send no rotor speeds; recordings then show none, not zero). The
    rate controller's memory is not in the telemetry: zero."""
    p_ned = np.array([lpn.x, lpn.y, lpn.z], dtype=float)
    v_ned = np.array([lpn.vx, lpn.vy, lpn.vz], dtype=float)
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
