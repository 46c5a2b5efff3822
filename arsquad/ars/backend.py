"""The local rollout backend: all 2N perturbed policies of an iteration as one fused batch."""

from __future__ import annotations

import numpy as np

from arsquad.ars import fused
from arsquad.ars.normalizer import RunningStat
from arsquad.sim import dynamics
from arsquad.tasks import core, episode
from arsquad.tasks.episode import EpisodeSpec


class LocalBackend:
    """Runs 2N * rollouts_per_direction episodes in one compiled call on this machine."""

    def __init__(self, spec: EpisodeSpec, rollouts_per_direction: int = 1, reward_shift: float = 0.0,
                 collect_stats: bool = True) -> None:  # fmt: skip
        self.spec = spec
        self.k = int(rollouts_per_direction)
        self.reward_shift = float(reward_shift)
        self.collect_stats = collect_stats

    def describe(self) -> dict:
        """What the run folder records of this backend (trainer's backend.yaml)."""
        return {"backend": "local", "threads": dynamics.thread_count()}

    def evaluate(self, weights: np.ndarray, mean: np.ndarray, inv_std: np.ndarray, rng: np.random.Generator):
        return self.evaluate_starts(weights, mean, inv_std, self.sample_starts(weights.shape[0] // 2, rng))

    def sample_starts(self, n_directions: int, rng: np.random.Generator) -> np.ndarray:
        """The start noise of an iteration: k rows per direction, direction by direction."""
        return core.sample_init_noise(self.spec.task, rng, n_directions * self.k)

    def evaluate_starts(self, weights: np.ndarray, mean: np.ndarray, inv_std: np.ndarray, noise: np.ndarray):
        """evaluate() with the start noise given (rows k * d .. k * d + k - 1 for direction d), so
        a shard of directions (ray_backend) runs exactly the episodes the whole batch runs."""
        n_policies = weights.shape[0]
        # the same k starts (and action delays) for the + and the - rollout of each direction
        episodes, _ = episode.start_from_noise(self.spec, np.concatenate([noise, noise]))
        policy_of = np.repeat(np.arange(n_policies), self.k)  # episode j runs policy j // k
        result, seen = fused.rollout_linear(
            self.spec, episodes, weights, self.spec.hover_action, mean, inv_std, policy_of, self.collect_stats
        )
        shaped = result.returns - self.reward_shift * result.steps
        returns = shaped.reshape(n_policies, self.k).mean(axis=1)
        steps = result.steps.reshape(n_policies, self.k).sum(axis=1)
        stat = fused.state_statistics(seen, result.steps).stat() if self.collect_stats else RunningStat.empty(weights.shape[-1])
        return returns, steps, stat
