"""The task definitions, compiled: observation, termination, reward, success per environment row.

These row functions are the tasks' only implementation. tasks.core calls them over a batch (the
envs, the MAVLink pilot's per-step reward), tasks.episode's control step calls them after the
physics, and the ARS fused rollout (ars.fused) calls them inside its one compiled loop, so a
reward means the same everywhere.

A task travels as a float64 array (layout T, from `task_array`), the memory of an episode as a
float64 row (layout M; counts are exact in float64).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from arsquad.sim import dynamics
from arsquad.sim.borrow import borrow, hold
from arsquad.sim.control import command_from_action_row
from arsquad.sim.layout import P, S
from arsquad.tasks.config import TaskConfig

_S_POS0, _S_VEL0, _S_QUAT0, _S_RATES0, _S_CRASHED = S.POS0, S.VEL0, S.QUAT0, S.RATES0, S.CRASHED


class T:
    """Indices into task_array(task)."""

    IS_TAKEOFF = 0
    TARGET0 = 1  # (3) target position, ENU m
    BOUNDS_MIN0 = 4  # (3)
    BOUNDS_MAX0 = 7  # (3)
    MAX_STEPS = 10
    HALF_STEPS = 11  # max_steps // 2: the second half starts after it
    PENALIZE = 12  # 1.0: an early end costs min(worst, 0) per remaining step
    WORST = 13  # min(worst step reward inside the bounds, 0)
    HOVER_WEIGHT = 14  # hover reward = offset - weight * sum|p - target|
    HOVER_OFFSET = 15
    CLOSING = 16  # takeoff reward terms (TakeoffReward)
    OPENING = 17
    DEADBAND = 18
    CROSSING = 19
    DISTANCE_WEIGHT = 20
    HOLD_BONUS = 21
    HOLD_RADIUS = 22
    WINDOW_START = 23  # max_steps - takeoff window steps: the final window starts after it
    HOVER_RMS = 24  # success thresholds, m
    FINAL_ERROR = 25
    WINDOW_ERROR = 26
    OBS_STD0 = 27  # (4) observation noise std: position m, velocity m/s, attitude rad, rates rad/s
    OBS_NOISE = 31  # 1.0: observations are noisy (draws from the episode's generator)
    GUST_PHI = 32  # the gust's decay per control step, exp(-control period / gust_tau_s)
    GUST_KICK = 33  # its innovation std per control step, gust_std sqrt(1 - phi^2), m/s
    GUST_STD = 34  # its stationary std, m/s (0: no gusts, no draws)
    ACTION_LOSS = 35  # probability a step's command is lost (the last one received holds)
    OBS_LOSS = 36  # probability a step's observation is lost (the previous one received holds)
    SIZE = 37


class W:
    """Columns of an episode's world row (what tasks.episode.Episodes.world holds): drawn at the
    reset (tasks.core.world_from_noise), the gust then evolving step by step."""

    WIND_MEAN0 = 0  # (3) the constant wind, ENU m/s
    GUST0 = 3  # (3) the gust on top of it, ENU m/s
    OBS_DELAY = 6  # observation delay, control periods
    SIZE = 7


class M:
    """Columns of an episode's memory row (what tasks.core.Memory holds)."""

    STEP = 0  # control steps taken
    PREV_HEIGHT_ERROR = 1  # |target z - z| after the previous step (takeoff)
    CROSSED = 2  # 1.0 once the target height was reached (takeoff)
    SQ_ERROR_SUM = 3  # sum of squared position errors over the second half (hover)
    SQ_ERROR_COUNT = 4
    WINDOW_MAX = 5  # max |target z - z| over the final window (takeoff)
    SIZE = 6


