"""One ARS iteration over any rollout backend: directions, rollouts, top-b, update, stats merge.

Kept apart from the quadrotor, so the same code trains the linear-quadratic toy of the tests.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from arsquad.ars import steps
from arsquad.ars.config import ArsConfig
from arsquad.ars.noise import NoiseTable
from arsquad.ars.normalizer import RunningStat
from arsquad.ars.policy import inverse_std


class Backend(Protocol):
    def evaluate(
        self, weights: np.ndarray, mean: np.ndarray, inv_std: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, RunningStat]:
        """Roll out the 2N policies weights (2N, *M.shape), [+ directions, then -], with the
        frozen normalisation; return per policy the return and env steps, and the statistics
        of the states the rollouts saw. Policy k and N + k must share their start states."""
        ...


class TableBackend(Protocol):
    def evaluate_offsets(
        self, weights: np.ndarray, offsets: np.ndarray, noise: float, mean: np.ndarray, inv_std: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray, RunningStat]:
        """Backend.evaluate for a backend whose workers hold the run's noise table (ray_backend):
        sent M, the N offsets and nu, not the 2N policies; each worker rebuilds its policies
        with steps.perturbed_weights, as iterate does."""
        ...


@dataclass(frozen=True)
class ArsState:
    weights: np.ndarray  # M
    stat: RunningStat  # states seen in training rollouts (V2)
    iteration: int  # iterations completed
    timesteps: int  # env steps taken by training rollouts
    rng_state: dict  # the bit generator state of the run's RNG (directions, starts)

    def normalisation(self, cfg: ArsConfig) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) the policy uses: the running statistics for V2, identity for V1."""
        dim = self.weights.shape[-1]
        if not cfg.normalize_states:
            return np.zeros(dim), np.ones(dim)
        return self.stat.normalisation()


@dataclass(frozen=True)
class IterationLog:
    rewards: np.ndarray  # (2N,) returns of the perturbed rollouts
    sigma_r: float
    steps: int


def initial_state(shape: tuple[int, int], seed: int) -> ArsState:
    """The zero policy (M = 0) and an empty normaliser."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xA125]))
    return ArsState(np.zeros(shape), RunningStat.empty(shape[1]), 0, 0, rng.bit_generator.state)


def iterate(state: ArsState, cfg: ArsConfig, table: NoiseTable, backend: Backend | TableBackend) -> tuple[ArsState, IterationLog]:
    """One iteration of Algorithm 2; pure given the state (its RNG state included)."""
    rng = np.random.default_rng()
    rng.bit_generator.state = state.rng_state
    shape = state.weights.shape
    # 1. sample N directions from the noise table
    offsets = table.sample_offsets(rng, cfg.n_directions, int(np.prod(shape)))
    directions = table.directions(offsets, shape)
    # 2. roll out M + nu delta and M - nu delta with the normalisation frozen for the iteration
    mean, std = state.normalisation(cfg)
    if hasattr(backend, "evaluate_offsets"):  # a TableBackend: offsets travel, not 2N matrices
        returns, n_steps, seen = backend.evaluate_offsets(state.weights, offsets, cfg.noise, mean, inverse_std(std), rng)
    else:
        candidates = steps.perturbed_weights(state.weights, directions, cfg.noise)
        returns, n_steps, seen = backend.evaluate(candidates, mean, inverse_std(std), rng)
    r_plus, r_minus = returns[: cfg.n_directions], returns[cfg.n_directions :]
    # 3. keep the b best directions by max(r+, r-)
    top = steps.select_top_directions(r_plus, r_minus, cfg.b)
    # 4. step along them, scaled by the std of the 2b rewards used
    weights, sigma_r = steps.update_step(state.weights, directions, r_plus, r_minus, top, cfg.step_size)
    # V2: merge the states this iteration's rollouts saw into the running statistics
    stat = state.stat.merge(seen) if cfg.normalize_states else state.stat
    new_state = replace(
        state,
        weights=weights,
        stat=stat,
        iteration=state.iteration + 1,
        timesteps=state.timesteps + int(np.sum(n_steps)),
        rng_state=rng.bit_generator.state,
    )
    return new_state, IterationLog(returns, sigma_r, int(np.sum(n_steps)))
