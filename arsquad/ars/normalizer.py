"""Running mean and variance of observed states (ARS V2), mergeable across workers.

Statistics are frozen during an iteration; the states its training rollouts saw are merged in
after it (Chan et al.'s parallel update), as the reference implementation does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RunningStat:
    count: int
    mean: np.ndarray
    m2: np.ndarray  # sum of squared deviations from the mean

    @classmethod
    def empty(cls, dim: int) -> "RunningStat":
        return cls(0, np.zeros(dim), np.zeros(dim))

    @classmethod
    def of(cls, x: np.ndarray) -> "RunningStat":
        """Statistics of the rows of x (n, dim)."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape[0] == 0:
            return cls.empty(x.shape[1])
        mean = x.mean(axis=0)
        return cls(x.shape[0], mean, ((x - mean) ** 2).sum(axis=0))

    def merge(self, other: "RunningStat") -> "RunningStat":
        if other.count == 0:
            return self
        if self.count == 0:
            return other
        n = self.count + other.count
        delta = other.mean - self.mean
        mean = self.mean + delta * (other.count / n)
        m2 = self.m2 + other.m2 + delta**2 * (self.count * other.count / n)
        return RunningStat(n, mean, m2)

    @property
    def var(self) -> np.ndarray:
        return self.m2 / self.count if self.count > 0 else np.ones_like(self.mean)

    @property
    def std(self) -> np.ndarray:
        """Population std; ones before any state was seen (the identity normalisation)."""
        return np.sqrt(self.var)

    def normalisation(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) to use in a policy; zeros/ones before any state was seen."""
        return self.mean.copy(), self.std


class StatAccumulator:
    """Collects the states one iteration's rollouts saw (sum and sum of squares per feature)."""

    def __init__(self, dim: int) -> None:
        self.count = 0
        self.total = np.zeros(dim)
        self.total_sq = np.zeros(dim)
        self.shift = None  # first batch's mean, for numerically stable sums

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64)
        if x.shape[0] == 0:
            return
        if self.shift is None:
            self.shift = x.mean(axis=0)
        d = x - self.shift
        self.count += x.shape[0]
        self.total += d.sum(axis=0)
        self.total_sq += (d * d).sum(axis=0)

    def stat(self) -> RunningStat:
        if self.count == 0:
            return RunningStat.empty(self.total.size)
        mean_d = self.total / self.count
        m2 = np.maximum(self.total_sq - self.count * mean_d**2, 0.0)
        return RunningStat(self.count, self.shift + mean_d, m2)
