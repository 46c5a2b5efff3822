"""Telemetry -> state (pure): what the autopilot reports, as the simulator's state row (ENU/FLU)."""

from __future__ import annotations

import struct

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import frames
from arsquad.sim.dynamics import make_state


def state_from_telemetry(lpn, aq, actuators=None, max_rotor_speed_rad_s: float = 0.0) -> np.ndarray:
    """A state row (1, S.SIZE), ENU/FLU, from LOCAL_POSITION_NED and ATTITUDE_QUATERNION, and
    the rotor speeds from arsquad's ACTUATOR_OUTPUT_STATUS (fraction of max) when given. The rate
    controller's memory is not in the telemetry: zero."""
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
                            if actuators is not None else 0.0),
    )  # fmt: skip


def param_value(msg) -> float:
    """A PARAM_VALUE's value; integers are encoded bytewise in the float field, as PX4 does."""
    if msg.param_type in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32,
                          mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16,
                          mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8):  # fmt: skip
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return float(msg.param_value)
