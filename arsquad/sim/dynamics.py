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
from arsquad.sim import kernel_cache
from arsquad.sim.vehicle import VehicleParams

kernel_cache.guard()  # before anything is compiled: drop a cache that no longer matches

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
_P_WIND0 = P.WIND0
_P_THRUST_SCALE = P.THRUST_SCALE
_P_CTRL_INERTIA0 = P.CTRL_INERTIA0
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
_NB = S.ROTORS0  # the rigid body: position, velocity, quaternion, body rates (what RK4 advances)
# rows of advance_row's work array (new_work)
_W_K1, _W_K2, _W_K3, _W_K4, _W_TMP = 0, 1, 2, 3, 4  # RK4 stage derivatives, stage state (_NC)
_W_CMD, _W_HALF, _W_END = 5, 6, 7  # rotor speed commands, lagged speeds at dt/2 and dt (4)
_W_ALPHA, _W_TORQUE, _W_YAW = 8, 9, 10  # rate controller: angular accel. (3), rotor shares (4)
_W_ROWS = 11
_INV_TWO_PI = 1.0 / (2.0 * math.pi)  # rad/s -> rev/s
_PARALLEL_MIN_BATCH = 512  # below this, handing one control step to threads costs more than it saves


@numba.njit(cache=True, error_model="numpy", inline="always")
def _derivative(xs, xr, p, inv_mass, inv_ixx, inv_iyy, inv_izz, ds, dr):
    """Time derivative ds[dr] of the rigid body (the first _NB columns) in the continuous state
    xs[xr]. Rotor speeds are inputs here: the motor lag is integrated exactly by the caller, so
    they have no derivative. inv_*: 1 / mass and 1 / the inertias, divided once per call of
    advance_row, not per stage. (Rows of 2-D arrays, not views: a view costs more than this.)"""
    qw, qx, qy, qz = xs[xr, _S_QUAT0], xs[xr, _S_QUAT0 + 1], xs[xr, _S_QUAT0 + 2], xs[xr, _S_QUAT0 + 3]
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
    vx, vy, vz = xs[xr, _S_VEL0], xs[xr, _S_VEL0 + 1], xs[xr, _S_VEL0 + 2]
    # airspeed (velocity relative to the wind, ENU) in the body frame: R^T (v - wind); drag and
    # the propeller's inflow see the air, not the ground
    ax, ay, az = vx - p[_P_WIND0], vy - p[_P_WIND0 + 1], vz - p[_P_WIND0 + 2]
    vbx = r00 * ax + r10 * ay + r20 * az
    vby = r01 * ax + r11 * ay + r21 * az
    vbz = r02 * ax + r12 * ay + r22 * az
    wx, wy, wz = xs[xr, _S_RATES0], xs[xr, _S_RATES0 + 1], xs[xr, _S_RATES0 + 2]

    k_thrust = p[_P_K_THRUST] * p[_P_THRUST_SCALE]  # the true rotors (the mixer assumes K_THRUST)
    advance = p[_P_ADVANCE_RATIO_MODEL] > 0.5
    c0, c1, c2 = p[_P_CT_POLY0], p[_P_CT_POLY0 + 1], p[_P_CT_POLY0 + 2]
    prop_d = p[_P_PROP_D]
    inv_c0 = 1.0 / c0 if advance else 0.0
    k_yaw = p[_P_K_YAW]
    # every parameter read before the first store into ds (which might alias p for the compiler)
    drag_x, drag_y, drag_z = p[_P_DRAG0], p[_P_DRAG0 + 1], p[_P_DRAG0 + 2]
    gravity = p[_P_GRAVITY]
    ixx, iyy, izz = p[_P_INERTIA0], p[_P_INERTIA0 + 1], p[_P_INERTIA0 + 2]
    thrust = 0.0
    tau_x = 0.0
    tau_y = 0.0
    tau_z = 0.0
    for i in range(4):
        w_r = xs[xr, _S_ROTORS0 + i]
        if w_r < 0.0:
            w_r = 0.0
        rx = p[_P_ROTOR_X0 + i]
        ry = p[_P_ROTOR_Y0 + i]
        t_i = k_thrust * w_r * w_r
        if advance:
            # Udacity propeller: C_T falls with the advance ratio J = V / (n D), V the axial
            # inflow through this rotor (body z velocity plus the rotation's share at the hub);
            # without inflow J = 0 and C_T is the static c0, so the divisions are skipped
            inflow = vbz + (wx * ry - wy * rx)
            if inflow > 0.0:
                n_rev_s = w_r * _INV_TWO_PI
                if n_rev_s > 1e-9:
                    j = inflow / (n_rev_s * prop_d)
                    ct = max(c0 + c1 * j + c2 * j * j, 0.0)
                    t_i *= ct * inv_c0
        thrust += t_i
        tau_x += ry * t_i
        tau_y -= rx * t_i
        tau_z -= p[_P_ROTOR_SPIN0 + i] * k_yaw * t_i  # a CCW rotor drags the body clockwise

    # body forces: rotor thrust along body z, quadratic drag per body axis
    fbx = -drag_x * abs(vbx) * vbx
    fby = -drag_y * abs(vby) * vby
    fbz = thrust - drag_z * abs(vbz) * vbz
    ds[dr, _S_POS0] = vx
    ds[dr, _S_POS0 + 1] = vy
    ds[dr, _S_POS0 + 2] = vz
    ds[dr, _S_VEL0] = (r00 * fbx + r01 * fby + r02 * fbz) * inv_mass
    ds[dr, _S_VEL0 + 1] = (r10 * fbx + r11 * fby + r12 * fbz) * inv_mass
    ds[dr, _S_VEL0 + 2] = (r20 * fbx + r21 * fby + r22 * fbz) * inv_mass - gravity
    # quaternion kinematics: q_dot = 0.5 q (x) (0, w_body)
    ds[dr, _S_QUAT0] = -0.5 * (qx * wx + qy * wy + qz * wz)
    ds[dr, _S_QUAT0 + 1] = 0.5 * (qw * wx + qy * wz - qz * wy)
    ds[dr, _S_QUAT0 + 2] = 0.5 * (qw * wy - qx * wz + qz * wx)
    ds[dr, _S_QUAT0 + 3] = 0.5 * (qw * wz + qx * wy - qy * wx)
    # Euler's equations: J w_dot = tau - w x (J w)
    ds[dr, _S_RATES0] = (tau_x - (wy * izz * wz - wz * iyy * wy)) * inv_ixx
    ds[dr, _S_RATES0 + 1] = (tau_y - (wz * ixx * wx - wx * izz * wz)) * inv_iyy
    ds[dr, _S_RATES0 + 2] = (tau_z - (wx * iyy * wy - wy * ixx * wx)) * inv_izz