def task_array(task: TaskConfig) -> np.ndarray:
    """The task as the compiled functions read it (layout T)."""
    a = np.zeros(T.SIZE)
    tor = task.takeoff
    takeoff = task.name == "takeoff"
    a[T.IS_TAKEOFF] = float(takeoff)
    a[T.TARGET0 : T.TARGET0 + 3] = task.target_position_enu_m
    a[T.BOUNDS_MIN0 : T.BOUNDS_MIN0 + 3] = task.bounds_min_enu_m
    a[T.BOUNDS_MAX0 : T.BOUNDS_MAX0 + 3] = task.bounds_max_enu_m
    a[T.MAX_STEPS] = task.max_steps
    a[T.HALF_STEPS] = task.max_steps // 2
    a[T.PENALIZE] = float(task.penalize_early_end)
    # eq. (2): R = R - sum|(x, y, z) - (tx, ty, tz)|; Udacity: 1 - 0.3 sum|...|
    weight, offset = (1.0, 0.0) if task.reward == "l1" else (0.3, 1.0)
    a[T.HOVER_WEIGHT], a[T.HOVER_OFFSET] = weight, offset
    if takeoff:
        worst = -tor.opening_penalty - tor.distance_weight * task.max_distance_l1_m
    else:
        worst = offset - weight * task.max_distance_l1_m
    a[T.WORST] = min(worst, 0.0)
    a[T.CLOSING], a[T.OPENING], a[T.DEADBAND] = tor.closing_reward, tor.opening_penalty, tor.deadband_m
    a[T.CROSSING], a[T.DISTANCE_WEIGHT] = tor.crossing_bonus, tor.distance_weight
    a[T.HOLD_BONUS], a[T.HOLD_RADIUS] = tor.hold_bonus, tor.hold_radius_m
    a[T.WINDOW_START] = task.max_steps - task.takeoff_window_steps
    a[T.HOVER_RMS] = task.hover_rms_error_m
    a[T.FINAL_ERROR], a[T.WINDOW_ERROR] = task.takeoff_final_error_m, task.takeoff_window_error_m
    n = task.observation_noise
    a[T.OBS_STD0 : T.OBS_STD0 + 4] = n.position_m, n.velocity_m_s, n.attitude_rad, n.body_rates_rad_s
    a[T.OBS_NOISE] = float(n.any)
    dr = task.domain_randomization
    phi = math.exp(-task.control_dt_s / dr.gust_tau_s)
    a[T.GUST_PHI], a[T.GUST_KICK], a[T.GUST_STD] = phi, dr.gust_std_m_s * math.sqrt(1.0 - phi * phi), dr.gust_std_m_s
    a[T.ACTION_LOSS], a[T.OBS_LOSS] = task.action_loss, task.observation_loss
    return a


# layout indices as module constants: the compiled functions read them as literals
_T_BOUNDS_MAX0 = T.BOUNDS_MAX0
_T_BOUNDS_MIN0 = T.BOUNDS_MIN0
_T_CLOSING = T.CLOSING
_T_CROSSING = T.CROSSING
_T_DEADBAND = T.DEADBAND
_T_DISTANCE_WEIGHT = T.DISTANCE_WEIGHT
_T_FINAL_ERROR = T.FINAL_ERROR
_T_HALF_STEPS = T.HALF_STEPS
_T_HOLD_BONUS = T.HOLD_BONUS
_T_HOLD_RADIUS = T.HOLD_RADIUS
_T_HOVER_OFFSET = T.HOVER_OFFSET
_T_HOVER_RMS = T.HOVER_RMS
_T_HOVER_WEIGHT = T.HOVER_WEIGHT
_T_IS_TAKEOFF = T.IS_TAKEOFF
_T_MAX_STEPS = T.MAX_STEPS
_T_OPENING = T.OPENING
_T_PENALIZE = T.PENALIZE
_T_TARGET0 = T.TARGET0
_T_WINDOW_ERROR = T.WINDOW_ERROR
_T_WINDOW_START = T.WINDOW_START
_T_WORST = T.WORST
_T_OBS_STD0 = T.OBS_STD0
_T_OBS_NOISE = T.OBS_NOISE
_T_GUST_PHI = T.GUST_PHI
_T_GUST_KICK = T.GUST_KICK
_T_GUST_STD = T.GUST_STD
_T_ACTION_LOSS, _T_OBS_LOSS = T.ACTION_LOSS, T.OBS_LOSS
_W_WIND_MEAN0, _W_GUST0, _W_OBS_DELAY = W.WIND_MEAN0, W.GUST0, W.OBS_DELAY
_LANES = dynamics.LANES
_M_CROSSED = M.CROSSED
_M_PREV_HEIGHT_ERROR = M.PREV_HEIGHT_ERROR
_M_SQ_ERROR_COUNT = M.SQ_ERROR_COUNT
_M_SQ_ERROR_SUM = M.SQ_ERROR_SUM
_M_STEP = M.STEP
_M_WINDOW_MAX = M.WINDOW_MAX


