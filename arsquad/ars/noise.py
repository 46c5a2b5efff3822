"""The shared noise table (Mania et al. after Salimans et al.): one seeded block of standard
normal numbers; a direction is a slice of it, named by its offset. Workers exchange offsets, not
perturbations, so any backend with the same seed rebuilds the same directions."""

from __future__ import annotations

import numpy as np


class NoiseTable:
    def __init__(self, seed: int, size: int) -> None:
        if size < 1:
            raise ValueError(f"noise table size must be >= 1, got {size}")
        self.seed = int(seed)
        self.noise = np.random.default_rng(np.random.SeedSequence([self.seed, 0x4E015E])).standard_normal(size)
        self.noise.setflags(write=False)

    @property
    def size(self) -> int:
        return self.noise.size

    def sample_offsets(self, rng: np.random.Generator, n: int, dim: int) -> np.ndarray:
        """n offsets of directions of length dim, uniform over the table."""
        if dim > self.size:
            raise ValueError(f"directions of length {dim} do not fit a noise table of {self.size}")
        return rng.integers(0, self.size - dim + 1, size=n)

    def directions(self, offsets: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
        """(len(offsets), *shape) directions read from the table at the given offsets."""
        dim = int(np.prod(shape))
        idx = np.asarray(offsets)[:, None] + np.arange(dim)
        return self.noise[idx].reshape(len(offsets), *shape)
