"""ARS's steps (Mania, Guy & Recht 2018, Algorithm 2; the paper's Algorithm II) as small functions.

  1. sample directions delta_1..delta_N (noise table offsets)
  2. roll out pi_{M + nu delta_k} and pi_{M - nu delta_k}, collecting r+_k, r-_k
  3. select the top b directions by max(r+_k, r-_k)
  4. update M <- M + alpha / (b sigma_R) * sum_top_b (r+_k - r-_k) delta_k,
     sigma_R the std of the 2b rewards used
  (V2: states are normalised by the running mean and std of all states seen in training)
"""

from __future__ import annotations

import numpy as np

SIGMA_R_FLOOR = 1e-12  # below this all 2b rewards are equal: every r+ - r- is 0, no step


def perturbed_weights(weights: np.ndarray, directions: np.ndarray, noise: float) -> np.ndarray:
    """(2N, *M.shape): M + nu delta_k for k = 1..N, then M - nu delta_k."""
    return np.concatenate([weights + noise * directions, weights - noise * directions])


def select_top_directions(r_plus: np.ndarray, r_minus: np.ndarray, b: int) -> np.ndarray:
    """Indices of exactly b directions with the largest max(r+, r-), best first.

    Ties are broken by the lower direction index (a stable sort), so exactly b are kept
    however many directions share a score."""
    n = len(r_plus)
    if not 1 <= b <= n:
        raise ValueError(f"top directions b must be in [1, {n}], got {b}")
    score = np.maximum(r_plus, r_minus)
    return np.argsort(-score, kind="stable")[:b]


def update_step(
    weights: np.ndarray,
    directions: np.ndarray,
    r_plus: np.ndarray,
    r_minus: np.ndarray,
    top: np.ndarray,
    step_size: float,
) -> tuple[np.ndarray, float]:
    """M + alpha / (b sigma_R) * sum_{k in top} (r+_k - r-_k) delta_k, and sigma_R.

    The sign: a direction whose + rollout beat its - rollout moves M towards +delta."""
    used = np.concatenate([r_plus[top], r_minus[top]])
    sigma_r = float(np.std(used))
    if sigma_r < SIGMA_R_FLOOR:
        return weights.copy(), sigma_r
    diff = r_plus[top] - r_minus[top]
    step = np.tensordot(diff, directions[top], axes=1)
    return weights + step_size / (len(top) * sigma_r) * step, sigma_r
