"""Evaluate a policy: N episodes in one batch, the unperturbed policy, statistics untouched."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from arsquad.ars import fused
from arsquad.ars.policy import Policy
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks import episode
from arsquad.tasks.config import load_task
from arsquad.tasks.episode import EpisodeSpec
from arsquad.tasks.rollout import RolloutResult


def policy_spec(
    policy: Policy,
    vehicle: str | None = None,
    task: str | None = None,
    randomize: bool = False,
    duration_s: float | None = None,
) -> EpisodeSpec:
    """The environment a policy flies in: its own vehicle, task (with the overrides it was trained
    with, from its provenance), control level and control rate; each may be overridden."""
    overrides = dict(policy.provenance.get("task_overrides") or {}) if task is None else {}
    overrides["randomize_init"] = bool(randomize)
    overrides["control_rate_hz"] = policy.control_rate_hz
    if duration_s is not None:
        overrides["runtime_s"] = duration_s
    return EpisodeSpec(load_vehicle(vehicle or policy.vehicle), load_task(task or policy.task, **overrides), policy.control)


@dataclass(frozen=True)
class Evaluation:
    result: RolloutResult
    best: int  # index of the episode with the highest return

    def summary(self) -> dict:
        r = self.result
        return {
            "episodes": int(len(r.returns)),
            "success_rate": float(np.mean(r.success)),
            "mean_return": float(np.mean(r.returns)),
            "std_return": float(np.std(r.returns)),
            "rms_position_error_m": float(np.nanmean(r.rms_error_second_half_m)) if np.any(np.isfinite(r.rms_error_second_half_m)) else float("nan"),
            "final_position_error_m": float(np.mean(r.final_position_error_m)),
            "crashes": int(np.sum(r.crashed)),
            "out_of_bounds": int(np.sum(r.out_of_bounds & ~r.crashed)),
            "mean_steps": float(np.mean(r.steps)),
        }


SCREEN_EPISODES = 20  # a screening evaluation runs its episodes in chunks of this many


def failures_allowed(episodes: int, success_target: float) -> int:
    """The most failed episodes of `episodes` that still reach success_target (the summary's
    rate, successes / episodes, compared as the trainer compares it)."""
    return max((f for f in range(episodes + 1) if (episodes - f) / episodes >= success_target), default=-1)


def evaluate(spec: EpisodeSpec, policy: Policy, episodes: int, seed: int, record: int = 0,
             success_target: float | None = None) -> Evaluation:  # fmt: skip
    """Run `episodes` episodes from starts drawn with `seed` (randomised if the task says so) in
    one fused call; record the first `record` episodes and the best one with the tracer.
    With success_target, screen: run them in chunks of SCREEN_EPISODES and stop once more have
    failed than reaching the target allows. The result then holds the episodes run, each the
    same as in the whole evaluation, and whether the target is reached is decided exactly as the
    whole evaluation would decide it."""
    eps, _ = episode.reset(spec, np.random.default_rng(seed), episodes)
    lin = (policy.weights, policy.action_offset, policy.obs_mean, policy.inv_std)
    if success_target is None:
        result, _ = fused.rollout_linear(spec, eps, *lin, record=range(min(record, episodes)))
    else:
        allowed, parts = failures_allowed(episodes, success_target), []
        for lo in range(0, episodes, SCREEN_EPISODES):
            hi = min(lo + SCREEN_EPISODES, episodes)
            part, _ = fused.rollout_linear(spec, eps.take(slice(lo, hi)), *lin, record=range(min(record, hi) - lo))
            parts.append(part)
            if sum(int(np.sum(~r.success)) for r in parts) > allowed:
                break
        result = concatenate(parts)
    best = int(np.argmax(result.returns))
    if record and best not in result.traces:
        # replay the best episode to record it: the rollout is deterministic given its start
        replay, _ = fused.rollout_linear(spec, eps.take([best]), *lin, record=(0,))
        result.traces[best] = replay.traces[0]
    return Evaluation(result, best)


def concatenate(parts: list[RolloutResult]) -> RolloutResult:
    """The results of consecutive batches as one (trace keys renumbered into the whole)."""
    if len(parts) == 1:
        return parts[0]
    traces, start = {}, 0
    for r in parts:
        traces.update({start + i: t for i, t in r.traces.items()})
        start += len(r.returns)
    arrays = [np.concatenate([getattr(r, f.name) for r in parts]) for f in fields(RolloutResult) if f.name != "traces"]
    return RolloutResult(*arrays, traces)
