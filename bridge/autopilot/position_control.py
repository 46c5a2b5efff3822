"""The built-in cascaded multicopter controller, PX4-style, as pure functions (world ENU, body FLU).

    position --P--> velocity --PID--> acceleration --> thrust vector --> attitude --P--> body rates

Its output is the `ctbr` command of arsquad.sim (collective thrust as a fraction of the four
rotors' maximum static thrust, body rates FLU in rad/s), which the simulator's PX4-style rate
controller tracks at physics rate, exactly as for a `ctbr` policy.

Setpoints follow PX4's convention of NaN for "not controlled", per axis:
  position given -> position control (velocity, if also given, is a feed-forward);
  else velocity given -> velocity control; else -> the acceleration (default 0) is flown open loop.
Limits (PX4's parameters): |v_xy| <= MPC_XY_VEL_MAX, -MPC_Z_VEL_MAX_DN <= v_z <= MPC_Z_VEL_MAX_UP,
tilt <= MPC_TILTMAX_AIR, MPC_THR_MIN <= vertical thrust, |thrust| <= MPC_THR_MAX.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from arsquad.sim import frames
from arsquad.sim.layout import C, S

NAN3 = (math.nan, math.nan, math.nan)
_EZ = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Gains:
    """Controller gains and limits, named after the PX4 parameters they come from."""

    xy_p: float = 0.95  # MPC_XY_P, 1/s
    z_p: float = 1.0  # MPC_Z_P, 1/s
    xy_vel_p: float = 1.8  # MPC_XY_VEL_P_ACC, (m/s^2)/(m/s)
    xy_vel_i: float = 0.4  # MPC_XY_VEL_I_ACC, (m/s^2)/m
    xy_vel_d: float = 0.2  # MPC_XY_VEL_D_ACC, (m/s^2)/(m/s^2)
    z_vel_p: float = 4.0  # MPC_Z_VEL_P_ACC
    z_vel_i: float = 2.0  # MPC_Z_VEL_I_ACC
    z_vel_d: float = 0.0  # MPC_Z_VEL_D_ACC
    xy_vel_max_m_s: float = 12.0  # MPC_XY_VEL_MAX
    z_vel_max_up_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_max_dn_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max_rad: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    thr_hover: float = 0.5  # MPC_THR_HOVER, fraction of max collective thrust
    thr_min: float = 0.12  # MPC_THR_MIN
    thr_max: float = 1.0  # MPC_THR_MAX
    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P, (rad/s)/rad
    rate_max_rad_s: tuple[float, float, float] = (math.radians(220), math.radians(220), math.radians(200))
    # MPC_YAWRAUTO_MAX: yaw rate limit of position-controlled flight; a yaw step would otherwise
    # ask more yaw torque than the rotors have and the mixer would give it up to collective
    yaw_rate_auto_max_rad_s: float = math.radians(45.0)
    # MPC_ACC_HOR, MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX: how fast the velocity setpoint may change
    # (PX4 shapes it with a trajectory generator; a slew-rate limit keeps the same bounds)
    acc_hor_m_s2: float = 3.0
    acc_up_m_s2: float = 4.0
    acc_down_m_s2: float = 3.0
    gravity_m_s2: float = 9.81

    @classmethod
    def from_params(cls, p, gravity_m_s2: float) -> "Gains":
        """Gains from a ParamStore (or any mapping of PX4 names to values)."""
        return cls(
            xy_p=p["MPC_XY_P"], z_p=p["MPC_Z_P"],
            xy_vel_p=p["MPC_XY_VEL_P_ACC"], xy_vel_i=p["MPC_XY_VEL_I_ACC"], xy_vel_d=p["MPC_XY_VEL_D_ACC"],
            z_vel_p=p["MPC_Z_VEL_P_ACC"], z_vel_i=p["MPC_Z_VEL_I_ACC"], z_vel_d=p["MPC_Z_VEL_D_ACC"],
            xy_vel_max_m_s=p["MPC_XY_VEL_MAX"], z_vel_max_up_m_s=p["MPC_Z_VEL_MAX_UP"],
            z_vel_max_dn_m_s=p["MPC_Z_VEL_MAX_DN"], tilt_max_rad=math.radians(p["MPC_TILTMAX_AIR"]),
            thr_hover=p["MPC_THR_HOVER"], thr_min=p["MPC_THR_MIN"], thr_max=p["MPC_THR_MAX"],
            att_p=(p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]),
            rate_max_rad_s=tuple(math.radians(p[k]) for k in ("MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX")),
            yaw_rate_auto_max_rad_s=math.radians(p["MPC_YAWRAUTO_MAX"]),
            acc_hor_m_s2=p["MPC_ACC_HOR"], acc_up_m_s2=p["MPC_ACC_UP_MAX"], acc_down_m_s2=p["MPC_ACC_DOWN_MAX"],
            gravity_m_s2=gravity_m_s2,
        )  # fmt: skip


@dataclass(frozen=True)
class Setpoint:
    """A position/velocity/acceleration setpoint, world ENU; NaN entries are not controlled.

    yaw_rad is the ENU heading (0 faces east, counter-clockwise positive); NaN keeps the current
    one. The optional speed limits tighten the controller's (missions fly at cruise speed,
    takeoff and landing at their own vertical speeds)."""

    position_enu_m: tuple[float, float, float] = NAN3
    velocity_enu_m_s: tuple[float, float, float] = NAN3
    acceleration_enu_m_s2: tuple[float, float, float] = NAN3
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan
    xy_speed_max_m_s: float = math.nan
    z_speed_up_max_m_s: float = math.nan
    z_speed_dn_max_m_s: float = math.nan


@dataclass(frozen=True)
class Memory:
    """What the velocity PID remembers between control steps."""

    velocity_integral_enu_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    previous_velocity_enu_m_s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    previous_velocity_setpoint_enu_m_s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


def slew(v_sp: np.ndarray, previous: np.ndarray, v: np.ndarray, g: Gains, dt_s: float) -> np.ndarray:
    """Limit how fast the velocity setpoint changes: MPC_ACC_HOR horizontally, MPC_ACC_UP_MAX /
    MPC_ACC_DOWN_MAX vertically. An axis without a previous setpoint starts from the velocity."""
    out = v_sp.copy()
    start = np.where(np.isfinite(previous), previous, v)
    if np.all(np.isfinite(v_sp[:2])):
        d = v_sp[:2] - start[:2]
        n = float(np.hypot(d[0], d[1]))
        step = g.acc_hor_m_s2 * dt_s
        if n > step:
            out[:2] = start[:2] + d * (step / n)
    if np.isfinite(v_sp[2]):
        out[2] = min(max(v_sp[2], start[2] - g.acc_down_m_s2 * dt_s), start[2] + g.acc_up_m_s2 * dt_s)
    return out


# ---- position and velocity -----------------------------------------------------------------
def velocity_setpoint(p_enu: np.ndarray, sp: Setpoint, g: Gains) -> np.ndarray:
    """(3,) velocity setpoint from the position loop, limited; NaN on open-loop axes."""
    pos_sp = np.asarray(sp.position_enu_m, dtype=float)
    vel_ff = np.asarray(sp.velocity_enu_m_s, dtype=float)
    has_pos = np.isfinite(pos_sp)
    k = np.array([g.xy_p, g.xy_p, g.z_p])
    v_sp = np.where(has_pos, k * (np.where(has_pos, pos_sp, 0.0) - p_enu) + np.nan_to_num(vel_ff), vel_ff)
    xy_max = _tighter(g.xy_vel_max_m_s, sp.xy_speed_max_m_s)
    xy = v_sp[:2]
    finite_xy = np.isfinite(xy)
    speed = float(np.hypot(*np.where(finite_xy, xy, 0.0)))
    if speed > xy_max > 0 or xy_max == 0:
        v_sp[:2] = np.where(finite_xy, xy * (xy_max / speed if speed > 0 else 0.0), np.nan)
    if np.isfinite(v_sp[2]):
        up = _tighter(g.z_vel_max_up_m_s, sp.z_speed_up_max_m_s)
        dn = _tighter(g.z_vel_max_dn_m_s, sp.z_speed_dn_max_m_s)
        v_sp[2] = min(max(v_sp[2], -dn), up)
    return v_sp


def _tighter(limit: float, override: float) -> float:
    return limit if not math.isfinite(override) else min(limit, max(override, 0.0))


def thrust_vector(a_sp_enu: np.ndarray, g: Gains) -> tuple[np.ndarray, bool, bool]:
    """Collective thrust vector (world ENU, fraction of max thrust) for an acceleration setpoint,
    vertical first: MPC_THR_MIN <= t_z <= MPC_THR_MAX, then tilt and total within limits.
    Returns (thrust, vertical saturated, horizontal saturated)."""
    thr = (np.asarray(a_sp_enu, dtype=float) + np.array([0.0, 0.0, g.gravity_m_s2])) * (g.thr_hover / g.gravity_m_s2)
    t_z = min(max(thr[2], g.thr_min), g.thr_max)
    z_sat = t_z != thr[2]
    h = thr[:2]
    h_norm = float(np.hypot(h[0], h[1]))
    h_max = min(t_z * math.tan(g.tilt_max_rad), math.sqrt(max(g.thr_max**2 - t_z**2, 0.0)))
    xy_sat = h_norm > h_max
    if xy_sat:
        h = h * (h_max / h_norm)
    return np.array([h[0], h[1], t_z]), z_sat, xy_sat


def control(
    state_row: np.ndarray, sp: Setpoint, g: Gains, mem: Memory, dt_s: float
) -> tuple[np.ndarray, Memory]:
    """One control step: the ctbr command (4,) that flies `sp`, and the PID's new memory."""
    p = state_row[S.POS]
    v = state_row[S.VEL]
    q = state_row[S.QUAT]
    previous_v_sp = mem.previous_velocity_setpoint_enu_m_s
    v_sp = slew(velocity_setpoint(p, sp, g), previous_v_sp, v, g, dt_s)
    closed = np.isfinite(v_sp)
    # the setpoint's own acceleration as feed-forward, as PX4 feeds its trajectory's
    ramp = np.where(closed & np.isfinite(previous_v_sp), (v_sp - np.nan_to_num(previous_v_sp)) / dt_s, 0.0)
    err = np.where(closed, v_sp - v, 0.0) if closed.any() else np.zeros(3)
    prev = mem.previous_velocity_enu_m_s
    accel_meas = (v - prev) / dt_s if np.all(np.isfinite(prev)) else np.zeros(3)
    kp = np.array([g.xy_vel_p, g.xy_vel_p, g.z_vel_p])
    ki = np.array([g.xy_vel_i, g.xy_vel_i, g.z_vel_i])
    kd = np.array([g.xy_vel_d, g.xy_vel_d, g.z_vel_d])
    integ = np.where(closed, mem.velocity_integral_enu_m, 0.0)
    a_ff = np.nan_to_num(np.asarray(sp.acceleration_enu_m_s2, dtype=float))
    a_sp = a_ff + ramp + np.where(closed, kp * err + ki * integ - kd * accel_meas, 0.0)
    thr, z_sat, xy_sat = thrust_vector(a_sp, g)
    # integrate unless the output saturates in the direction of the error (anti-windup)
    grow = closed.copy()
    if z_sat and (err[2] > 0) == (thr[2] >= g.thr_max):
        grow[2] = False
    if xy_sat:
        grow[:2] = False
    integ = integ + np.where(grow, err * dt_s, 0.0)
    limit = np.array([3.0, 3.0, 0.5 * g.gravity_m_s2]) / np.maximum(ki, 1e-9)  # |I term| bound, m/s^2
    integ = np.clip(integ, -limit, limit)
    yaw = sp.yaw_rad if math.isfinite(sp.yaw_rad) else float(frames.euler_from_quat(q)[2])
    yaw_rate = sp.yaw_rate_rad_s if math.isfinite(sp.yaw_rate_rad_s) else 0.0
    q_sp = attitude_from_thrust(thr, yaw)
    command = attitude_command(state_row, q_sp, float(np.linalg.norm(thr)), yaw_rate, g)
    lim = g.yaw_rate_auto_max_rad_s
    command[C.RATES.start + 2] = min(max(command[C.RATES.start + 2], -lim), lim)
    return command, Memory(integ, v.copy(), v_sp)