@numba.njit(cache=True, error_model="numpy", inline="always")
def _rate_controller(st, e, cmds, c, p, dt, w):
    """PX4-style rate PID and mixer: (thrust, body rates) setpoint cmds[c] -> rotor speed
    commands w[_W_CMD + i]. Updates the controller memory (integral, previous rates) held in
    the state row st[e]; w is the work array (rows _W_*)."""
    for a in range(3):
        rate = st[e, _S_RATES0 + a]
        err = cmds[c, 1 + a] - rate
        integ = st[e, _S_RATE_INT0 + a] + err * dt
        lim = p[_P_RATE_I_LIMIT]
        integ = min(max(integ, -lim), lim)
        st[e, _S_RATE_INT0 + a] = integ
        accel_meas = (rate - st[e, _S_PREV_RATES0 + a]) / dt  # derivative on measurement, as PX4
        st[e, _S_PREV_RATES0 + a] = rate
        w[_W_ALPHA, a] = p[_P_RATE_P0 + a] * err + p[_P_RATE_I0 + a] * integ - p[_P_RATE_D0 + a] * accel_meas
    collective_n = min(max(cmds[c, 0], 0.0), 1.0) * p[_P_T_MAX_TOTAL]
    t_max = p[_P_T_MAX_TOTAL] / 4
    # mixer: rotor thrusts = M^-1 [collective, J alpha], desaturated in PX4's order of priority:
    # roll/pitch first (scaled down only if their spread alone exceeds the motors' range, and the
    # collective shifted to make room for them, as PX4's airmode for roll/pitch), then yaw (scaled
    # down to what the remaining headroom allows: it never moves the collective)
    for i in range(4):
        rp = 0.0
        for a in range(2):
            rp += p[_P_MIXER0 + 4 * i + 1 + a] * p[_P_CTRL_INERTIA0 + a] * w[_W_ALPHA, a]
        w[_W_TORQUE, i] = rp
        w[_W_YAW, i] = p[_P_MIXER0 + 4 * i + 3] * p[_P_CTRL_INERTIA0 + 2] * w[_W_ALPHA, 2]
    lo = min(min(w[_W_TORQUE, 0], w[_W_TORQUE, 1]), min(w[_W_TORQUE, 2], w[_W_TORQUE, 3]))
    hi = max(max(w[_W_TORQUE, 0], w[_W_TORQUE, 1]), max(w[_W_TORQUE, 2], w[_W_TORQUE, 3]))
    if hi - lo > t_max:
        scale = t_max / (hi - lo)
        for i in range(4):
            w[_W_TORQUE, i] *= scale
        lo *= scale
        hi *= scale
    base = collective_n / 4  # M^-1's first column is 1/4: VehicleParams requires centred rotors, sum(spin) = 0
    base = min(max(base, -lo), t_max - hi)
    yaw_scale = 1.0
    for i in range(4):
        room = t_max - (base + w[_W_TORQUE, i]) if w[_W_YAW, i] > 0.0 else base + w[_W_TORQUE, i]
        need = abs(w[_W_YAW, i])
        if need > room:
            yaw_scale = min(yaw_scale, max(room, 0.0) / need)
    for i in range(4):
        w[_W_TORQUE, i] += yaw_scale * w[_W_YAW, i]
    k = p[_P_K_THRUST]
    for i in range(4):
        t_i = min(max(base + w[_W_TORQUE, i], 0.0), t_max)
        w[_W_CMD, i] = math.sqrt(t_i / k)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _ground_contact(st, e, p):
    """Keep the vehicle at or above z = 0; a hard or upside-down touchdown latches `crashed`."""
    z = st[e, _S_POS0 + 2]
    if st[e, _S_CRASHED] > 0.5 or z >= 0.0:
        return
    qw, qx, qy, qz = st[e, _S_QUAT0], st[e, _S_QUAT0 + 1], st[e, _S_QUAT0 + 2], st[e, _S_QUAT0 + 3]
    body_z_up = 1 - 2 * (qx * qx + qy * qy)  # world z component of the body z axis
    if st[e, _S_VEL0 + 2] < -p[_P_CRASH_SPEED] or body_z_up < 0.0:
        st[e, _S_CRASHED] = 1.0
        for i in range(4):
            st[e, _S_ROTORS0 + i] = 0.0  # the motors are cut at once
    else:
        # resting on its legs: level the airframe, keep the heading
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        st[e, _S_QUAT0] = math.cos(yaw / 2)
        st[e, _S_QUAT0 + 1] = 0.0
        st[e, _S_QUAT0 + 2] = 0.0
        st[e, _S_QUAT0 + 3] = math.sin(yaw / 2)
    st[e, _S_POS0 + 2] = 0.0
    for a in range(3):
        st[e, _S_VEL0 + a] = 0.0  # ground friction stops it; it lifts off again once thrust > weight
        st[e, _S_RATES0 + a] = 0.0


