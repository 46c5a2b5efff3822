"""Fused rollouts: a batch of episodes under linear policies, run to their ends in one compiled call.

Per episode and control step, inside the compiled loop: the observation, the linear policy
a = clip(offset + M diag(1/std) (obs - mean), -1, 1) (policy.act's arithmetic, term by term in
the same order, so the actions are bit for bit those of `act`), the action -> command map, the
physics through the action delay (sim.dynamics.advance_lanes: dynamics.LANES episodes side by
side, a lane taking the next episode when its own ends), and the task's termination, reward,
memory and success (tasks.kernels): no Python per step. ARS training (backend.LocalBackend) and
evaluation (evaluate.evaluate) run through here; the results equal the step-by-step path
(tasks.rollout over tasks.episode.step) exactly.

Large batches are split across threads in blocks of whole episodes (sim.dynamics.run_in_blocks);
NUMBA_NUM_THREADS=1, as the sweep's workers set it, keeps everything on one thread.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from arsquad.ars.normalizer import StatAccumulator
from arsquad.sim import dynamics
from arsquad.sim.borrow import borrow, hold
from arsquad.sim.control import command_from_action_row
from arsquad.sim.layout import S
from arsquad.tasks import kernels
from arsquad.tasks.core import O
from arsquad.tasks.episode import EpisodeSpec, Episodes
from arsquad.tasks.rollout import RolloutResult
from arsquad.tasks.trace import trace_from_arrays

_F_CRASHED, _F_OUT, _F_TRUNCATED, _F_SUCCESS, _F_SIZE = (
    kernels.F_CRASHED, kernels.F_OUT, kernels.F_TRUNCATED, kernels.F_SUCCESS, kernels.F_SIZE,
)  # fmt: skip
_M_STEP, _M_SQ_SUM, _M_SQ_COUNT = kernels.M.STEP, kernels.M.SQ_ERROR_SUM, kernels.M.SQ_ERROR_COUNT
_T_MAX_STEPS = kernels.T.MAX_STEPS
_LANES = dynamics.LANES
_OBS = O.SIZE
# a fused rollout of fewer episodes stays on one thread. An x500 episode of 250 control steps
# costs about 0.15 ms, handing a block to a thread about 0.05 ms, so two threads should pay from a
# handful of episodes; tools/bench_train.py --crossover measures it (on the busy 2-core machine
# it was measured on, the second core was rarely free below 256 episodes)
PARALLEL_MIN_EPISODES = 16
# blocks per thread a fused rollout is cut into (more than 1: the threads take smaller blocks as
# they come free, for episodes of uneven length). 4 cost 12 % more CPU and 17 % more wall time in
# training (x500-motors seed 0, 4 runs each, busy machine) than 1, so 1: one block per thread
BLOCKS_PER_THREAD = 1


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _rollout_block(state, past, delay, mem, params, world, rng, hist, sensed, policy_of, trace_slot, record, returns,
                   steps, flags, rms, final_err, weights, offset, mean, inv_std, level, dt, k, ta, tr_state, tr_action,
                   tr_reward):  # fmt: skip
    """Run every row's episode to its end, in place. Row arrays first (split across threads),
    then what all rows share. Each episode flies its own vehicle parameters params[e] (with the
    wind of its world[e]); its policy acts on what it senses (sensed[e] first, then through
    tasks.kernels.sense_row). An episode with trace_slot[e] = j >= 0 writes its states (from the
    start), actions and rewards into tr_*[j]. dynamics.LANES episodes fly side by side, and a
    lane whose episode ended takes the next one. Returns -1, or a row whose action was not
    finite."""
    # every array borrowed (sim.borrow): no reference counting in the loops
    (state, past, delay, mem, params, world, rng, hist, sensed, policy_of, trace_slot, record, returns, steps, flags,
     rms, final_err, weights, offset, mean, inv_std, ta, tr_state, tr_action, tr_reward) = borrow(
        (state, past, delay, mem, params, world, rng, hist, sensed, policy_of, trace_slot, record, returns, steps,
         flags, rms, final_err, weights, offset, mean, inv_std, ta, tr_state, tr_action, tr_reward))  # fmt: skip
    lanes = kernels.new_lanes(past)
    work = (kernels.new_queue(past), np.empty((_LANES, _OBS)), np.empty((_LANES, _OBS)), np.empty((_LANES, 4)),
            np.empty(_OBS), np.zeros(_F_SIZE), np.zeros(_LANES))  # fmt: skip
    lanes_i = (np.full(_LANES, -1, dtype=np.int64), np.zeros(_LANES, dtype=np.int64))
    lw = borrow(lanes)  # the owners (lanes, work, lanes_i) are held to the end
    queue, obs, seen, acts, z, fl, lane_total = borrow(work)  # lane_total: each lane's return so far
    lane_e, lane_t = borrow(lanes_i)  # the episode each lane flies (-1: none), its control steps so far
    max_steps = int(ta[_T_MAX_STEPS])
    keep_obs = record.shape[1] > 0
    n_obs = weights.shape[2]
    next_e = 0
    while True:
        # a lane whose episode ended takes the next one: the lanes stay full until the last starts
        n = 0
        for lane in range(_LANES):
            if lane_e[lane] < 0 and next_e < state.shape[0]:
                e = next_e
                next_e += 1
                lane_e[lane] = e
                lane_total[lane] = 0.0
                lane_t[lane] = 0
                dynamics.load_params_lane(lw, lane, params, e, dt)
                dynamics.load_state_lane(lw, lane, state, e)  # the lane holds it from now on
                if trace_slot[e] >= 0:
                    for c in range(state.shape[1]):
                        tr_state[trace_slot[e], 0, c] = state[e, c]
                kernels.observe_row(ta, state, e, obs, lane)
                for j in range(n_obs):
                    seen[lane, j] = sensed[e, j]
            if lane_e[lane] >= 0:
                n = lane + 1
        if n == 0:
            break
        for lane in range(n):
            e = lane_e[lane]
            if e < 0:
                continue  # an idle lane below a busy one: stepped with the rest, its results unused
            t = lane_t[lane]
            if keep_obs:
                for j in range(n_obs):
                    record[e, t, j] = seen[lane, j]
            # the policy, in policy.linear_actions' order of operations
            pol = policy_of[e]
            for j in range(n_obs):
                z[j] = (seen[lane, j] - mean[j]) * inv_std[j]
            for i in range(4):
                acc = weights[pol, i, 0] * z[0]
                for j in range(1, n_obs):
                    acc = acc + weights[pol, i, j] * z[j]
                v = offset[i] + acc
                acts[lane, i] = min(max(v, -1.0), 1.0) if math.isfinite(v) else v
            if not command_from_action_row(acts, lane, level, params, e, queue, 0):
                hold((lanes, work, lanes_i))
                return e
            kernels.board_step(ta, lw, lane, e, queue, past, delay[e], world, rng)
        kernels.fly_lanes(lw, n, past.shape[1], level, dt, k)
        for lane in range(n):
            e = lane_e[lane]
            if e < 0:
                continue
            reward = kernels.land_row(ta, lw, lane, state, e, mem, obs, lane, hist, world, rng, seen, lane, fl)
            lane_total[lane] += reward
            t = lane_t[lane]
            lane_t[lane] = t + 1
            slot = trace_slot[e]
            if slot >= 0:
                for c in range(state.shape[1]):
                    tr_state[slot, t + 1, c] = state[e, c]
                for i in range(4):
                    tr_action[slot, t, i] = acts[lane, i]
                tr_reward[slot, t] = reward
            if fl[_F_CRASHED] > 0.5 or fl[_F_OUT] > 0.5 or fl[_F_TRUNCATED] > 0.5 or t + 1 >= max_steps:
                returns[e] = lane_total[lane]
                steps[e] = int(mem[e, _M_STEP])
                for c in range(_F_SIZE):
                    flags[e, c] = fl[c]
                rms[e] = math.sqrt(mem[e, _M_SQ_SUM] / mem[e, _M_SQ_COUNT])
                final_err[e] = math.sqrt(obs[lane, 0] * obs[lane, 0] + obs[lane, 1] * obs[lane, 1] + obs[lane, 2] * obs[lane, 2])
                lane_e[lane] = -1
    hold((lanes, work, lanes_i))
    return -1


@numba.njit(cache=True, error_model="numpy")
def _accumulate_after_first(record, steps, shift, total, total_sq):
    """StatAccumulator.add for control steps 1, 2, ... in the order the step-by-step rollout adds
    them (per step, the running episodes in batch order); returns the number of states."""
    count = 0
    n, horizon, dim = record.shape
    row = np.empty(dim)
    row_sq = np.empty(dim)
    for t in range(1, horizon):
        first = True
        for e in range(n):
            if steps[e] <= t:
                continue
            count += 1
            for j in range(dim):
                d = record[e, t, j] - shift[j]
                if first:
                    row[j] = d
                    row_sq[j] = d * d
                else:
                    row[j] += d
                    row_sq[j] += d * d
            first = False
        if not first:
            for j in range(dim):
                total[j] += row[j]
                total_sq[j] += row_sq[j]
    return count


def rollout_linear(
    spec: EpisodeSpec,
    episodes: Episodes,
    weights: np.ndarray,
    offset: np.ndarray,
    mean: np.ndarray,
    inv_std: np.ndarray,
    policy_of: np.ndarray | None = None,
    keep_observations: bool = False,
    record: tuple[int, ...] | list[int] = (),
) -> tuple[RolloutResult, np.ndarray]:
    """Run every episode to termination or truncation under linear policies: weights (4, n)
    shared by all, or (P, 4, n) with policy_of (N,) naming each episode's policy. Returns the
    outcome, with traces of the episodes in `record` (the tracer's, as tasks.rollout records
    them), and, with keep_observations, the observations each policy acted on
    (N, max_steps, O.SIZE; rows past an episode's end are unused), else an empty array."""
    n = episodes.n
    w = np.ascontiguousarray(weights, dtype=np.float64)
    if w.ndim == 2:
        w = w[None]
        policy_of = np.zeros(n, dtype=np.int64)
    policy_of = np.ascontiguousarray(policy_of, dtype=np.int64)
    if w.shape[1:] != (4, _OBS) or policy_of.shape != (n,) or (n and not 0 <= policy_of.min() <= policy_of.max() < len(w)):
        raise ValueError(f"weights must be (4, {_OBS}) or (P, 4, {_OBS}) with policy_of (N,) in [0, P)")
    state, mem, _, past, params, world, rng, hist, sensed = (x.copy() for x in episodes._arrays())
    seen = np.empty((n, spec.task.max_steps if keep_observations else 0, _OBS))
    returns, steps = np.empty(n), np.empty(n, dtype=np.int64)
    flags, rms, final_err = np.empty((n, _F_SIZE)), np.empty(n), np.empty(n)
    f64 = np.float64
    shared = (
        w, np.ascontiguousarray(offset, dtype=f64), np.ascontiguousarray(mean, dtype=f64),
        np.ascontiguousarray(inv_std, dtype=f64), spec.control_id, spec.params.physics_dt_s, spec.physics_steps_per_control, spec.task.kernel_array,
    )  # fmt: skip
    record_idx = [int(i) for i in record]
    trace_slot = np.full(n, -1, dtype=np.int64)
    trace_slot[record_idx] = np.arange(len(record_idx))
    horizon = spec.task.max_steps
    tr_state = np.full((len(record_idx), horizon + 1, S.SIZE), np.nan)
    # the action and reward of step t; in the traces row t + 1 (row 0, the start, has neither).
    # Contiguous arrays of their own, not views of rows 1.. of the traces' arrays: a strided view
    # is another signature of the kernel, a second kernel to load for every evaluation
    tr_step_action = np.full((len(record_idx), horizon, 4), np.nan)
    tr_step_reward = np.full((len(record_idx), horizon), np.nan)
    shared += (tr_state, tr_step_action, tr_step_reward)
    rows = (state, past, episodes.delay_steps, mem, params, world, rng, hist, sensed, policy_of, trace_slot, seen, returns, steps, flags, rms, final_err)
    with np.errstate(invalid="ignore", divide="ignore"):
        bad = dynamics.run_in_blocks(_rollout_block, n, PARALLEL_MIN_EPISODES, rows, shared, BLOCKS_PER_THREAD)
    if any(b >= 0 for b in bad):
        raise ValueError("actions must be finite (got NaN or inf)")
    dt_s = spec.task.control_dt_s
    traces = {}
    nan_row = np.full((1, 4), np.nan)
    for j, i in enumerate(record_idx):
        rows_i = steps[i] + 1
        action = np.concatenate([nan_row, tr_step_action[j, : rows_i - 1]])
        reward = np.concatenate([[np.nan], tr_step_reward[j, : rows_i - 1]])
        traces[i] = trace_from_arrays(np.arange(rows_i) * dt_s, tr_state[j, :rows_i], action, reward)
    result = RolloutResult(
        returns, steps, flags[:, _F_SUCCESS] > 0.5, flags[:, _F_CRASHED] > 0.5, flags[:, _F_OUT] > 0.5,
        rms, final_err, traces,
    )  # fmt: skip
    return result, seen


def state_statistics(record: np.ndarray, steps: np.ndarray) -> StatAccumulator:
    """The statistics of the observations the policies acted on (rollout_linear's record and
    the episodes' steps), summed in the order of the step-by-step rollout's observer (equal to
    it bit for bit)."""
    acc = StatAccumulator(record.shape[2])
    if record.shape[0] == 0 or record.shape[1] == 0:
        return acc
    acc.add(np.ascontiguousarray(record[:, 0]))  # every episode acts at step 0
    acc.count += _accumulate_after_first(record, np.ascontiguousarray(steps, dtype=np.int64), acc.shift, acc.total, acc.total_sq)
    return acc
