"""The local rollout backend: all 2N perturbed policies of an iteration as one batch."""

from __future__ import annotations

import numpy as np

from arsquad.ars.normalizer import RunningStat, StatAccumulator
from arsquad.ars.policy import linear_actions
from arsquad.tasks import core, episode, rollout
from arsquad.tasks.episode import EpisodeSpec


class LocalBackend:
    """Runs 2N * rollouts_per_direction episodes in one batched simulation on this machine."""

    def __init__(self, spec: EpisodeSpec, rollouts_per_direction: int = 1, reward_shift: float = 0.0,
                 collect_stats: bool = True) -> None:  # fmt: skip
        self.spec = spec
        self.k = int(rollouts_per_direction)
        self.reward_shift = float(reward_shift)
        self.collect_stats = collect_stats

    def evaluate(self, weights: np.ndarray, mean: np.ndarray, inv_std: np.ndarray, rng: np.random.Generator):
        n_policies = weights.shape[0]
        n_dir = n_policies // 2
        task = self.spec.task
        # the same k starts (and action delays) for the + and the - rollout of each direction
        noise = core.sample_init_noise(task, rng, n_dir * self.k)
        per_episode = np.repeat(weights, self.k, axis=0)  # episode j runs policy j // k
        offset = self.spec.hover_action
        acc = StatAccumulator(weights.shape[-1])

        def policy(obs, idx):
            return linear_actions(per_episode[idx], offset, mean, inv_std, obs)

        def observer(obs, idx):
            acc.add(obs)

        episodes, obs = episode.start_from_noise(self.spec, np.concatenate([noise, noise]))
        result = rollout.rollout(self.spec, policy, episodes, obs, observer=observer if self.collect_stats else None)
        shaped = result.returns - self.reward_shift * result.steps
        returns = shaped.reshape(n_policies, self.k).mean(axis=1)
        steps = result.steps.reshape(n_policies, self.k).sum(axis=1)
        return returns, steps, acc.stat() if self.collect_stats else RunningStat.empty(weights.shape[-1])