@numba.njit(cache=True, error_model="numpy", inline="always")
def lag_decays(p, dt):
    """exp(-dt / (2 tau)) for the rise and the fall time constants (0 for a jump): the motor
    lag's decay over half a physics step, constant for a vehicle and dt, so computed once."""
    up = math.exp(-0.5 * dt / p[_P_TAU_UP]) if p[_P_TAU_UP] > 0.0 else 0.0
    down = math.exp(-0.5 * dt / p[_P_TAU_DOWN]) if p[_P_TAU_DOWN] > 0.0 else 0.0
    return up, down


@numba.njit(cache=True, error_model="numpy")
def advance_row(st, e, cmds, c, level, p, dt, n_steps, decay_up, decay_down, w):
    """The physics of `step` for the state row st[e], in place: n_steps physics steps of dt with
    the command cmds[c] held; decay_up/down from lag_decays(p, dt); w from new_work(), one per
    thread. The compiled form every fused loop calls (tasks.kernels, ars.fused): there is no
    other copy of the physics. Rows are addressed by index, never sliced into views: at two
    physics steps per call, a view's reference counting would cost more than the physics."""
    # constant over the call: the divisions of every RK4 stage become multiplications
    inv_mass = 1.0 / p[_P_MASS]
    inv_ixx, inv_iyy, inv_izz = 1.0 / p[_P_INERTIA0], 1.0 / p[_P_INERTIA0 + 1], 1.0 / p[_P_INERTIA0 + 2]
    for _ in range(n_steps):
        if st[e, _S_CRASHED] > 0.5:
            for i in range(4):
                st[e, _S_ROTORS0 + i] = 0.0  # a crashed vehicle has its motors cut and stays put
            return
        if level == CTBR:
            _rate_controller(st, e, cmds, c, p, dt, w)
        else:
            for i in range(4):
                w[_W_CMD, i] = min(max(cmds[c, i], 0.0), 1.0) * p[_P_W_MAX]
        # first-order motor lag, exact for a command held over the step:
        # w(t) = w_cmd + (w0 - w_cmd) exp(-t / tau), tau the rise or fall constant (0: a jump)
        for i in range(4):
            w0 = st[e, _S_ROTORS0 + i]
            w_cmd = w[_W_CMD, i]
            rising = w_cmd > w0
            tau = p[_P_TAU_UP] if rising else p[_P_TAU_DOWN]
            decay_half = decay_up if rising else decay_down
            if not tau > 0.0:
                st[e, _S_ROTORS0 + i] = w_cmd
            w[_W_HALF, i] = w_cmd + (w0 - w_cmd) * decay_half
            w[_W_END, i] = w_cmd + (w0 - w_cmd) * decay_half * decay_half
        # RK4 over the rigid body (the first _NB columns), the rotor speeds of each stage taken
        # from the exact lag
        _derivative(st, e, p, inv_mass, inv_ixx, inv_iyy, inv_izz, w, _W_K1)
        for j in range(_NB):
            w[_W_TMP, j] = st[e, j] + 0.5 * dt * w[_W_K1, j]
        for i in range(4):
            w[_W_TMP, _S_ROTORS0 + i] = w[_W_HALF, i]
        _derivative(w, _W_TMP, p, inv_mass, inv_ixx, inv_iyy, inv_izz, w, _W_K2)
        for j in range(_NB):
            w[_W_TMP, j] = st[e, j] + 0.5 * dt * w[_W_K2, j]
        for i in range(4):
            w[_W_TMP, _S_ROTORS0 + i] = w[_W_HALF, i]
        _derivative(w, _W_TMP, p, inv_mass, inv_ixx, inv_iyy, inv_izz, w, _W_K3)
        for j in range(_NB):
            w[_W_TMP, j] = st[e, j] + dt * w[_W_K3, j]
        for i in range(4):
            w[_W_TMP, _S_ROTORS0 + i] = w[_W_END, i]
        _derivative(w, _W_TMP, p, inv_mass, inv_ixx, inv_iyy, inv_izz, w, _W_K4)
        for j in range(_NB):
            st[e, j] += dt / 6.0 * (w[_W_K1, j] + 2 * w[_W_K2, j] + 2 * w[_W_K3, j] + w[_W_K4, j])
        for i in range(4):
            st[e, _S_ROTORS0 + i] = w[_W_END, i]
        norm = math.sqrt(st[e, 6] * st[e, 6] + st[e, 7] * st[e, 7] + st[e, 8] * st[e, 8] + st[e, 9] * st[e, 9])
        inv_norm = 1.0 / norm
        for j in range(_S_QUAT0, _S_QUAT0 + 4):
            st[e, j] *= inv_norm
        _ground_contact(st, e, p)


