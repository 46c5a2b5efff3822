"""The vector env's step, compiled: one call per `QuadVectorEnv.step` for the whole batch.

Per environment: NEXT_STEP autoreset (an env that ended on the previous step takes its next
prepared start instead of stepping), or action -> command -> physics through the action delay
-> the task's termination, reward, memory and success (tasks.kernels, the same row functions the
fused ARS rollouts and tasks.episode.step use); then the observation as float32 clipped to the
observation space, and the info block (true state, flags and their masks). Python is left only
with the gymnasium API: building the return tuple and the info dict from views of the blocks.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from arsquad.sim import dynamics, kernel_cache
from arsquad.sim.borrow import borrow, hold
from arsquad.sim.control import command_from_action_row
from arsquad.sim.layout import S
from arsquad.tasks import kernels

kernel_cache.guard()  # before anything is compiled: drop a cache that no longer matches


class I:
    """Columns of the info block (N, I.SIZE), float64, SI units, ENU/FLU (tasks.episode.state_info)."""

    SIM_TIME = 0
    POS = slice(1, 4)
    VEL = slice(4, 7)
    QUAT = slice(7, 11)
    RATES = slice(11, 14)
    ROTORS = slice(14, 18)
    SIZE = 18


# tasks.episode.state_info's keys and their columns of the info block (both envs' infos)
STATE_KEYS = (
    ("sim_time_s", I.SIM_TIME), ("position_m", I.POS), ("velocity_m_s", I.VEL),
    ("quaternion_wxyz", I.QUAT), ("body_rates_rad_s", I.RATES), ("rotor_speeds_rad_s", I.ROTORS),
)  # fmt: skip


def shared_args(spec, observation_space) -> tuple:
    """step_block's arguments after `checked`, the same for every row: an env's episode spec
    (tasks.episode.EpisodeSpec) and its single observation space (the clip bounds)."""
    return (spec.control_id, spec.params.physics_dt_s, spec.physics_steps_per_control, spec.task.kernel_array,
            np.ascontiguousarray(spec.hover_command[0]), np.ascontiguousarray(observation_space.low),
            np.ascontiguousarray(observation_space.high), spec.task.control_dt_s)  # fmt: skip


class B:
    """Columns of the bool flag block (N, B.SIZE): values, then the gymnasium `_key` masks."""

    CRASHED = 0
    OUT = 1
    SUCCESS = 2
    STEPPED = 3  # mask of crashed and out_of_bounds: the env stepped (was not autoreset)
    ENDED = 4  # mask of success: stepped and ended (terminated or truncated)
    SIZE = 5


_B_CRASHED, _B_OUT, _B_SUCCESS, _B_STEPPED, _B_ENDED, _B_SIZE = B.CRASHED, B.OUT, B.SUCCESS, B.STEPPED, B.ENDED, B.SIZE
# step() results besides a count: the actions had a NaN or inf; an autoresetting env has used up
# its prepared starts (the caller refills them and calls again; nothing was changed either way)
BAD_ACTION = -1
NEED_STARTS = -2
ENDED = 1 << 32  # step_block's count of ended envs is its result // ENDED

_NC_STATE = S.SIZE
_S_POS0, _S_ROTORS0 = S.POS0, S.ROTORS0
_M_STEP = kernels.M.STEP
_OBS = 13
_F_CRASHED, _F_OUT, _F_TRUNCATED, _F_SUCCESS, _F_SIZE = (
    kernels.F_CRASHED, kernels.F_OUT, kernels.F_TRUNCATED, kernels.F_SUCCESS, kernels.F_SIZE,
)  # fmt: skip
# the state columns the info block copies, in its order (position .. rotor speeds: 17 columns)
_I_STATE0, _N_INFO_STATE = 1, 17


@numba.njit(cache=True, error_model="numpy", inline="always")
def clip_row_to_float32(src, s, low, high, dst, d):
    """dst[d] = src[s] as float32, clipped to [low, high] (the observation space's bounds)."""
    for i in range(low.size):
        dst[d, i] = min(max(np.float32(src[s, i]), low[i]), high[i])


@numba.njit(cache=True, error_model="numpy", inline="always")
def info_row(st, e, mem, control_dt, info):
    """The info block's row e: sim time, then position .. rotor speeds of the state row st[e]."""
    info[e, 0] = mem[e, _M_STEP] * control_dt
    for c in range(_N_INFO_STATE):
        info[e, _I_STATE0 + c] = st[e, c]


@numba.njit(cache=True, error_model="numpy")
def info_block(state, mem, control_dt, info):
    for e in range(state.shape[0]):
        info_row(state, e, mem, control_dt, info)


@numba.njit(cache=True, error_model="numpy")
def check_step(action, autoreset, ahead_pos, n_ahead):
    """0, or BAD_ACTION / NEED_STARTS as step_block would return them, without changing anything."""
    for e in range(action.shape[0]):
        for i in range(action.shape[1]):
            if not math.isfinite(action[e, i]):
                return BAD_ACTION
    for e in range(action.shape[0]):
        if autoreset[e] and ahead_pos[e] >= n_ahead:
            return NEED_STARTS
    return 0


@numba.njit(cache=True, error_model="numpy", nogil=True)
def step_block(state, past, delay, mem, params, world, rng, hist, autoreset, ahead_pos, ahead_state, ahead_mem,
               ahead_delay, ahead_params, ahead_world, ahead_rng, ahead_hist, ahead_obs, action,
               obs32, reward, terminated, truncated, info, flags,
               checked, level, dt, k, ta, hover_cmd, low, high, control_dt):  # fmt: skip
    """One vector env step of these rows, in place; row arrays first (split across threads), then
    what all rows share. Returns the number of envs that stepped (not autoreset) plus ENDED times
    the number of those that ended (a sum over blocks stays decodable), or BAD_ACTION / NEED_STARTS
    before anything changed (unless `checked`: check_step ran on the whole batch).
    ahead_*[e, j]: env e's prepared starts (state, task memory, action delay, world: vehicle
    parameters, world row, generator, observation history; the first observation its policy
    sees), ahead_pos[e] the next one to use; past commands of a fresh start are hover_cmd. The
    observation returned is what the policy sees (tasks.kernels.sense_row)."""
    n = state.shape[0]
    if not checked:
        code = check_step(action, autoreset, ahead_pos, ahead_state.shape[1])
        if code != 0:
            return code
    # every array borrowed (sim.borrow): no reference counting in the loops
    (state, past, delay, mem, params, world, rng, hist, autoreset, ahead_pos, ahead_state, ahead_mem, ahead_delay,
     ahead_params, ahead_world, ahead_rng, ahead_hist, ahead_obs, action, obs32, reward, terminated, truncated, info,
     flags, ta, hover_cmd, low, high) = borrow(
        (state, past, delay, mem, params, world, rng, hist, autoreset, ahead_pos, ahead_state, ahead_mem, ahead_delay,
         ahead_params, ahead_world, ahead_rng, ahead_hist, ahead_obs, action, obs32, reward, terminated, truncated,
         info, flags, ta, hover_cmd, low, high))  # fmt: skip
    lanes = kernels.new_lanes(past)
    work = (kernels.new_queue(past), np.empty((1, _OBS)), np.empty((1, _OBS)), np.zeros(_F_SIZE))
    rows_owner = np.empty(dynamics.LANES, dtype=np.int64)
    lw = borrow(lanes)  # the owners (lanes, work, rows_owner) are held to the end
    queue, obs, seen, fl = borrow(work)
    rows = borrow(rows_owner)
    counts = 0
    e = 0
    while e < n:
        # up to LANES envs that step into the lanes; the autoreset ones on the way start over
        m = 0
        while m < dynamics.LANES and e < n:
            if autoreset[e]:
                # NEXT_STEP autoreset: the env starts over, ignoring this step's action, with reward
                # 0 and no termination; its info holds the reset's keys only
                j = ahead_pos[e]
                ahead_pos[e] = j + 1
                for c in range(_NC_STATE):
                    state[e, c] = ahead_state[e, j, c]
                for c in range(mem.shape[1]):
                    mem[e, c] = ahead_mem[e, j, c]
                delay[e] = ahead_delay[e, j]
                for c in range(params.shape[1]):
                    params[e, c] = ahead_params[e, j, c]
                for c in range(world.shape[1]):
                    world[e, c] = ahead_world[e, j, c]
                rng[e] = ahead_rng[e, j]
                for q in range(hist.shape[1]):
                    for c in range(_OBS):
                        hist[e, q, c] = ahead_hist[e, j, q, c]
                for q in range(past.shape[1]):
                    for c in range(4):
                        past[e, q, c] = hover_cmd[c]
                for c in range(_OBS):
                    seen[0, c] = ahead_obs[e, j, c]
                reward[e] = 0.0
                terminated[e] = False
                truncated[e] = False
                for c in range(_B_SIZE):
                    flags[e, c] = False
                autoreset[e] = False
                clip_row_to_float32(seen, 0, low, high, obs32, e)
                info_row(state, e, mem, control_dt, info)
            else:
                command_from_action_row(action, e, level, params, e, queue, 0)
                kernels.board_row(ta, lw, m, state, e, queue, past, delay[e], params, world, rng, dt)
                rows[m] = e
                m += 1
            e += 1
        kernels.fly_lanes(lw, m, past.shape[1], level, dt, k)
        for lane in range(m):
            r = rows[lane]
            reward[r] = kernels.land_row(ta, lw, lane, state, r, mem, obs, 0, hist, world, rng, seen, 0, fl)
            crashed, out = fl[_F_CRASHED] > 0.5, fl[_F_OUT] > 0.5
            ended = crashed or out or fl[_F_TRUNCATED] > 0.5
            terminated[r] = crashed or out
            truncated[r] = fl[_F_TRUNCATED] > 0.5
            flags[r, _B_CRASHED] = crashed
            flags[r, _B_OUT] = out
            flags[r, _B_SUCCESS] = ended and fl[_F_SUCCESS] > 0.5
            flags[r, _B_STEPPED] = True
            flags[r, _B_ENDED] = ended
            autoreset[r] = ended
            counts += 1 + (ENDED if ended else 0)
            clip_row_to_float32(seen, 0, low, high, obs32, r)
            info_row(state, r, mem, control_dt, info)
    hold((lanes, work, rows_owner))
    return counts


@numba.njit(cache=True, error_model="numpy")
def clip_to_float32(obs, low, high, out):
    """clip_row_to_float32 over every row of obs (N, width) into out (N, width) float32."""
    for e in range(obs.shape[0]):
        clip_row_to_float32(obs, e, low, high, out, e)