# ---- the task, per row -------------------------------------------------------------------------
# Rows are addressed as (2-D array, row index), never sliced into views: the fused loops call these
# per control step, where a view's reference counting would cost more than the task itself.
@numba.njit(cache=True, error_model="numpy", inline="always")
def observe_row(ta, st, e, obs, o):
    """obs[o] (13,) = position error, velocity, quaternion with w >= 0, body rates (tasks.core.O)
    of the state row st[e]."""
    for i in range(3):
        obs[o, i] = st[e, _S_POS0 + i] - ta[_T_TARGET0 + i]
        obs[o, 3 + i] = st[e, _S_VEL0 + i]
        obs[o, 10 + i] = st[e, _S_RATES0 + i]
    flip = st[e, _S_QUAT0] < 0  # q and -q are one rotation
    for i in range(4):
        obs[o, 6 + i] = -st[e, _S_QUAT0 + i] if flip else st[e, _S_QUAT0 + i]


@numba.njit(cache=True, error_model="numpy", inline="always")
def terminate_row(ta, st, e):
    """(crashed, out_of_bounds) of st[e]: either ends the episode as a failure (the floor counts)."""
    out = False
    for i in range(3):
        p = st[e, _S_POS0 + i]
        if p <= ta[_T_BOUNDS_MIN0 + i] or p > ta[_T_BOUNDS_MAX0 + i]:
            out = True
    return st[e, _S_CRASHED] > 0.5, out


@numba.njit(cache=True, error_model="numpy", inline="always")
def reward_row(ta, st, e, mem, failed):
    """The reward of the control step that ended in state row st[e]; updates the memory row
    mem[e] (layout M)."""
    e0 = st[e, _S_POS0] - ta[_T_TARGET0]
    e1 = st[e, _S_POS0 + 1] - ta[_T_TARGET0 + 1]
    e2 = st[e, _S_POS0 + 2] - ta[_T_TARGET0 + 2]
    dist = abs(e0) + abs(e1) + abs(e2)
    height_error = abs(e2)
    step = mem[e, _M_STEP] + 1.0
    if ta[_T_IS_TAKEOFF] < 0.5:
        reward = ta[_T_HOVER_OFFSET] - ta[_T_HOVER_WEIGHT] * dist
    else:
        # the paper's TOR: closing/opening per step outside the deadband, one crossing bonus
        change = height_error - mem[e, _M_PREV_HEIGHT_ERROR]
        reward = ta[_T_CLOSING] if change < -ta[_T_DEADBAND] else 0.0
        reward = reward - (ta[_T_OPENING] if change > ta[_T_DEADBAND] else 0.0)
        first_cross = e2 >= 0.0 and mem[e, _M_CROSSED] < 0.5
        reward = reward + (ta[_T_CROSSING] if first_cross else 0.0) - ta[_T_DISTANCE_WEIGHT] * dist
        reward = reward + (ta[_T_HOLD_BONUS] if height_error <= ta[_T_HOLD_RADIUS] else 0.0)
        if first_cross:
            mem[e, _M_CROSSED] = 1.0
        # the final window is takeoff's criterion only
        if step > ta[_T_WINDOW_START]:
            mem[e, _M_WINDOW_MAX] = max(mem[e, _M_WINDOW_MAX], height_error)
        else:
            mem[e, _M_WINDOW_MAX] = 0.0
    if failed and ta[_T_PENALIZE] > 0.5:
        # every remaining step costs the worst reward a step inside the bounds can earn
        reward = reward + (ta[_T_MAX_STEPS] - step) * ta[_T_WORST]
    if step > ta[_T_HALF_STEPS]:  # success bookkeeping: the second half's squared errors
        mem[e, _M_SQ_ERROR_SUM] = mem[e, _M_SQ_ERROR_SUM] + (e0 * e0 + e1 * e1 + e2 * e2)
        mem[e, _M_SQ_ERROR_COUNT] += 1.0
    mem[e, _M_STEP] = step
    mem[e, _M_PREV_HEIGHT_ERROR] = height_error
    return reward


