"""A lossy link in pure simulation (task.action_loss, task.observation_loss): a lost observation
is the previous one received again, a lost command leaves the vehicle on the last one it got;
the loss rates are what was asked, the keys are strict and off by default.
(The fused rollout, the step-by-step path and the vector env agree: tests/ars/test_fused.py,
tests/envs/test_envs.py.)"""

import numpy as np
import pytest

from arsquad.config import ConfigError
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks import core, episode
from arsquad.tasks.config import load_task
from arsquad.tasks.episode import EpisodeSpec


def _spec(control="motors", **task):
    return EpisodeSpec(load_vehicle("x500"), load_task("hover", runtime_s=1.0, randomize_init=True, **task), control)


@pytest.mark.parametrize("key", ["action_loss", "observation_loss"])
@pytest.mark.parametrize("value", [-0.1, 0.95, float("nan")])
def test_bad_loss_is_a_one_line_error_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=rf"{key}: must (lie in \[0, 0.9\]|be finite)"):
        load_task("hover", **{key: value})


def test_no_loss_by_default_draws_nothing_more():
    plain, lossless = load_task("hover"), load_task("hover", action_loss=0.0, observation_loss=0.0)
    assert not plain.randomizes_world and not lossless.randomizes_world
    np.testing.assert_array_equal(plain.kernel_array, lossless.kernel_array)
    assert _spec().command_queue_size == 0 and _spec(action_loss=0.1).command_queue_size == 1


def _walk(spec, n, steps, seed=0):
    """Step n episodes with actions that change every step; (true observations, seen ones)."""
    eps, first = episode.reset(spec, np.random.default_rng(seed), n)
    rng = np.random.default_rng(seed + 1)
    true, seen = [core.observation(spec.task, eps.state)], [first]
    for _ in range(steps):
        a = spec.hover_action[None] + rng.uniform(-0.05, 0.05, (n, 4))
        r = episode.step(spec, eps, a)
        eps = r.episodes
        true.append(r.true_obs)
        seen.append(r.obs)
    return np.array(true), np.array(seen)


def test_a_lost_observation_is_the_previous_one_received():
    p = 0.3
    true, seen = _walk(_spec(observation_loss=p), 200, 40)
    fresh = np.all(seen[1:] == true[1:], axis=2)
    held = np.all(seen[1:] == seen[:-1], axis=2)
    assert np.all(fresh | held)  # every observation seen is the new one or the last one again
    lost = ~fresh
    n = lost.size
    assert abs(lost.sum() - p * n) < 5 * np.sqrt(n * p * (1 - p))
    # the observations themselves keep changing: a held one is a real repeat, not a still vehicle
    assert not np.any(np.all(true[1:] == true[:-1], axis=2))


def test_a_lost_command_leaves_the_vehicle_on_the_last_one():
    """First step: the last command received is the hover command (what the queue holds before
    the first), so an episode whose command was lost flies exactly as one sent the hover action;
    that happens to a fraction p of them. Then, every step: each episode flies either its new
    command or exactly the one it flew before (checked against one-step replays)."""
    p, n = 0.4, 400
    lossy, clean = _spec(action_loss=p), _spec()
    noise = core.sample_init_noise(lossy.task, np.random.default_rng(5), n)
    eps, _ = episode.start_from_noise(lossy, noise)
    rng = np.random.default_rng(6)
    applied = np.repeat(clean.hover_action[None], n, axis=0)  # the action each episode flies
    lost_total = 0
    for _ in range(8):
        a = clean.hover_action[None] + rng.uniform(-0.2, 0.2, (n, 4))
        after = episode.step(lossy, eps, a).episodes.state
        # replay one step without loss from the same state, with the new and with the kept action
        start = episode.start(clean, eps.state.copy())[0]
        new_state = episode.step(clean, start, a).episodes.state
        kept_state = episode.step(clean, start, applied).episodes.state
        took_new = np.all(after == new_state, axis=1)
        kept = np.all(after == kept_state, axis=1)
        assert np.all(took_new ^ kept)  # one or the other, exactly
        lost_total += kept.sum()
        applied = np.where(kept[:, None], applied, a)
        eps = episode.step(lossy, eps, a).episodes
    m = 8 * n
    assert abs(lost_total - p * m) < 5 * np.sqrt(m * p * (1 - p))
