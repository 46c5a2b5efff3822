"""Offboard setpoints (pure): MAVLink setpoint messages (NED/FRD) -> commands of the simulator.

  SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT -> a position/velocity/acceleration setpoint for
      the built-in position controller (which outputs a `ctbr` command);
  SET_ATTITUDE_TARGET, attitude ignored -> the `ctbr` command itself: collective thrust 0..1
      (fraction of the four rotors' maximum static thrust) and body rates FRD -> FLU;
  SET_ATTITUDE_TARGET with a quaternion -> attitude control plus that thrust;
  SET_ACTUATOR_CONTROL_TARGET (this vehicle's extension, group_mlx 0) -> the `motors` command:
      controls[0..3] are the four motor commands 0..1 (fraction of max rotor speed), in the
      vehicle file's rotor order; controls[4..7] must be 0 or NaN.

Anything not finite, out of range or in an unsupported frame raises BadSetpoint, and the vehicle
drops the message (PX4 drops bad setpoints the same way: no ACK is owed for a setpoint).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import frames
from arsquad.sim.layout import C, S
from bridge import geo
from bridge.autopilot import position_control as pc

MAX_POSITION_M = 1e5
MAX_SPEED_M_S = 50.0
MAX_ACCEL_M_S2 = 50.0
MAX_BODY_RATE_RAD_S = 50.0
MAX_YAW_RATE_RAD_S = 20.0

POS_IGNORE = 0b111
VEL_IGNORE = 0b111000
ACC_IGNORE = 0b111000000
FORCE_SET = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
YAW_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
YAW_RATE_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
LOCAL_FRAMES = {
    mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED,
}  # fmt: skip
GLOBAL_INT_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}  # fmt: skip




class BadSetpoint(ValueError):
    """A setpoint the vehicle refuses; `kind` names the bad-input counter."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind


@dataclass(frozen=True)
class OffboardSetpoint:
    """The latest offboard setpoint, decoded: one of four kinds."""

    kind: str  # "position", "attitude", "rates", "motors"
    position: pc.Setpoint | None = None
    q_enu_flu: np.ndarray | None = None  # attitude kind
    rates_flu_rad_s: np.ndarray | None = None  # rates kind; attitude kind: feed-forward
    thrust: float = math.nan  # attitude and rates kinds, 0..1
    motors: np.ndarray | None = None  # motors kind, (4,) 0..1


# ---- frame helpers (through arsquad.sim.frames only) ---------------------------------------
def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """A heading measured from north clockwise (NED) as arsquad's ENU yaw (from east, CCW)."""
    q_ned_frd = frames.quat_from_euler(0.0, 0.0, yaw_ned_rad)
    return float(frames.euler_from_quat(frames.quat_ned_frd_to_enu_flu(q_ned_frd))[2])


def yaw_rate_ned_to_enu(rate_ned_rad_s: float) -> float:
    """Yaw rate about NED down as yaw rate about ENU up."""
    return float(frames.ned_to_enu(np.array([0.0, 0.0, rate_ned_rad_s]))[2])


def heading_ned(state_row: np.ndarray) -> float:
    return float(frames.euler_from_quat(frames.quat_enu_flu_to_ned_frd(state_row[S.QUAT]))[2])


def _rotate_yaw_ned(v_ned: np.ndarray, yaw_ned: float) -> np.ndarray:
    """A vector given in the heading frame (x forward, y right, z down) in NED."""
    c, s = math.cos(yaw_ned), math.sin(yaw_ned)
    return np.array([c * v_ned[0] - s * v_ned[1], s * v_ned[0] + c * v_ned[1], v_ned[2]])


def _finite(values, limit: float, what: str) -> np.ndarray:
    a = [float(x) for x in values]
    for x in a:
        if not math.isfinite(x):
            raise BadSetpoint("nan_setpoint", f"{what} not finite: {a}")
        if abs(x) > limit:
            raise BadSetpoint("out_of_range_setpoint", f"{what} beyond {limit:g}: {a}")
    return np.array(a)