@numba.njit(cache=True, error_model="numpy", inline="always")
def success_row(ta, st, e, mem, failed):
    """Meaningful on an episode's last step. hover: full length, no failure, RMS position error
    over the second half <= hover_rms_error_m; takeoff: full length, no failure, final height
    error and the final window's largest height error within their thresholds."""
    if failed or mem[e, _M_STEP] < ta[_T_MAX_STEPS]:
        return False
    if ta[_T_IS_TAKEOFF] < 0.5:
        return math.sqrt(mem[e, _M_SQ_ERROR_SUM] / mem[e, _M_SQ_ERROR_COUNT]) <= ta[_T_HOVER_RMS]
    final_error = abs(ta[_T_TARGET0 + 2] - st[e, _S_POS0 + 2])
    return final_error <= ta[_T_FINAL_ERROR] and mem[e, _M_WINDOW_MAX] <= ta[_T_WINDOW_ERROR]


# ---- the episode's world: its generator, the wind, what the policy senses ----------------------
# splitmix64 (Steele, Lea & Flood 2014): one uint64 state per episode, so every path that steps an
# episode (fused rollout, step by step, vector env) draws the same numbers in the same order
_SM_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_SM_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_SM_MIX2 = np.uint64(0x94D049BB133111EB)
_SM_S30, _SM_S27, _SM_S31, _SM_S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)


@numba.njit(cache=True, error_model="numpy", inline="always")
def uniform_row(rng, e):
    """A uniform draw in (0, 1) from episode e's generator rng[e] (uint64, advanced)."""
    x = rng[e] + _SM_GOLDEN
    rng[e] = x
    z = (x ^ (x >> _SM_S30)) * _SM_MIX1
    z = (z ^ (z >> _SM_S27)) * _SM_MIX2
    z = z ^ (z >> _SM_S31)
    return (float(z >> _SM_S11) + 0.5) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True, error_model="numpy", inline="always")
def normal_row(rng, e):
    """A standard normal draw (Box-Muller, two uniforms) from episode e's generator."""
    u1 = uniform_row(rng, e)
    u2 = uniform_row(rng, e)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@numba.njit(cache=True, error_model="numpy", inline="always")
def wind_row(ta, world, e, rng):
    """Before a control step's physics: the gust's Ornstein-Uhlenbeck step (none without gusts),
    then the air velocity (constant wind + gust, ENU m/s, held over the control period) the
    vehicle flies in, returned for its P.WIND (dynamics.set_wind_lane)."""
    if ta[_T_GUST_STD] > 0.0:
        phi, kick = ta[_T_GUST_PHI], ta[_T_GUST_KICK]
        for a in range(3):
            world[e, _W_GUST0 + a] = phi * world[e, _W_GUST0 + a] + kick * normal_row(rng, e)
    return (world[e, _W_WIND_MEAN0] + world[e, _W_GUST0], world[e, _W_WIND_MEAN0 + 1] + world[e, _W_GUST0 + 1],
            world[e, _W_WIND_MEAN0 + 2] + world[e, _W_GUST0 + 2])  # fmt: skip


