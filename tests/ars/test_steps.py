"""ARS math: the update against a hand-computed example, top-b ties, sigma_R = 0, the noise
table, state normalisation against numpy, and a linear-quadratic problem against Riccati."""

import numpy as np
import pytest

from arsquad.ars import algorithm, steps
from arsquad.ars.config import ArsConfig
from arsquad.ars.noise import NoiseTable
from arsquad.ars.normalizer import RunningStat, StatAccumulator


def test_update_equals_hand_computed_example():
    m = np.array([[1.0, 2.0]])
    d = np.array([[[1.0, 0.0]], [[0.0, 1.0]], [[1.0, 1.0]]])  # three directions
    r_plus = np.array([3.0, 1.0, 0.0])
    r_minus = np.array([1.0, 2.0, 0.5])
    top = steps.select_top_directions(r_plus, r_minus, 2)
    # max(r+, r-) = 3, 2, 0.5 -> directions 0 and 1
    assert list(top) == [0, 1]
    new, sigma = steps.update_step(m, d, r_plus, r_minus, top, step_size=0.5)
    used = np.array([3.0, 1.0, 1.0, 2.0])
    assert sigma == pytest.approx(np.std(used))  # sqrt(0.6875)
    # M + alpha/(b sigma) * [(3-1) d0 + (1-2) d1] = M + 0.5/(2 sigma) * [2, -1]
    expected = m + 0.5 / (2 * np.std(used)) * np.array([[2.0, -1.0]])
    np.testing.assert_allclose(new, expected, rtol=0, atol=1e-15)


def test_update_moves_towards_the_better_side():
    m = np.zeros((1, 1))
    d = np.array([[[1.0]]])
    new, _ = steps.update_step(m, d, np.array([1.0]), np.array([0.0]), np.array([0]), 0.1)
    assert new[0, 0] > 0
    new, _ = steps.update_step(m, d, np.array([0.0]), np.array([1.0]), np.array([0]), 0.1)
    assert new[0, 0] < 0


def test_top_b_keeps_exactly_b_directions_when_scores_tie():
    r_plus = np.array([1.0, 5.0, 5.0, 5.0, 0.0])
    r_minus = np.array([5.0, 0.0, 1.0, 2.0, 0.0])
    top = steps.select_top_directions(r_plus, r_minus, 2)
    assert list(top) == [0, 1]  # four directions share the score 5: the lowest indices win
    assert len(steps.select_top_directions(np.zeros(7), np.zeros(7), 3)) == 3
    with pytest.raises(ValueError):
        steps.select_top_directions(r_plus, r_minus, 6)


def test_sigma_r_zero_gives_no_step_and_no_division_by_zero():
    m = np.array([[0.5, -0.5]])
    d = np.ones((4, 1, 2))
    with np.errstate(all="raise"):
        new, sigma = steps.update_step(m, d, np.full(4, -3.0), np.full(4, -3.0), np.arange(4), 0.1)
    assert sigma == 0.0
    np.testing.assert_array_equal(new, m)


def test_perturbed_weights_layout():
    m = np.zeros((1, 2))
    d = np.array([[[1.0, 2.0]], [[3.0, 4.0]]])
    w = steps.perturbed_weights(m, d, 0.5)
    np.testing.assert_array_equal(w, [[[0.5, 1.0]], [[1.5, 2.0]], [[-0.5, -1.0]], [[-1.5, -2.0]]])


def test_noise_table_is_seeded_and_directions_are_slices():
    a, b, c = NoiseTable(7, 10_000), NoiseTable(7, 10_000), NoiseTable(8, 10_000)
    np.testing.assert_array_equal(a.noise, b.noise)
    assert not np.array_equal(a.noise, c.noise)
    assert abs(a.noise.mean()) < 0.05 and abs(a.noise.std() - 1) < 0.05
    d = a.directions(np.array([5, 100]), (2, 3))
    np.testing.assert_array_equal(d[0].ravel(), a.noise[5:11])
    np.testing.assert_array_equal(d[1].ravel(), a.noise[100:106])
    offsets = a.sample_offsets(np.random.default_rng(0), 1000, 52)
    assert offsets.min() >= 0 and offsets.max() <= 10_000 - 52