@numba.njit(cache=True)
def new_work():
    """The work array of advance_row (rows _W_*: RK4 stages, stage state, rotor and rate
    controller vectors), one per thread."""
    return np.empty((_W_ROWS, _NC))


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _simulate(state, command, level, p, dt, n_steps):
    """Advance every row of `state` in place; releases the GIL so threads can share a batch."""
    w = new_work()
    decay_up, decay_down = lag_decays(p, dt)
    for e in range(state.shape[0]):
        advance_row(state, e, command, e, level, p, dt, n_steps, decay_up, decay_down, w)


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _simulate_rows(state, command, param_rows, level, dt, n_steps):
    """_simulate with each row's own parameters param_rows[e] (per-episode vehicles and air)."""
    w = new_work()
    pe = np.empty(param_rows.shape[1])
    for e in range(state.shape[0]):
        for c in range(pe.size):
            pe[c] = param_rows[e, c]
        decay_up, decay_down = lag_decays(pe, dt)
        advance_row(state, e, command, e, level, pe, dt, n_steps, decay_up, decay_down, w)


_POOL: ThreadPoolExecutor | None = None
_CPU_COUNT = os.cpu_count() or 1


def thread_count() -> int:
    """Threads a batch may use: NUMBA_NUM_THREADS if set (the sweep's workers set 1, so two
    workers never run more than two threads), else the machine's cores (at most 8)."""
    env = os.environ.get("NUMBA_NUM_THREADS", "").strip()
    if env.isdigit() and int(env) >= 1:
        return int(env)
    return min(_CPU_COUNT, 8)