# ---- position targets -------------------------------------------------------------------------
def _position_setpoint(
    type_mask: int, p_ned: np.ndarray | None, v_ned: np.ndarray, a_ned: np.ndarray, yaw: float, yaw_rate: float
) -> OffboardSetpoint:
    """Common tail of the two position-target messages (NED inputs, mask already checked)."""
    nan3 = np.full(3, np.nan)
    p_enu = frames.ned_to_enu(p_ned) if p_ned is not None else nan3
    v_enu = frames.ned_to_enu(v_ned) if not type_mask & VEL_IGNORE else nan3
    a_enu = frames.ned_to_enu(a_ned) if not type_mask & ACC_IGNORE else nan3
    yaw_enu = yaw_ned_to_enu(yaw) if math.isfinite(yaw) else math.nan
    yaw_rate_enu = yaw_rate_ned_to_enu(yaw_rate) if math.isfinite(yaw_rate) else math.nan
    sp = pc.Setpoint(tuple(p_enu), tuple(v_enu), tuple(a_enu), yaw_enu, yaw_rate_enu)
    return OffboardSetpoint("position", position=sp)


def _yaw_fields(msg, mask: int) -> tuple[float, float]:
    """yaw and yaw_rate where the mask uses them; NaN there means "keep the heading" (PX4)."""
    yaw = msg.yaw if not mask & YAW_IGNORE else math.nan
    yaw_rate = msg.yaw_rate if not mask & YAW_RATE_IGNORE else math.nan
    if math.isinf(yaw) or abs(yaw) > 4 * math.pi:
        raise BadSetpoint("out_of_range_setpoint", f"yaw {yaw}")
    if math.isinf(yaw_rate) or abs(yaw_rate) > MAX_YAW_RATE_RAD_S:
        raise BadSetpoint("out_of_range_setpoint", f"yaw_rate {yaw_rate}")
    return yaw, yaw_rate


def _check_mask(type_mask: int) -> None:
    if type_mask & FORCE_SET:
        raise BadSetpoint("unsupported_setpoint", "force setpoints (FORCE_SET) are not supported")
    if type_mask & POS_IGNORE not in (0, POS_IGNORE):
        raise BadSetpoint("unsupported_setpoint", "position must be given on all three axes or none")
    if (type_mask & (POS_IGNORE | VEL_IGNORE | ACC_IGNORE)) == (POS_IGNORE | VEL_IGNORE | ACC_IGNORE):
        raise BadSetpoint("unsupported_setpoint", "type_mask ignores position, velocity and acceleration")


def _given(type_mask: int, ignore_bits: int, values, limit: float, what: str) -> np.ndarray:
    """The three values of a field group, checked per axis where the mask uses them (NaN elsewhere)."""
    out = np.full(3, np.nan)
    for i, bit in enumerate((ignore_bits & -ignore_bits) << k for k in range(3)):
        if not type_mask & bit:
            out[i] = _finite([values[i]], limit, what)[0]
    return out


def _target_fields(msg, frames_allowed: set):
    """What both position-target messages share: the mask, the frame check, velocity,
    acceleration and yaw fields (checked)."""
    mask = int(msg.type_mask) & 0x0FFF  # PX4's takeoff/land/idle bits (0x1000..) are not used
    _check_mask(mask)
    if msg.coordinate_frame not in frames_allowed:
        raise BadSetpoint("unsupported_setpoint", f"coordinate_frame {msg.coordinate_frame} not supported")
    v = _given(mask, VEL_IGNORE, (msg.vx, msg.vy, msg.vz), MAX_SPEED_M_S, "velocity")
    a = _given(mask, ACC_IGNORE, (msg.afx, msg.afy, msg.afz), MAX_ACCEL_M_S2, "acceleration")
    yaw, yaw_rate = _yaw_fields(msg, mask)
    return mask, v, a, yaw, yaw_rate