@numba.njit(cache=True, error_model="numpy", inline="always")
def sense_row(ta, obs, o, hist, world, e, rng, out, oo):
    """What the policy sees: the true observation obs[o] enters episode e's history hist[e]
    (newest first; a lost one, with probability T.OBS_LOSS, enters as the previous one again),
    and out[oo] = the one of the episode's observation delay ago, plus noise."""
    for j in range(hist.shape[1] - 1, 0, -1):
        for c in range(13):
            hist[e, j, c] = hist[e, j - 1, c]
    # lost: hist[e, 0] (the shift leaves it) keeps the previous observation the sensor received
    if not (ta[_T_OBS_LOSS] > 0.0 and uniform_row(rng, e) < ta[_T_OBS_LOSS]):
        for c in range(13):
            hist[e, 0, c] = obs[o, c]
    d = int(world[e, _W_OBS_DELAY])
    for c in range(13):
        out[oo, c] = hist[e, d, c]
    if ta[_T_OBS_NOISE] < 0.5:
        return
    for c in range(3):  # position error, velocity: additive
        out[oo, c] += ta[_T_OBS_STD0] * normal_row(rng, e)
    for c in range(3, 6):
        out[oo, c] += ta[_T_OBS_STD0 + 1] * normal_row(rng, e)
    # attitude: the quaternion turned by a small body rotation d (q (x) (1, d / 2), normalised)
    s_att = 0.5 * ta[_T_OBS_STD0 + 2]
    dx, dy, dz = s_att * normal_row(rng, e), s_att * normal_row(rng, e), s_att * normal_row(rng, e)
    qw, qx, qy, qz = out[oo, 6], out[oo, 7], out[oo, 8], out[oo, 9]
    nw = qw - (qx * dx + qy * dy + qz * dz)
    nx = qx + (qw * dx + qy * dz - qz * dy)
    ny = qy + (qw * dy - qx * dz + qz * dx)
    nz = qz + (qw * dz + qx * dy - qy * dx)
    norm = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    if nw < 0.0:
        norm = -norm  # q and -q are one rotation: the observation keeps w >= 0
    out[oo, 6], out[oo, 7], out[oo, 8], out[oo, 9] = nw / norm, nx / norm, ny / norm, nz / norm
    for c in range(10, 13):
        out[oo, c] += ta[_T_OBS_STD0 + 3] * normal_row(rng, e)


@numba.njit(cache=True, error_model="numpy")
def start_sensing(ta, obs, hist, world, rng, out):
    """At an episode's start: the gust from its stationary distribution, the history filled with
    the start's observation (the sensor has held it), and the first observation the policy sees."""
    for e in range(obs.shape[0]):
        if ta[_T_GUST_STD] > 0.0:
            for a in range(3):
                world[e, _W_GUST0 + a] = ta[_T_GUST_STD] * normal_row(rng, e)
        for j in range(hist.shape[1]):
            for c in range(13):
                hist[e, j, c] = obs[e, c]
        sense_row(ta, obs, e, hist, world, e, rng, out, e)


# ---- batches of rows (tasks.core's functions) --------------------------------------------------
@numba.njit(cache=True, error_model="numpy")
def observe_batch(ta, state, obs):
    for e in range(state.shape[0]):
        observe_row(ta, state, e, obs, e)


@numba.njit(cache=True, error_model="numpy")
def terminate_batch(ta, state, crashed, out):
    for e in range(state.shape[0]):
        crashed[e], out[e] = terminate_row(ta, state, e)


@numba.njit(cache=True, error_model="numpy")
def reward_batch(ta, state, mem, failed, reward):
    for e in range(state.shape[0]):
        reward[e] = reward_row(ta, state, e, mem, failed[e])