def test_noise_table_drawn_on_a_thread_is_the_same_table_and_pickles_as_its_array():
    import pickle

    eager, background = NoiseTable(7, 200_000), NoiseTable(7, 200_000, background=True)
    np.testing.assert_array_equal(background.noise, eager.noise)
    assert not background.noise.flags.writeable
    copy = pickle.loads(pickle.dumps(NoiseTable(7, 200_000, background=True)))
    assert copy.seed == 7 and copy.size == 200_000
    np.testing.assert_array_equal(copy.noise, eager.noise)


def test_normalisation_matches_numpy_over_the_same_states():
    rng = np.random.default_rng(1)
    batches = [rng.normal(loc=[5.0, -2.0, 1e3], scale=[0.1, 3.0, 50.0], size=(n, 3)) for n in (1, 7, 300, 45)]
    stat = RunningStat.empty(3)
    for b in batches[:2]:
        stat = stat.merge(RunningStat.of(b))
    acc = StatAccumulator(3)
    for b in batches[2:]:
        acc.add(b)
    stat = stat.merge(acc.stat())
    allx = np.concatenate(batches)
    assert stat.count == len(allx)
    np.testing.assert_allclose(stat.mean, allx.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(stat.std, allx.std(axis=0), rtol=1e-9)
    empty = RunningStat.empty(3)
    np.testing.assert_array_equal(empty.std, np.ones(3))  # identity before any state


class LinearQuadraticBackend:
    """x+ = A x + B u from fixed starts, return = -sum(x'Qx + u'Ru): a problem Riccati solves."""

    def __init__(self, a, b, q, r, starts, horizon):
        self.a, self.b, self.q, self.r, self.x0, self.horizon = a, b, q, r, starts, horizon

    def cost(self, k: np.ndarray) -> float:
        return -float(self.evaluate(k[None], np.zeros(k.shape[1]), np.ones(k.shape[1]), None)[0][0])

    def evaluate(self, weights, mean, inv_std, rng):
        n_pol, n_start = weights.shape[0], self.x0.shape[0]
        x = np.tile(self.x0, (n_pol, 1, 1))  # (P, S, n)
        total = np.zeros(n_pol)
        seen = []
        for _ in range(self.horizon):
            seen.append(x.reshape(-1, x.shape[-1]))
            u = np.einsum("pij,psj->psi", weights, (x - mean) * inv_std)
            total -= np.einsum("psi,ij,psj->p", x, self.q, x) + np.einsum("psi,ij,psj->p", u, self.r, u)
            x = x @ self.a.T + u @ self.b.T
        steps_ = np.full(n_pol, self.horizon * n_start)
        return total / n_start, steps_, RunningStat.of(np.concatenate(seen))


@pytest.mark.parametrize("variant", ["V1", "V1-t"])
def test_ars_reaches_the_riccati_optimal_cost_on_a_linear_quadratic_problem(variant):
    """V1 on raw states: on an unbounded linear system the perturbed rollouts that diverge would
    dominate V2's state statistics, so V2 is exercised on the quadrotor instead."""
    dt = 0.1
    a = np.array([[1.0, dt], [0.0, 1.0]])  # a double integrator
    b = np.array([[0.5 * dt * dt], [dt]])
    q = np.diag([1.0, 0.1])
    r = np.array([[0.1]])
    p = q.copy()
    for _ in range(2000):  # discrete algebraic Riccati equation by fixed-point iteration
        k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a - b @ k)
    k_opt = -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    starts = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.5], [0.5, -1.0]])
    backend = LinearQuadraticBackend(a, b, q, r, starts, horizon=200)
    optimal = backend.cost(k_opt)
    assert optimal < backend.cost(0.9 * k_opt) and optimal < backend.cost(1.1 * k_opt)
    cfg = ArsConfig(variant=variant, iterations=300, n_directions=8, top_directions=4,
                    step_size=0.05, noise=0.05, noise_table_size=100_000)  # fmt: skip
    table = NoiseTable(0, cfg.noise_table_size)
    state = algorithm.initial_state((1, 2), seed=0)
    for _ in range(cfg.iterations):
        state, _ = algorithm.iterate(state, cfg, table, backend)
    mean, std = state.normalisation(cfg)
    # the learned policy u = M diag(1/std) (x - mean), as a gain on x (mean ~ 0 here)
    k_learned = state.weights / std
    learned = backend.evaluate(state.weights[None], mean, 1 / std, None)[0][0]
    assert -learned <= 1.05 * optimal, (k_learned, k_opt)
