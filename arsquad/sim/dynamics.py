"""The quadrotor dynamics, written once: a pure function (state, command, params, dt) -> state.

Batched over a leading environment axis. Every user (the gymnasium envs, ARS rollouts, the
MAVLink vehicle) calls `step` or its compiled form `advance_lanes`, which runs dynamics.LANES
environments side by side (structure of arrays, so the compiler vectorises across them: AVX2
here), each physics step:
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
from collections import namedtuple
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from arsquad.sim import kernel_cache
from arsquad.sim.borrow import borrow, hold
from arsquad.sim.layout import CONTROL_LEVELS, CTBR, P, S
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
_S_POS0 = S.POS0
_S_PREV_RATES0 = S.PREV_RATES0
_S_QUAT0 = S.QUAT0
_S_RATES0 = S.RATES0
_S_RATE_INT0 = S.RATE_INT0
_S_ROTORS0 = S.ROTORS0
_S_VEL0 = S.VEL0
_NC = S.N_CONTINUOUS
_NB = S.ROTORS0  # the rigid body: position, velocity, quaternion, body rates (what RK4 advances)
_PARALLEL_MIN_BATCH = 512  # below this, handing one control step to threads costs more than it saves
_P_SIZE = P.SIZE

# ---- lanes: LANES environments side by side, so that the compiler vectorises across them -------
# The kernel works on Lanes (new_lanes): float64 arrays in structure-of-arrays form, LANES columns
# per row, element row * LANES + l being row `row` of lane l. Separate arrays, not one: the
# compiler vectorises a loop over lanes that reads and writes several of them, and did not when
# all were rows of one array (its dependence analysis gives up).
LANES = 8
_LN = LANES
Lanes = namedtuple("Lanes", [
    "st",  # (S.SIZE) the state
    "cmd",  # (4) the command held over this physics step
    "p",  # (P.SIZE) the vehicle parameters (kernel_array layout, the wind included)
    "decay",  # (2) the motor lag's decays over half a physics step, rise and fall (lag_decays)
    "inv_mass",  # (1) 1 / mass (load_params_lane)
    "k1", "k2", "k3", "k4", "tmp",  # (_NC) RK4 stage derivatives and stage state
    "wcmd", "half", "end",  # (4) rotor speed commands, lagged speeds at dt/2 and dt
    "alpha", "torque", "yaw",  # (3, 4, 4) the rate controller's angular accelerations and rotor shares
    "delay",  # (1) the action delay, physics steps (tasks.kernels.fly_lanes)
    "queue",  # (4 per command) the commands the delay reaches, this step's first (tasks.kernels.board_lane)
])  # fmt: skip


@numba.njit(cache=True, error_model="numpy", inline="always")
def _derivative_lanes(L, xs, ds, n, advance):
    """Time derivative ds (the rigid body's _NB rows) of lanes 0 .. n - 1 of L in the continuous
    state xs (L.st, or the stage state L.tmp). Rotor speeds are inputs here: the motor lag is
    integrated exactly by the caller, so they have no derivative. advance: some lane flies the
    advance-ratio propeller (each lane still follows its own parameter)."""
    for l in range(n):
        qw = xs[_S_QUAT0 * _LN + l]
        qx = xs[(_S_QUAT0 + 1) * _LN + l]
        qy = xs[(_S_QUAT0 + 2) * _LN + l]
        qz = xs[(_S_QUAT0 + 3) * _LN + l]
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
        vx = xs[_S_VEL0 * _LN + l]
        vy = xs[(_S_VEL0 + 1) * _LN + l]
        vz = xs[(_S_VEL0 + 2) * _LN + l]
        # airspeed (velocity relative to the wind, ENU) in the body frame: R^T (v - wind); drag and
        # the propeller's inflow see the air, not the ground
        ax = vx - L.p[_P_WIND0 * _LN + l]
        ay = vy - L.p[(_P_WIND0 + 1) * _LN + l]
        az = vz - L.p[(_P_WIND0 + 2) * _LN + l]
        vbx = r00 * ax + r10 * ay + r20 * az
        vby = r01 * ax + r11 * ay + r21 * az
        vbz = r02 * ax + r12 * ay + r22 * az
        wx = xs[_S_RATES0 * _LN + l]
        wy = xs[(_S_RATES0 + 1) * _LN + l]
        wz = xs[(_S_RATES0 + 2) * _LN + l]
        # the true rotors (the mixer assumes K_THRUST)
        k_thrust = L.p[_P_K_THRUST * _LN + l] * L.p[_P_THRUST_SCALE * _LN + l]
        k_yaw = L.p[_P_K_YAW * _LN + l]
        thrust = 0.0
        tau_x = 0.0
        tau_y = 0.0
        tau_z = 0.0
        for i in range(4):
            w_r = xs[(_S_ROTORS0 + i) * _LN + l]
            if w_r < 0.0:
                w_r = 0.0
            rx = L.p[(_P_ROTOR_X0 + i) * _LN + l]
            ry = L.p[(_P_ROTOR_Y0 + i) * _LN + l]
            t_i = k_thrust * w_r * w_r
            if advance:
                # Udacity propeller: C_T falls with the advance ratio J = V / (n D), V the axial
                # inflow through this rotor (body z velocity plus the rotation's share at the hub);
                # without inflow J = 0 and C_T is the static c0 (the ratio is computed and dropped)
                c0 = L.p[_P_CT_POLY0 * _LN + l]
                c1 = L.p[(_P_CT_POLY0 + 1) * _LN + l]
                c2 = L.p[(_P_CT_POLY0 + 2) * _LN + l]
                inflow = vbz + (wx * ry - wy * rx)
                n_rev_s = w_r / (2 * math.pi)
                j = inflow / (n_rev_s * L.p[_P_PROP_D * _LN + l])
                ct = max(c0 + c1 * j + c2 * j * j, 0.0)
                scaled = t_i * (ct / c0)
                on = L.p[_P_ADVANCE_RATIO_MODEL * _LN + l] > 0.5 and inflow > 0.0 and n_rev_s > 1e-9
                t_i = scaled if on else t_i
            thrust += t_i
            tau_x += ry * t_i
            tau_y -= rx * t_i
            tau_z -= L.p[(_P_ROTOR_SPIN0 + i) * _LN + l] * k_yaw * t_i  # a CCW rotor drags the body clockwise
        # body forces: rotor thrust along body z, quadratic drag per body axis
        fbx = -L.p[_P_DRAG0 * _LN + l] * abs(vbx) * vbx
        fby = -L.p[(_P_DRAG0 + 1) * _LN + l] * abs(vby) * vby
        fbz = thrust - L.p[(_P_DRAG0 + 2) * _LN + l] * abs(vbz) * vbz
        inv_mass = L.inv_mass[l]
        ixx = L.p[_P_INERTIA0 * _LN + l]
        iyy = L.p[(_P_INERTIA0 + 1) * _LN + l]
        izz = L.p[(_P_INERTIA0 + 2) * _LN + l]
        ds[_S_POS0 * _LN + l] = vx
        ds[(_S_POS0 + 1) * _LN + l] = vy
        ds[(_S_POS0 + 2) * _LN + l] = vz
        ds[_S_VEL0 * _LN + l] = (r00 * fbx + r01 * fby + r02 * fbz) * inv_mass
        ds[(_S_VEL0 + 1) * _LN + l] = (r10 * fbx + r11 * fby + r12 * fbz) * inv_mass
        ds[(_S_VEL0 + 2) * _LN + l] = (r20 * fbx + r21 * fby + r22 * fbz) * inv_mass - L.p[_P_GRAVITY * _LN + l]
        # quaternion kinematics: q_dot = 0.5 q (x) (0, w_body)
        ds[_S_QUAT0 * _LN + l] = -0.5 * (qx * wx + qy * wy + qz * wz)
        ds[(_S_QUAT0 + 1) * _LN + l] = 0.5 * (qw * wx + qy * wz - qz * wy)
        ds[(_S_QUAT0 + 2) * _LN + l] = 0.5 * (qw * wy - qx * wz + qz * wx)
        ds[(_S_QUAT0 + 3) * _LN + l] = 0.5 * (qw * wz + qx * wy - qy * wx)
        # Euler's equations: J w_dot = tau - w x (J w)
        ds[_S_RATES0 * _LN + l] = (tau_x - (wy * izz * wz - wz * iyy * wy)) / ixx
        ds[(_S_RATES0 + 1) * _LN + l] = (tau_y - (wz * ixx * wx - wx * izz * wz)) / iyy
        ds[(_S_RATES0 + 2) * _LN + l] = (tau_z - (wx * iyy * wy - wy * ixx * wx)) / izz


@numba.njit(cache=True, error_model="numpy", inline="always")
def _stage_derivative(L, xs, ds, n, advance):
    """_derivative_lanes with `advance` a literal in each branch: the compiler vectorises each
    form across lanes, and neither with the flag left to run time."""
    if advance:
        _derivative_lanes(L, xs, ds, n, True)
    else:
        _derivative_lanes(L, xs, ds, n, False)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _rate_controller_lane(L, l, dt):
    """PX4-style rate PID and mixer for lane l: the (thrust, body rates) setpoint in the command
    rows -> rotor speed commands (L.wcmd). Updates the controller memory (integral, previous
    rates) in the lane's state rows."""
    for a in range(3):
        rate = L.st[(_S_RATES0 + a) * _LN + l]
        err = L.cmd[(1 + a) * _LN + l] - rate
        integ = L.st[(_S_RATE_INT0 + a) * _LN + l] + err * dt
        lim = L.p[_P_RATE_I_LIMIT * _LN + l]
        integ = min(max(integ, -lim), lim)
        L.st[(_S_RATE_INT0 + a) * _LN + l] = integ
        accel_meas = (rate - L.st[(_S_PREV_RATES0 + a) * _LN + l]) / dt  # derivative on measurement, as PX4
        L.st[(_S_PREV_RATES0 + a) * _LN + l] = rate
        L.alpha[a * _LN + l] = (L.p[(_P_RATE_P0 + a) * _LN + l] * err
                                + L.p[(_P_RATE_I0 + a) * _LN + l] * integ
                                - L.p[(_P_RATE_D0 + a) * _LN + l] * accel_meas)  # fmt: skip
    t_total = L.p[_P_T_MAX_TOTAL * _LN + l]
    collective_n = min(max(L.cmd[l], 0.0), 1.0) * t_total
    t_max = t_total / 4
    # mixer: rotor thrusts = M^-1 [collective, J alpha], desaturated in PX4's order of priority:
    # roll/pitch first (scaled down only if their spread alone exceeds the motors' range, and the
    # collective shifted to make room for them, as PX4's airmode for roll/pitch), then yaw (scaled
    # down to what the remaining headroom allows: it never moves the collective)
    for i in range(4):
        rp = 0.0
        for a in range(2):
            rp += (L.p[(_P_MIXER0 + 4 * i + 1 + a) * _LN + l] * L.p[(_P_CTRL_INERTIA0 + a) * _LN + l]
                   * L.alpha[a * _LN + l])  # fmt: skip
        L.torque[i * _LN + l] = rp
        L.yaw[i * _LN + l] = (L.p[(_P_MIXER0 + 4 * i + 3) * _LN + l]
                              * L.p[(_P_CTRL_INERTIA0 + 2) * _LN + l] * L.alpha[2 * _LN + l])  # fmt: skip
    t0, t1 = L.torque[l], L.torque[1 * _LN + l]
    t2, t3 = L.torque[2 * _LN + l], L.torque[3 * _LN + l]
    lo = min(min(t0, t1), min(t2, t3))
    hi = max(max(t0, t1), max(t2, t3))
    if hi - lo > t_max:
        scale = t_max / (hi - lo)
        for i in range(4):
            L.torque[i * _LN + l] *= scale
        lo *= scale
        hi *= scale
    base = collective_n / 4  # M^-1's first column is 1/4: VehicleParams requires centred rotors, sum(spin) = 0
    base = min(max(base, -lo), t_max - hi)
    yaw_scale = 1.0
    for i in range(4):
        torque, yaw = L.torque[i * _LN + l], L.yaw[i * _LN + l]
        room = t_max - (base + torque) if yaw > 0.0 else base + torque
        need = abs(yaw)
        if need > room:
            yaw_scale = min(yaw_scale, max(room, 0.0) / need)
    k = L.p[_P_K_THRUST * _LN + l]
    for i in range(4):
        torque = L.torque[i * _LN + l] + yaw_scale * L.yaw[i * _LN + l]
        t_i = min(max(base + torque, 0.0), t_max)
        L.wcmd[i * _LN + l] = math.sqrt(t_i / k)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _ground_contact_lane(L, l):
    """Keep lane l at or above z = 0; a hard or upside-down touchdown latches `crashed`."""
    z = L.st[(_S_POS0 + 2) * _LN + l]
    if L.st[_S_CRASHED * _LN + l] > 0.5 or z >= 0.0:
        return
    qw, qx = L.st[_S_QUAT0 * _LN + l], L.st[(_S_QUAT0 + 1) * _LN + l]
    qy, qz = L.st[(_S_QUAT0 + 2) * _LN + l], L.st[(_S_QUAT0 + 3) * _LN + l]
    body_z_up = 1 - 2 * (qx * qx + qy * qy)  # world z component of the body z axis
    if L.st[(_S_VEL0 + 2) * _LN + l] < -L.p[_P_CRASH_SPEED * _LN + l] or body_z_up < 0.0:
        L.st[_S_CRASHED * _LN + l] = 1.0
        for i in range(4):
            L.st[(_S_ROTORS0 + i) * _LN + l] = 0.0  # the motors are cut at once
    else:
        # resting on its legs: level the airframe, keep the heading
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        L.st[_S_QUAT0 * _LN + l] = math.cos(yaw / 2)
        L.st[(_S_QUAT0 + 1) * _LN + l] = 0.0
        L.st[(_S_QUAT0 + 2) * _LN + l] = 0.0
        L.st[(_S_QUAT0 + 3) * _LN + l] = math.sin(yaw / 2)
    L.st[(_S_POS0 + 2) * _LN + l] = 0.0
    for a in range(3):
        L.st[(_S_VEL0 + a) * _LN + l] = 0.0  # ground friction stops it; it lifts off again once thrust > weight
        L.st[(_S_RATES0 + a) * _LN + l] = 0.0


@numba.njit(cache=True, error_model="numpy", inline="always")
def lag_decays(tau_up, tau_down, dt):
    """exp(-dt / (2 tau)) for the rise and the fall time constants (0 for a jump): the motor
    lag's decay over half a physics step, constant for a vehicle and dt, so computed once."""
    up = math.exp(-0.5 * dt / tau_up) if tau_up > 0.0 else 0.0
    down = math.exp(-0.5 * dt / tau_down) if tau_down > 0.0 else 0.0
    return up, down


@numba.njit(cache=True, error_model="numpy")
def advance_lanes(L, n, level, dt, n_steps):
    """The physics of `step` for lanes 0 .. n - 1 of L, in place: n_steps physics steps of dt with
    each lane's command L.cmd held. The one compiled form of the physics: every caller (step,
    InPlaceStepper, the fused loops of tasks.kernels, envs.kernels and ars.fused) loads its rows
    into lanes (load_state_lane, load_params_lane, command_lane) and runs this."""
    advance = False
    for l in range(n):
        advance = advance or L.p[_P_ADVANCE_RATIO_MODEL * _LN + l] > 0.5
    for _ in range(n_steps):
        if level == CTBR:
            for l in range(n):
                if not L.st[_S_CRASHED * _LN + l] > 0.5:
                    _rate_controller_lane(L, l, dt)
        else:
            for l in range(n):
                w_max = L.p[_P_W_MAX * _LN + l]
                for i in range(4):
                    L.wcmd[i * _LN + l] = min(max(L.cmd[i * _LN + l], 0.0), 1.0) * w_max
        # first-order motor lag, exact for a command held over the step:
        # w(t) = w_cmd + (w0 - w_cmd) exp(-t / tau), tau the rise or fall constant (0: a jump)
        for l in range(n):
            crashed = L.st[_S_CRASHED * _LN + l] > 0.5
            for i in range(4):
                w0 = L.st[(_S_ROTORS0 + i) * _LN + l]
                w_cmd = L.wcmd[i * _LN + l]
                rising = w_cmd > w0
                tau = L.p[_P_TAU_UP * _LN + l] if rising else L.p[_P_TAU_DOWN * _LN + l]
                decay_half = L.decay[l] if rising else L.decay[_LN + l]
                # a crashed vehicle has its motors cut (and stays put: its state is kept below)
                L.st[(_S_ROTORS0 + i) * _LN + l] = 0.0 if crashed else (w0 if tau > 0.0 else w_cmd)
                L.half[i * _LN + l] = w_cmd + (w0 - w_cmd) * decay_half
                L.end[i * _LN + l] = w_cmd + (w0 - w_cmd) * decay_half * decay_half
        # RK4 over the rigid body (the first _NB rows), the rotor speeds of each stage taken from
        # the exact lag
        _stage_derivative(L, L.st, L.k1, n, advance)
        for l in range(n):
            for j in range(_NB):
                L.tmp[j * _LN + l] = L.st[j * _LN + l] + 0.5 * dt * L.k1[j * _LN + l]
            for i in range(4):
                L.tmp[(_S_ROTORS0 + i) * _LN + l] = L.half[i * _LN + l]
        _stage_derivative(L, L.tmp, L.k2, n, advance)
        for l in range(n):
            for j in range(_NB):
                L.tmp[j * _LN + l] = L.st[j * _LN + l] + 0.5 * dt * L.k2[j * _LN + l]
        _stage_derivative(L, L.tmp, L.k3, n, advance)
        for l in range(n):
            for j in range(_NB):
                L.tmp[j * _LN + l] = L.st[j * _LN + l] + dt * L.k3[j * _LN + l]
            for i in range(4):
                L.tmp[(_S_ROTORS0 + i) * _LN + l] = L.end[i * _LN + l]
        _stage_derivative(L, L.tmp, L.k4, n, advance)
        for l in range(n):
            crashed = L.st[_S_CRASHED * _LN + l] > 0.5
            for j in range(_NB):
                x = L.st[j * _LN + l]
                k_sum = L.k1[j * _LN + l] + 2 * L.k2[j * _LN + l] + 2 * L.k3[j * _LN + l] + L.k4[j * _LN + l]
                L.st[j * _LN + l] = x if crashed else x + dt / 6.0 * k_sum
            for i in range(4):
                w_end = L.end[i * _LN + l]
                L.st[(_S_ROTORS0 + i) * _LN + l] = 0.0 if crashed else w_end
            q0 = L.st[_S_QUAT0 * _LN + l]
            q1 = L.st[(_S_QUAT0 + 1) * _LN + l]
            q2 = L.st[(_S_QUAT0 + 2) * _LN + l]
            q3 = L.st[(_S_QUAT0 + 3) * _LN + l]
            norm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
            L.st[_S_QUAT0 * _LN + l] = q0 if crashed else q0 / norm
            L.st[(_S_QUAT0 + 1) * _LN + l] = q1 if crashed else q1 / norm
            L.st[(_S_QUAT0 + 2) * _LN + l] = q2 if crashed else q2 / norm
            L.st[(_S_QUAT0 + 3) * _LN + l] = q3 if crashed else q3 / norm
        for l in range(n):
            if L.st[(_S_POS0 + 2) * _LN + l] < 0.0:
                _ground_contact_lane(L, l)


@numba.njit(cache=True)
def new_lanes(queue_commands):
    """The Lanes of advance_lanes, with room for queue_commands commands per lane; one per thread."""
    z = np.zeros
    return Lanes(z(_S_SIZE * _LN), z(4 * _LN), z(_P_SIZE * _LN), z(2 * _LN), z(_LN), z(_NC * _LN), z(_NC * _LN),
                 z(_NC * _LN), z(_NC * _LN), z(_NC * _LN), z(4 * _LN), z(4 * _LN), z(4 * _LN), z(3 * _LN), z(4 * _LN),
                 z(4 * _LN), z(_LN), z(4 * queue_commands * _LN))  # fmt: skip


@numba.njit(cache=True, error_model="numpy", inline="always")
def load_state_lane(L, l, st, e):
    """State row st[e] into lane l."""
    for c in range(_S_SIZE):
        L.st[c * _LN + l] = st[e, c]


@numba.njit(cache=True, error_model="numpy", inline="always")
def store_state_lane(L, l, st, e):
    """Lane l's state back into row st[e]."""
    for c in range(_S_SIZE):
        st[e, c] = L.st[c * _LN + l]


@numba.njit(cache=True, error_model="numpy", inline="always")
def load_params_lane(L, l, params, e, dt):
    """The vehicle parameter row params[e] (kernel_array layout) into lane l, with what is
    constant for it: 1 / mass (the very value each RK4 stage divided out before) and its lag
    decays for dt."""
    for c in range(_P_SIZE):
        L.p[c * _LN + l] = params[e, c]
    L.inv_mass[l] = 1.0 / params[e, _P_MASS]
    up, down = lag_decays(params[e, _P_TAU_UP], params[e, _P_TAU_DOWN], dt)
    L.decay[l] = up
    L.decay[_LN + l] = down


@numba.njit(cache=True, error_model="numpy", inline="always")
def set_wind_lane(L, l, wind):
    """The air velocity (ENU m/s, a 3-tuple) lane l flies in from now on (P.WIND)."""
    for a in range(3):
        L.p[(_P_WIND0 + a) * _LN + l] = wind[a]


@numba.njit(cache=True, error_model="numpy", inline="always")
def command_lane(L, l, cmds, c):
    """Command cmds[c] into lane l, held over the physics steps that follow."""
    for i in range(4):
        L.cmd[i * _LN + l] = cmds[c, i]


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _simulate(state, command, params, level, dt, n_steps):
    """Advance every row of `state` in place, LANES rows at a time, row e with the parameters
    params[e] (N rows), or all with params[0] (one row); releases the GIL so threads can share
    a batch."""
    state, command, params = borrow((state, command, params))  # no reference counting in the loops (sim.borrow)
    owner = new_lanes(0)
    lanes = borrow(owner)
    own = params.shape[0] > 1
    if not own:
        for l in range(_LN):
            load_params_lane(lanes, l, params, 0, dt)
    for g in range(0, state.shape[0], _LN):
        n = min(_LN, state.shape[0] - g)
        for l in range(n):
            if own:
                load_params_lane(lanes, l, params, g + l, dt)
            load_state_lane(lanes, l, state, g + l)
            command_lane(lanes, l, command, g + l)
        advance_lanes(lanes, n, level, dt, n_steps)
        for l in range(n):
            store_state_lane(lanes, l, state, g + l)
    hold(owner)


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
        run_in_blocks(_simulate, out.shape[0], _PARALLEL_MIN_BATCH, (out, command, rows),
                      (control_level_id(control), dt, int(n_steps)))  # fmt: skip
        return out
    run_in_blocks(_simulate, out.shape[0], _PARALLEL_MIN_BATCH, (out, command),
                  (params.kernel_array[None], control_level_id(control), dt, int(n_steps)))  # fmt: skip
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
        self._params = params.kernel_array[None]

    def advance(self, dt_s: float, n_steps: int = 1) -> None:
        """n_steps physics steps of dt_s with `command` held (equal to step's result bit for bit)."""
        _simulate(self.state, self.command, self._params, self._level, dt_s, n_steps)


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