@numba.njit(cache=True, error_model="numpy")
def success_batch(ta, state, mem, failed, success):
    for e in range(state.shape[0]):
        success[e] = success_row(ta, state, e, mem, failed[e])


# ---- one control step: physics through the action delay, then the task --------------------------
# flags columns of task_step_row's output
F_CRASHED, F_OUT, F_TRUNCATED, F_SUCCESS, F_SIZE = 0, 1, 2, 3, 4


@numba.njit(cache=True)
def new_queue(past):
    """A work array for one row's commands: this step's and the Q past ones (past (N, Q, 4))."""
    return np.empty((past.shape[1] + 1, 4))


@numba.njit(cache=True)
def new_lanes(past):
    """dynamics.advance_lanes' Lanes with room for each lane's command queue: this step's command
    and the Q past ones (past (N, Q, 4)); one per thread."""
    return dynamics.new_lanes(past.shape[1] + 1)


@numba.njit(cache=True, error_model="numpy", inline="always")
def board_lane(L, l, e, queue, past, delay):
    """Row e's command queue into lane l for its control step's physics: its action delay
    (physics steps) and the commands the delay may reach, this step's queue[0] then past[e] (the
    commands of steps t - 1, t - 2, ...); past[e] is then shifted by one, this step's command
    first. (The lane's state and parameters: dynamics.load_state_lane, load_params_lane.)"""
    L.delay[l] = delay
    n_past = past.shape[1]
    for c in range(4):
        L.queue[c * _LANES + l] = queue[0, c]
    for i in range(n_past):
        for c in range(4):
            L.queue[(4 * (1 + i) + c) * _LANES + l] = past[e, i, c]
    for i in range(n_past - 1, 0, -1):
        for c in range(4):
            past[e, i, c] = past[e, i - 1, c]
    if n_past > 0:
        for c in range(4):
            past[e, 0, c] = queue[0, c]


@numba.njit(cache=True, error_model="numpy", inline="always")
def fly_lanes(L, n, n_past, level, dt, k):
    """One control period (k physics steps) for lanes 0 .. n - 1 (board_lane), through each lane's
    action delay: with delay = q k + r physics steps, the command of step t - q - 1 for the first
    r physics steps, that of t - q for the rest (n_past = 0: no delay, this step's command)."""
    for s in range(k):
        for l in range(n):
            j = 0
            if n_past > 0:
                d = int(L.delay[l])
                q = d // k
                j = q + 1 if s < d - q * k else q
            for c in range(4):
                L.cmd[c * _LANES + l] = L.queue[(4 * j + c) * _LANES + l]
        dynamics.advance_lanes(L, n, level, dt, 1)


@numba.njit(cache=True, error_model="numpy", inline="always")
def lose_action_row(ta, e, rng, queue, past):
    """A lossy link (T.ACTION_LOSS > 0; past has room for one command, EpisodeSpec's
    command_queue_size): with that probability this step's command queue[0] is lost and the
    vehicle keeps the last one it received, past[e, 0]. Called before board_lane."""
    if ta[_T_ACTION_LOSS] > 0.0 and past.shape[1] > 0 and uniform_row(rng, e) < ta[_T_ACTION_LOSS]:
        for c in range(4):
            queue[0, c] = past[e, 0, c]


@numba.njit(cache=True, error_model="numpy", inline="always")
def task_step_row(ta, st, e, mem, obs, o, flags):
    """After the physics of a control step: termination, reward, memory, truncation, success,
    the next observation into obs[o]. Returns the reward; flags (F_SIZE,) as 0.0/1.0."""
    crashed, out = terminate_row(ta, st, e)
    failed = crashed or out
    reward = reward_row(ta, st, e, mem, failed)
    truncated = (not failed) and mem[e, _M_STEP] >= ta[_T_MAX_STEPS]
    flags[F_CRASHED] = 1.0 if crashed else 0.0
    flags[F_OUT] = 1.0 if out else 0.0
    flags[F_TRUNCATED] = 1.0 if truncated else 0.0
    flags[F_SUCCESS] = 1.0 if (truncated and success_row(ta, st, e, mem, failed)) else 0.0
    observe_row(ta, st, e, obs, o)
    return reward


