"""The shared noise table (Mania et al. after Salimans et al.): one seeded block of standard
normal numbers; a direction is a slice of it, named by its offset. Workers exchange offsets, not
perturbations, so any backend with the same seed rebuilds the same directions."""

from __future__ import annotations

import threading

import numpy as np


class NoiseTable:
    def __init__(self, seed: int, size: int, background: bool = False) -> None:
        """background: draw the table on a thread (numpy releases the GIL while it fills), so a
        trainer's start-up (loading the compiled kernels, the first evaluation) overlaps it; the
        first use of `noise` waits for it."""
        if size < 1:
            raise ValueError(f"noise table size must be >= 1, got {size}")
        self.seed = int(seed)
        self._size = int(size)
        self._noise: np.ndarray | None = None
        self._drawing: threading.Thread | None = None
        if background:
            self._drawing = threading.Thread(target=self._draw, name="arsquad-noise-table", daemon=True)
            self._drawing.start()
        else:
            self._draw()

    def _draw(self) -> None:
        noise = np.random.default_rng(np.random.SeedSequence([self.seed, 0x4E015E])).standard_normal(self._size)
        noise.setflags(write=False)
        self._noise = noise

    @property
    def noise(self) -> np.ndarray:
        """(size,) read-only float64: the table."""
        if self._noise is None:
            if self._drawing is not None:
                self._drawing.join()
            if self._noise is None:  # the thread failed (out of memory): draw here, raising its error
                self._draw()
        return self._noise

    def __getstate__(self) -> dict:
        return {"seed": self.seed, "noise": self.noise}  # shipped to workers (Ray) as the array

    def __setstate__(self, state: dict) -> None:
        self.seed, self._noise, self._drawing = state["seed"], state["noise"], None
        self._size = self._noise.size

    @property
    def size(self) -> int:
        return self._size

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
