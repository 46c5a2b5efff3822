"""The quadrotor dynamics, written once: a pure function (state, command, params, dt) -> state.

Batched over a leading environment axis. Every user (the gymnasium envs, ARS rollouts, the
MAVLink vehicle) calls `step`. Inside, a compiled kernel (numba) runs per environment and per
physics step:
  1. `ctbr` only: the PX4-style rate PID and mixer turn (collective thrust, body rates) into rotor
     speed commands; `motors`: the commands map linearly to rotor speed setpoints.
  2. First-order motor lag (separate rise and fall constants), integrated exactly for the
     command held over the step; then RK4 over position, velocity, attitude quaternion and body
     rates, each stage with the rotor speeds of its instant: 6-DOF rigid body (Euler's
     equations, diagonal inertia), rotor thrust (quadratic, or the Udacity advance-ratio
     propeller), reaction yaw torque, quadratic body drag, gravity.
  3. Ground contact at z = 0 (ENU): the vehicle never sinks below it; touching down faster than
     crash_speed_m_s or upside down latches `crashed`, which freezes the vehicle.
RK4 at the vehicle's physics rate keeps a 2 s aggressive manoeuvre within 1 cm and 0.5 degree of
a 0.1 ms reference (tests/sim/test_dynamics.py shows it).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from arsquad.sim.layout import CONTROL_LEVELS, CTBR, P, S
from arsquad.sim.vehicle import VehicleParams

# layout indices as module constants: the compiled kernel reads them as literals
_P_ADVANCE_RATIO_MODEL = P.ADVANCE_RATIO_MODEL
_P_CRASH_SPEED = P.CRASH_SPEED
_P_CT_POLY0 = P.CT_POLY0
_P_DRAG0 = P.DRAG0
_P_GRAVITY = P.GRAVITY
_P_INERTIA0 = P.INERTIA0
_P_K_THRUST = P.K_THRUST
_P_K_YAW = P.K_YAW
_P_MASS = P.MASS
_P_MIXER0 = P.MIXER0
_P_PROP_D = P.PROP_D
_P_RATE_D0 = P.RATE_D0
_P_RATE_I0 = P.RATE_I0
_P_RATE_I_LIMIT = P.RATE_I_LIMIT
_P_RATE_P0 = P.RATE_P0
_P_ROTOR_SPIN0 = P.ROTOR_SPIN0
_P_ROTOR_X0 = P.ROTOR_X0
_P_ROTOR_Y0 = P.ROTOR_Y0
_P_TAU_DOWN = P.TAU_DOWN
_P_TAU_UP = P.TAU_UP
_P_T_MAX_TOTAL = P.T_MAX_TOTAL
_P_W_MAX = P.W_MAX
_S_CRASHED = S.CRASHED
_S_SIZE = S.SIZE
_S_POS = S.POS
_S_POS0 = S.POS0
_S_PREV_RATES = S.PREV_RATES
_S_PREV_RATES0 = S.PREV_RATES0
_S_QUAT = S.QUAT
_S_QUAT0 = S.QUAT0
_S_RATES = S.RATES
_S_RATES0 = S.RATES0
_S_RATE_INT0 = S.RATE_INT0
_S_ROTORS = S.ROTORS
_S_ROTORS0 = S.ROTORS0
_S_VEL = S.VEL
_S_VEL0 = S.VEL0
_NC = S.N_CONTINUOUS
_PARALLEL_MIN_BATCH = 512  # below this, handing work to threads costs more than it saves


@numba.njit(cache=True, error_model="numpy", inline="always")
def _derivative(x, p, dx):
    """Time derivative dx of the continuous state x (17,). Rotor speeds are inputs here: the
    motor lag is integrated exactly by the caller, so their derivative entries are 0."""
    qw, qx, qy, qz = x[_S_QUAT0], x[_S_QUAT0 + 1], x[_S_QUAT0 + 2], x[_S_QUAT0 + 3]
    # rotation body (FLU) -> world (ENU), from a unit quaternion
    r00 = 1 - 2 * (qy * qy + qz * qz)
    r01 = 2 * (qx * qy - qw * qz)
    r02 = 2 * (qx * qz + qw * qy)
    r10 = 2 * (qx * qy + qw * qz)
    r11 = 1 - 2 * (qx * qx + qz * qz)
    r12 = 2 * (qy * qz - qw * qx)
    r20 = 2 * (qx * qz - qw * qy)
    r21 = 2 * (qy * qz + qw * qx)
    r22 = 1 - 2 * (qx * qx + qy * qy)
    vx, vy, vz = x[_S_VEL0], x[_S_VEL0 + 1], x[_S_VEL0 + 2]
    # world velocity in the body frame: R^T v
    vbx = r00 * vx + r10 * vy + r20 * vz
    vby = r01 * vx + r11 * vy + r21 * vz
    vbz = r02 * vx + r12 * vy + r22 * vz
    wx, wy, wz = x[_S_RATES0], x[_S_RATES0 + 1], x[_S_RATES0 + 2]

    k_thrust = p[_P_K_THRUST]
    advance = p[_P_ADVANCE_RATIO_MODEL] > 0.5
    c0, c1, c2 = p[_P_CT_POLY0], p[_P_CT_POLY0 + 1], p[_P_CT_POLY0 + 2]
    prop_d = p[_P_PROP_D]
    k_yaw = p[_P_K_YAW]
    thrust = 0.0
    tau_x = 0.0
    tau_y = 0.0
    tau_z = 0.0
    for i in range(4):
        w_r = x[_S_ROTORS0 + i]
        if w_r < 0.0:
            w_r = 0.0
        rx = p[_P_ROTOR_X0 + i]
        ry = p[_P_ROTOR_Y0 + i]
        t_i = k_thrust * w_r * w_r
        if advance:
            # Udacity propeller: C_T falls with the advance ratio J = V / (n D), V the axial
            # inflow through this rotor (body z velocity plus the rotation's share at the hub)
            n_rev_s = w_r / (2 * math.pi)
            if n_rev_s > 1e-9:
                inflow = vbz + (wx * ry - wy * rx)
                j = max(inflow, 0.0) / (n_rev_s * prop_d)
                ct = max(c0 + c1 * j + c2 * j * j, 0.0)
                t_i *= ct / c0
        thrust += t_i
        tau_x += ry * t_i
        tau_y -= rx * t_i
        tau_z -= p[_P_ROTOR_SPIN0 + i] * k_yaw * t_i  # a CCW rotor drags the body clockwise
        dx[_S_ROTORS0 + i] = 0.0

    # body forces: rotor thrust along body z, quadratic drag per body axis
    fbx = -p[_P_DRAG0] * abs(vbx) * vbx
    fby = -p[_P_DRAG0 + 1] * abs(vby) * vby
    fbz = thrust - p[_P_DRAG0 + 2] * abs(vbz) * vbz
    inv_m = 1.0 / p[_P_MASS]
    dx[_S_POS0] = vx
    dx[_S_POS0 + 1] = vy
    dx[_S_POS0 + 2] = vz
    dx[_S_VEL0] = (r00 * fbx + r01 * fby + r02 * fbz) * inv_m
    dx[_S_VEL0 + 1] = (r10 * fbx + r11 * fby + r12 * fbz) * inv_m
    dx[_S_VEL0 + 2] = (r20 * fbx + r21 * fby + r22 * fbz) * inv_m - p[_P_GRAVITY]
    # quaternion kinematics: q_dot = 0.5 q (x) (0, w_body)
    dx[_S_QUAT0] = -0.5 * (qx * wx + qy * wy + qz * wz)
    dx[_S_QUAT0 + 1] = 0.5 * (qw * wx + qy * wz - qz * wy)
    dx[_S_QUAT0 + 2] = 0.5 * (qw * wy - qx * wz + qz * wx)
    dx[_S_QUAT0 + 3] = 0.5 * (qw * wz + qx * wy - qy * wx)
    # Euler's equations: J w_dot = tau - w x (J w)
    ixx, iyy, izz = p[_P_INERTIA0], p[_P_INERTIA0 + 1], p[_P_INERTIA0 + 2]
    dx[_S_RATES0] = (tau_x - (wy * izz * wz - wz * iyy * wy)) / ixx
    dx[_S_RATES0 + 1] = (tau_y - (wz * ixx * wx - wx * izz * wz)) / iyy
    dx[_S_RATES0 + 2] = (tau_z - (wx * iyy * wy - wy * ixx * wx)) / izz


@numba.njit(cache=True, error_model="numpy", inline="always")
def _rate_controller(s, cmd, p, dt, w_cmd, alpha, torque, yaw_share):
    """PX4-style rate PID and mixer: (thrust, body rates) setpoint -> rotor speed commands.

    Updates the controller memory (integral, previous rates) held in the state row `s`;
    alpha (3,), torque (4,) and yaw_share (4,) are scratch space.
    """
    for a in range(3):
        rate = s[_S_RATES0 + a]
        err = cmd[1 + a] - rate
        integ = s[_S_RATE_INT0 + a] + err * dt
        lim = p[_P_RATE_I_LIMIT]
        integ = min(max(integ, -lim), lim)
        s[_S_RATE_INT0 + a] = integ
        accel_meas = (rate - s[_S_PREV_RATES0 + a]) / dt  # derivative on measurement, as PX4
        s[_S_PREV_RATES0 + a] = rate
        alpha[a] = p[_P_RATE_P0 + a] * err + p[_P_RATE_I0 + a] * integ - p[_P_RATE_D0 + a] * accel_meas
    collective_n = min(max(cmd[0], 0.0), 1.0) * p[_P_T_MAX_TOTAL]
    t_max = p[_P_T_MAX_TOTAL] / 4
    # mixer: rotor thrusts = M^-1 [collective, J alpha], desaturated in PX4's order of priority:
    # roll/pitch first (scaled down only if their spread alone exceeds the motors' range, and the
    # collective shifted to make room for them, as PX4's airmode for roll/pitch), then yaw (scaled
    # down to what the remaining headroom allows: it never moves the collective)
    for i in range(4):
        rp = 0.0
        for a in range(2):
            rp += p[_P_MIXER0 + 4 * i + 1 + a] * p[_P_INERTIA0 + a] * alpha[a]
        torque[i] = rp
        yaw_share[i] = p[_P_MIXER0 + 4 * i + 3] * p[_P_INERTIA0 + 2] * alpha[2]
    lo = torque.min()
    hi = torque.max()
    if hi - lo > t_max:
        scale = t_max / (hi - lo)
        for i in range(4):
            torque[i] *= scale
        lo *= scale
        hi *= scale
    base = collective_n / 4  # M^-1's first column is 1/4: VehicleParams requires centred rotors, sum(spin) = 0
    base = min(max(base, -lo), t_max - hi)
    yaw_scale = 1.0
    for i in range(4):
        room = t_max - (base + torque[i]) if yaw_share[i] > 0.0 else base + torque[i]
        need = abs(yaw_share[i])
        if need > room:
            yaw_scale = min(yaw_scale, max(room, 0.0) / need)
    for i in range(4):
        torque[i] += yaw_scale * yaw_share[i]
    k = p[_P_K_THRUST]
    for i in range(4):
        t_i = min(max(base + torque[i], 0.0), t_max)
        w_cmd[i] = math.sqrt(t_i / k)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _ground_contact(s, p):
    """Keep the vehicle at or above z = 0; a hard or upside-down touchdown latches `crashed`."""
    z = s[_S_POS0 + 2]
    if s[_S_CRASHED] > 0.5 or z >= 0.0:
        return
    qw, qx, qy, qz = s[_S_QUAT0], s[_S_QUAT0 + 1], s[_S_QUAT0 + 2], s[_S_QUAT0 + 3]
    body_z_up = 1 - 2 * (qx * qx + qy * qy)  # world z component of the body z axis
    if s[_S_VEL0 + 2] < -p[_P_CRASH_SPEED] or body_z_up < 0.0:
        s[_S_CRASHED] = 1.0
        for i in range(4):
            s[_S_ROTORS0 + i] = 0.0  # the motors are cut at once
    else:
        # resting on its legs: level the airframe, keep the heading
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        s[_S_QUAT0] = math.cos(yaw / 2)
        s[_S_QUAT0 + 1] = 0.0
        s[_S_QUAT0 + 2] = 0.0
        s[_S_QUAT0 + 3] = math.sin(yaw / 2)
    s[_S_POS0 + 2] = 0.0
    for a in range(3):
        s[_S_VEL0 + a] = 0.0  # ground friction stops it; it lifts off again once thrust > weight
        s[_S_RATES0 + a] = 0.0


@numba.njit(cache=True, error_model="numpy", inline="always")
def _step_one(s, cmd, level, p, dt, n_steps, scratch):
    """Advance one state row `s` in place by n_steps physics steps of dt, command held.

    scratch is a (7, 17) work array, allocated once per thread by the caller."""
    k1, k2, k3, k4, tmp = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
    w_cmd = scratch[5, :4]
    alpha = scratch[5, 4:7]
    torque = scratch[6, :4]
    w_half = scratch[6, 4:8]
    w_end = scratch[6, 8:12]
    yaw_share = scratch[6, 12:16]
    for _ in range(n_steps):
        if s[_S_CRASHED] > 0.5:
            for i in range(4):
                s[_S_ROTORS0 + i] = 0.0  # a crashed vehicle has its motors cut and stays put
            return
        if level == CTBR:
            _rate_controller(s, cmd, p, dt, w_cmd, alpha, torque, yaw_share)
        else:
            for i in range(4):
                w_cmd[i] = min(max(cmd[i], 0.0), 1.0) * p[_P_W_MAX]
        # first-order motor lag, exact for a command held over the step:
        # w(t) = w_cmd + (w0 - w_cmd) exp(-t / tau), tau the rise or fall constant (0: a jump)
        for i in range(4):
            w0 = s[_S_ROTORS0 + i]
            tau = p[_P_TAU_UP] if w_cmd[i] > w0 else p[_P_TAU_DOWN]
            if tau > 0.0:
                decay_half = math.exp(-0.5 * dt / tau)
            else:
                decay_half = 0.0
                s[_S_ROTORS0 + i] = w_cmd[i]
            w_half[i] = w_cmd[i] + (w0 - w_cmd[i]) * decay_half
            w_end[i] = w_cmd[i] + (w0 - w_cmd[i]) * decay_half * decay_half
        # RK4 over the rigid body, the rotor speeds of each stage taken from the exact lag
        x = s[:_NC]
        _derivative(x, p, k1)
        for j in range(_NC):
            tmp[j] = x[j] + 0.5 * dt * k1[j]
        tmp[_S_ROTORS] = w_half
        _derivative(tmp, p, k2)
        for j in range(_NC):
            tmp[j] = x[j] + 0.5 * dt * k2[j]
        tmp[_S_ROTORS] = w_half
        _derivative(tmp, p, k3)
        for j in range(_NC):
            tmp[j] = x[j] + dt * k3[j]
        tmp[_S_ROTORS] = w_end
        _derivative(tmp, p, k4)
        for j in range(_NC):
            x[j] += dt / 6.0 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j])
        x[_S_ROTORS] = w_end
        norm = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        for j in range(_S_QUAT0, _S_QUAT0 + 4):
            x[j] /= norm
        _ground_contact(s, p)


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _simulate(state, command, level, p, dt, n_steps):
    """Advance every row of `state` in place; releases the GIL so threads can share a batch."""
    scratch = np.empty((7, _NC))
    for e in range(state.shape[0]):
        _step_one(state[e], command[e], level, p, dt, n_steps, scratch)


_POOL: ThreadPoolExecutor | None = None
_N_THREADS = min(os.cpu_count() or 1, 8)


def _run_kernel(state, command, level, p, dt, n_steps):
    """Run the kernel, split across the machine's cores for large batches."""
    global _POOL
    n = state.shape[0]
    n_threads = _N_THREADS
    if n < _PARALLEL_MIN_BATCH or n_threads == 1:
        _simulate(state, command, level, p, dt, n_steps)
        return
    if _POOL is None:
        _POOL = ThreadPoolExecutor(n_threads, thread_name_prefix="arsquad-sim")
    bounds = [n * i // n_threads for i in range(n_threads + 1)]
    futures = [
        _POOL.submit(_simulate, state[a:b], command[a:b], level, p, dt, n_steps)
        for a, b in zip(bounds[:-1], bounds[1:])
    ]
    for f in futures:
        f.result()


def control_level_id(control: str | int) -> int:
    """The kernel's id of a control level name ("motors" or "ctbr")."""
    if isinstance(control, str) and control in CONTROL_LEVELS:
        return CONTROL_LEVELS[control]
    if not isinstance(control, str) and control in CONTROL_LEVELS.values():
        return int(control)
    raise ValueError(f"unknown control level {control!r} (known: {', '.join(CONTROL_LEVELS)})")


def step(
    state: np.ndarray,
    command: np.ndarray,
    params: VehicleParams,
    control: str | int,
    dt_s: float | None = None,
    n_steps: int = 1,
) -> np.ndarray:
    """Advance a batch of states (N, S.SIZE) by n_steps physics steps of dt_s (default: the
    vehicle's physics rate), each command row (N, 4) held for all of them. Returns a new array;
    the inputs are not modified."""
    state = np.asarray(state, dtype=np.float64)
    command = np.ascontiguousarray(command, dtype=np.float64)
    if state.ndim != 2 or state.shape[1] != S.SIZE:
        raise ValueError(f"state must have shape (N, {S.SIZE}), got {state.shape}")
    if command.shape != (state.shape[0], 4):
        raise ValueError(f"command must have shape ({state.shape[0]}, 4), got {command.shape}")
    dt = params.physics_dt_s if dt_s is None else float(dt_s)
    out = np.array(state, dtype=np.float64, order="C", copy=True)
    _run_kernel(out, command, control_level_id(control), params.kernel_array, dt, int(n_steps))
    return out


def make_state(
    n: int = 1,
    position_enu_m=(0.0, 0.0, 0.0),
    velocity_enu_m_s=(0.0, 0.0, 0.0),
    quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
    body_rates_flu_rad_s=(0.0, 0.0, 0.0),
    rotor_speeds_rad_s=(0.0, 0.0, 0.0, 0.0),
) -> np.ndarray:
    """A batch of n states; each argument broadcasts to (n, width). The quaternion is normalised
    and the rate controller starts with no memory (previous rates = current rates)."""
    s = np.zeros((n, S.SIZE))
    s[:, S.POS] = position_enu_m
    s[:, S.VEL] = velocity_enu_m_s
    q = np.broadcast_to(np.asarray(quaternion_wxyz, dtype=float), (n, 4))
    s[:, S.QUAT] = q / np.linalg.norm(q, axis=1, keepdims=True)
    s[:, S.RATES] = body_rates_flu_rad_s
    s[:, S.PREV_RATES] = s[:, S.RATES]
    s[:, S.ROTORS] = rotor_speeds_rad_s
    return s


def hover_state(params: VehicleParams, n: int = 1, position_enu_m=(0.0, 0.0, 10.0)) -> np.ndarray:
    """Level and at rest at `position_enu_m`, rotors spinning at hover speed."""
    return make_state(n, position_enu_m=position_enu_m, rotor_speeds_rad_s=params.hover_rotor_speed_rad_s)