@numba.njit(cache=True, error_model="numpy", inline="always")
def board_step(ta, L, l, e, queue, past, delay, world, rng):
    """Row e's inputs to its control step's physics in lane l, which holds its state and
    parameters already (its command in queue[0]): the wind (wind_row), the link's loss
    (lose_action_row) and the command queue (board_lane)."""
    dynamics.set_wind_lane(L, l, wind_row(ta, world, e, rng))
    lose_action_row(ta, e, rng, queue, past)
    board_lane(L, l, e, queue, past, delay)


@numba.njit(cache=True, error_model="numpy", inline="always")
def board_row(ta, L, l, state, e, queue, past, delay, params, world, rng, dt):
    """Row e's control step up to its physics, into lane l (its command already in queue[0]):
    its vehicle parameters and state, then board_step."""
    dynamics.load_params_lane(L, l, params, e, dt)
    dynamics.load_state_lane(L, l, state, e)
    board_step(ta, L, l, e, queue, past, delay, world, rng)


@numba.njit(cache=True, error_model="numpy", inline="always")
def land_row(ta, L, l, state, e, mem, obs, o, hist, world, rng, seen, so, flags):
    """Row e's control step after the physics of lane l: its state back, the task (task_step_row,
    the true observation into obs[o]) and what the policy sees next (sense_row, into seen[so]).
    Returns the reward; flags as task_step_row's."""
    dynamics.store_state_lane(L, l, state, e)
    reward = task_step_row(ta, state, e, mem, obs, o, flags)
    sense_row(ta, obs, o, hist, world, e, rng, seen, so)
    return reward


@numba.njit(cache=True, error_model="numpy", nogil=True)
def control_step(state, past, delay, mem, params, world, rng, hist, action, obs, sensed, reward, flags, level, dt, k, ta):
    """One control step of N episodes in place: normalised actions (N, 4) -> commands -> the
    wind -> physics (with the action delay; each episode's own vehicle parameters params[e];
    dynamics.LANES episodes side by side) -> task -> the true observation obs[e] and the one the
    policy sees, sensed[e]. Returns False if an action was not finite (nothing of that row is
    changed)."""
    # every array borrowed (sim.borrow): no reference counting in the loops
    state, past, delay, mem, params, world, rng, hist, action, obs, sensed, reward, flags, ta = borrow(
        (state, past, delay, mem, params, world, rng, hist, action, obs, sensed, reward, flags, ta))
    lanes = new_lanes(past)
    work = (new_queue(past), np.zeros(F_SIZE))
    rows_owner = np.empty(_LANES, dtype=np.int64)
    lw = borrow(lanes)  # the owners (lanes, work, rows_owner) are held to the end
    queue, fl = borrow(work)
    rows = borrow(rows_owner)
    ok = True
    e = 0
    while e < state.shape[0]:
        n = 0
        while n < _LANES and e < state.shape[0]:
            if command_from_action_row(action, e, level, params, e, queue, 0):
                board_row(ta, lw, n, state, e, queue, past, delay[e], params, world, rng, dt)
                rows[n] = e
                n += 1
            else:
                ok = False
            e += 1
        fly_lanes(lw, n, past.shape[1], level, dt, k)
        for l in range(n):
            r = rows[l]
            reward[r] = land_row(ta, lw, l, state, r, mem, obs, r, hist, world, rng, sensed, r, fl)
            for c in range(F_SIZE):
                flags[r, c] = fl[c]
    hold((lanes, work, rows_owner))
    return ok