def decode_position_target_local(msg, state_row: np.ndarray) -> OffboardSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, LOCAL_OFFSET_NED (position relative to
    the vehicle), BODY_NED (velocity and acceleration in the heading frame) or BODY_OFFSET_NED."""
    mask, v, a, yaw, yaw_rate = _target_fields(msg, LOCAL_FRAMES)
    frame = msg.coordinate_frame
    p = None
    if not mask & POS_IGNORE:
        p = _finite([msg.x, msg.y, msg.z], MAX_POSITION_M, "position")
    here_ned = frames.enu_to_ned(state_row[S.POS])
    body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
    if body:
        heading = heading_ned(state_row)
        v = _rotate_yaw_ned(np.nan_to_num(v), heading) if not mask & VEL_IGNORE else v
        a = _rotate_yaw_ned(np.nan_to_num(a), heading) if not mask & ACC_IGNORE else a
        if p is not None:
            p = here_ned + _rotate_yaw_ned(p, heading)
    elif frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED and p is not None:
        p = here_ned + p
    return _position_setpoint(mask, p, v, a, yaw, yaw_rate)


def decode_position_target_global(msg, origin: geo.Origin, home_ned_m: np.ndarray) -> OffboardSetpoint:
    """SET_POSITION_TARGET_GLOBAL_INT: latitude/longitude degE7, altitude AMSL (GLOBAL_INT) or above
    home (RELATIVE_ALT_INT, TERRAIN_ALT_INT on this flat ground); velocities NED."""
    mask, v, a, yaw, yaw_rate = _target_fields(msg, GLOBAL_INT_FRAMES)
    p = None
    if not mask & POS_IGNORE:
        if not (-90e7 <= msg.lat_int <= 90e7 and -180e7 <= msg.lon_int <= 180e7):
            raise BadSetpoint("out_of_range_setpoint", f"latitude/longitude out of range: {msg.lat_int}, {msg.lon_int}")
        alt = _finite([msg.alt], 1e4, "altitude")[0]
        north, east, _ = geo.to_local(origin, msg.lat_int * 1e-7, msg.lon_int * 1e-7, origin.alt_amsl_m)
        if msg.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_INT:
            down = origin.alt_amsl_m - alt
        else:
            down = float(home_ned_m[2]) - alt
        p = _finite([north, east, down], MAX_POSITION_M, "position")
    return _position_setpoint(mask, p, v, a, yaw, yaw_rate)


# ---- attitude and actuator targets ------------------------------------------------------------
def decode_attitude_target(msg, last_thrust: float) -> OffboardSetpoint:
    """SET_ATTITUDE_TARGET: body rates FRD (rad/s) and thrust 0..1, with or without a quaternion
    (NED/FRD). THROTTLE_IGNORE keeps the previous thrust; ignored rate axes are 0."""
    mask = int(msg.type_mask)
    rates_frd = np.zeros(3)
    for i, (bit, value) in enumerate(zip((1, 2, 4), (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate))):
        if not mask & bit:
            rates_frd[i] = _finite([value], MAX_BODY_RATE_RAD_S, "body rate")[0]
    if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
        thrust = last_thrust
    else:
        thrust = float(_finite([msg.thrust], 1e9, "thrust")[0])
        if not 0.0 <= thrust <= 1.0:
            raise BadSetpoint("out_of_range_setpoint", f"thrust {thrust} outside [0, 1]")
    rates_flu = frames.frd_to_flu(rates_frd)
    if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
        if (mask & 0b111) == 0b111:
            raise BadSetpoint("unsupported_setpoint", "type_mask ignores attitude and all body rates")
        return OffboardSetpoint("rates", rates_flu_rad_s=rates_flu, thrust=thrust)
    q = _finite(msg.q, 2.0, "quaternion")
    norm = float(np.linalg.norm(q))
    if not 0.9 < norm < 1.1:
        raise BadSetpoint("out_of_range_setpoint", f"quaternion norm {norm:.3f} is not 1")
    q_enu_flu = frames.quat_ned_frd_to_enu_flu(q / norm)
    return OffboardSetpoint("attitude", q_enu_flu=q_enu_flu, rates_flu_rad_s=rates_flu, thrust=thrust)


def decode_actuator_control_target(msg) -> OffboardSetpoint:
    """SET_ACTUATOR_CONTROL_TARGET, group 0: controls[0..3] the motor commands 0..1."""
    if msg.group_mlx != 0:
        raise BadSetpoint("unsupported_setpoint", f"actuator group {msg.group_mlx} (only group 0, the motors)")
    controls = np.asarray(msg.controls, dtype=float)
    motors = _finite(controls[:4], 1e9, "motor command")
    if np.any(motors < 0.0) or np.any(motors > 1.0):
        raise BadSetpoint("out_of_range_setpoint", f"motor commands outside [0, 1]: {motors.tolist()}")
    rest = controls[4:]
    if np.any(np.isfinite(rest) & (rest != 0.0)):
        raise BadSetpoint("unsupported_setpoint", "controls[4..7] must be 0 or NaN (four motors)")
    return OffboardSetpoint("motors", motors=motors)


# ---- setpoint -> command ----------------------------------------------------------------------
def ctbr_command(thrust: float, rates_flu_rad_s: np.ndarray) -> np.ndarray:
    cmd = np.empty(C.SIZE)
    cmd[C.THRUST] = thrust
    cmd[C.RATES] = rates_flu_rad_s
    return cmd
