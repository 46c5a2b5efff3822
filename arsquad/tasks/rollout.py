"""Batched rollouts: run N episodes to their end under a policy, stepping only those still running.

Used by `arsquad rollout`, ARS training and evaluation. The policy is called with the
observations of the running episodes and their indices in the batch, so that each episode can
have its own policy (ARS's perturbed directions).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from arsquad.tasks import core, episode
from arsquad.tasks.episode import EpisodeSpec, Episodes
from arsquad.tasks.trace import Trace, TraceRecorder

# policy(obs (M, O.SIZE), idx (M,) indices into the batch) -> actions (M, 4)
BatchPolicy = Callable[[np.ndarray, np.ndarray], np.ndarray]
# observer(obs (M, O.SIZE), idx (M,)): sees every observation a policy acts on
Observer = Callable[[np.ndarray, np.ndarray], None]


@dataclass(frozen=True)
class RolloutResult:
    returns: np.ndarray  # (N,) sum of rewards
    steps: np.ndarray  # (N,) control steps taken
    success: np.ndarray  # (N,) bool
    crashed: np.ndarray  # (N,) bool
    out_of_bounds: np.ndarray  # (N,) bool
    rms_error_second_half_m: np.ndarray  # (N,) hover criterion's RMS position error
    final_position_error_m: np.ndarray  # (N,) distance to target at the end
    traces: dict[int, Trace]  # recorded episodes, by batch index


def rollout(
    spec: EpisodeSpec,
    policy: BatchPolicy,
    episodes: Episodes,
    obs: np.ndarray,
    record: tuple[int, ...] | np.ndarray = (),
    observer: Observer | None = None,
) -> RolloutResult:
    """Run every episode of the batch to termination or truncation."""
    n = episodes.n
    returns = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    success = np.zeros(n, dtype=bool)
    crashed = np.zeros(n, dtype=bool)
    out = np.zeros(n, dtype=bool)
    rms = np.full(n, np.nan)
    final_err = np.full(n, np.nan)
    recorders = {int(i): TraceRecorder() for i in record}
    for i, rec in recorders.items():
        rec.add(0.0, episodes.state[i])
    active = np.arange(n)
    dt = spec.task.control_dt_s
    while active.size:
        if observer is not None:
            observer(obs, active)
        action = policy(obs, active)
        r = episode.step(spec, episodes, action)
        returns[active] += r.reward
        done = r.terminated | r.truncated
        for i, rec in recorders.items():
            j = np.searchsorted(active, i)  # active stays sorted
            if j < active.size and active[j] == i:
                rec.add(r.episodes.memory.step[j] * dt, r.episodes.state[j], action[j], r.reward[j])
        if done.any():
            ended = active[done]
            steps[ended] = r.episodes.memory.step[done]
            success[ended] = r.success[done]
            crashed[ended] = r.crashed[done]
            out[ended] = r.out_of_bounds[done]
            rms[ended] = core.rms_error_second_half_m(r.episodes.memory)[done]
            final_err[ended] = np.linalg.norm(r.true_obs[done][:, core.O.POS_ERR], axis=1)
            keep = ~done
            active = active[keep]
            episodes = r.episodes.take(keep)
            obs = r.obs[keep]
        else:
            episodes, obs = r.episodes, r.obs
    return RolloutResult(
        returns, steps, success, crashed, out, rms, final_err,
        {i: rec.trace() for i, rec in recorders.items()},
    )  # fmt: skip


def constant_policy(action: np.ndarray) -> BatchPolicy:
    """A policy that always applies the same normalised action."""
    a = np.asarray(action, dtype=np.float64).reshape(1, -1)
    return lambda obs, idx: np.repeat(a, len(idx), axis=0)