# ---- attitude ---------------------------------------------------------------------------------
def shortest_arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The unit quaternion of the smallest rotation taking unit vector a to unit vector b."""
    d = float(np.dot(a, b))
    if d < -1.0 + 1e-9:  # opposite: any half turn about an axis normal to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis = axis / np.linalg.norm(axis)
        return np.array([0.0, *axis])
    q = np.array([1.0 + d, *np.cross(a, b)])
    return q / np.linalg.norm(q)


def yaw_quaternion(yaw_rad: float) -> np.ndarray:
    return np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])


def attitude_from_thrust(thrust_enu: np.ndarray, yaw_rad: float) -> np.ndarray:
    """The attitude (wxyz, body FLU -> ENU) whose body z points along the thrust, heading yaw."""
    n = float(np.linalg.norm(thrust_enu))
    z_b = thrust_enu / n if n > 1e-9 else _EZ
    q_yaw = yaw_quaternion(yaw_rad)
    z_in_yaw = frames.quat_rotate(frames.quat_conjugate(q_yaw), z_b)
    return frames.quat_multiply(q_yaw, shortest_arc(_EZ, z_in_yaw))


def attitude_rates(q: np.ndarray, q_sp: np.ndarray, yaw_rate_ff_rad_s: float, g: Gains) -> np.ndarray:
    """Body rates (FLU, rad/s) that turn attitude q towards q_sp, PX4's way: tilt first, the yaw
    error weighted down by MC_YAW_P / MC_ROLL_P, plus the yaw-rate feed-forward."""
    q = np.asarray(q, dtype=float)
    q_sp = np.asarray(q_sp, dtype=float)
    e_z = frames.quat_rotate(q, _EZ)
    e_z_sp = frames.quat_rotate(q_sp, _EZ)
    q_red = frames.quat_multiply(shortest_arc(e_z, e_z_sp), q)  # q tilted onto the target's z
    rp_gain = 0.5 * (g.att_p[0] + g.att_p[1])
    yaw_w = min(max(g.att_p[2] / rp_gain, 0.0), 1.0) if rp_gain > 0 else 0.0
    q_mix = frames.quat_multiply(frames.quat_conjugate(q_red), q_sp)  # the remaining rotation: yaw
    q_mix = q_mix if q_mix[0] >= 0 else -q_mix
    w = min(max(q_mix[0], -1.0), 1.0)
    z = min(max(q_mix[3], -1.0), 1.0)
    q_target = frames.quat_multiply(q_red, [math.cos(yaw_w * math.acos(w)), 0.0, 0.0, math.sin(yaw_w * math.asin(z))])
    q_err = frames.quat_multiply(frames.quat_conjugate(q), q_target)
    e = 2.0 * q_err[1:] * (1.0 if q_err[0] >= 0 else -1.0)  # small-angle rotation vector, body
    rates = e * np.array([g.att_p[0], g.att_p[1], rp_gain])
    rates = rates + frames.quat_rotate(frames.quat_conjugate(q), np.array([0.0, 0.0, yaw_rate_ff_rad_s]))
    lim = np.asarray(g.rate_max_rad_s)
    return np.clip(rates, -lim, lim)


def attitude_command(
    state_row: np.ndarray, q_sp: np.ndarray, collective: float, yaw_rate_ff_rad_s: float, g: Gains
) -> np.ndarray:
    """The ctbr command (4,) holding attitude q_sp with a collective thrust fraction."""
    cmd = np.empty(C.SIZE)
    cmd[C.THRUST] = min(max(collective, 0.0), 1.0)
    cmd[C.RATES] = attitude_rates(state_row[S.QUAT], q_sp, yaw_rate_ff_rad_s, g)
    return cmd