def run_in_blocks(kernel, n: int, min_rows: int, row_arrays: tuple, shared: tuple, blocks_per_thread: int = 1) -> list:
    """kernel(*[a[lo:hi] for a in row_arrays], *shared) over contiguous blocks of the n rows, on
    the threads when n >= min_rows (the kernel must release the GIL), else one call; returns the
    kernel's results, block by block. blocks_per_thread > 1 cuts more blocks than threads, which
    the threads take as they come free: rows of uneven cost (episodes that end early) then load
    the threads evenly."""
    global _POOL
    if n < min_rows:
        return [kernel(*row_arrays, *shared)]
    n_threads = min(thread_count(), n)
    if n_threads <= 1:
        return [kernel(*row_arrays, *shared)]
    if _POOL is None or _POOL._max_workers < n_threads:
        _POOL = ThreadPoolExecutor(n_threads, thread_name_prefix="arsquad-sim")
    n_blocks = min(n, n_threads * max(1, int(blocks_per_thread)))
    bounds = [n * i // n_blocks for i in range(n_blocks + 1)]
    futures = [
        _POOL.submit(kernel, *[a[lo:hi] for a in row_arrays], *shared)
        for lo, hi in zip(bounds[:-1], bounds[1:])
    ]
    return [f.result() for f in futures]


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
    param_rows: np.ndarray | None = None,
) -> np.ndarray:
    """Advance a batch of states (N, S.SIZE) by n_steps physics steps of dt_s (default: the
    vehicle's physics rate), each command row (N, 4) held for all of them. param_rows (N, P.SIZE),
    if given, gives each row its own parameters (params.kernel_array with, e.g., another mass or
    a wind in P.WIND); else every row flies params. Returns a new array; the inputs are not
    modified."""
    state = np.asarray(state, dtype=np.float64)
    command = np.ascontiguousarray(command, dtype=np.float64)
    if state.ndim != 2 or state.shape[1] != S.SIZE:
        raise ValueError(f"state must have shape (N, {S.SIZE}), got {state.shape}")
    if command.shape != (state.shape[0], 4):
        raise ValueError(f"command must have shape ({state.shape[0]}, 4), got {command.shape}")
    dt = params.physics_dt_s if dt_s is None else float(dt_s)
    out = np.array(state, dtype=np.float64, order="C", copy=True)
    if param_rows is not None:
        rows = np.ascontiguousarray(param_rows, dtype=np.float64)
        if rows.shape != (state.shape[0], P.SIZE):
            raise ValueError(f"param_rows must have shape ({state.shape[0]}, {P.SIZE}), got {rows.shape}")
        run_in_blocks(_simulate_rows, out.shape[0], _PARALLEL_MIN_BATCH, (out, command, rows),
                      (control_level_id(control), dt, int(n_steps)))  # fmt: skip
        return out
    run_in_blocks(_simulate, out.shape[0], _PARALLEL_MIN_BATCH, (out, command),
                  (control_level_id(control), params.kernel_array, dt, int(n_steps)))  # fmt: skip
    return out


class InPlaceStepper:
    """`step` for one small batch stepped thousands of times a second (the SITL servers: one
    vehicle, a physics step per lockstep frame): the same kernel, advancing `state` in place with
    the commands written into `command`, without step's checks, conversions and copies (about
    15 us of Python per call there). state (N, S.SIZE) and the (N, 4) command it makes are float64
    and C-contiguous."""

    def __init__(self, state: np.ndarray, params: VehicleParams, control: str | int) -> None:
        if state.dtype != np.float64 or state.ndim != 2 or state.shape[1] != S.SIZE or not state.flags.c_contiguous:
            raise ValueError(f"state must be a C-contiguous float64 (N, {S.SIZE}) array")
        self.state = state
        self.command = np.zeros((state.shape[0], 4))
        self._level = control_level_id(control)
        self._params = params.kernel_array

    def advance(self, dt_s: float, n_steps: int = 1) -> None:
        """n_steps physics steps of dt_s with `command` held (equal to step's result bit for bit)."""
        _simulate(self.state, self.command, self._level, self._params, dt_s, n_steps)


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
