"""Action latency (task.action_delay_s): the command of control step t reaches the vehicle d physics
steps later; checked against a plain loop over dynamics.step with the commands shifted by d."""

import numpy as np
import pytest

from arsquad.config import ConfigError
from arsquad.sim import control as ctl
from arsquad.sim import dynamics
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks import core, episode, rollout
from arsquad.tasks.config import load_task
from arsquad.tasks.episode import EpisodeSpec


def _spec(vehicle="x500", control="motors", **task):
    return EpisodeSpec(load_vehicle(vehicle), load_task("hover", runtime_s=0.4, **task), control)


def _actions(spec, n_steps, n_envs, seed=0):
    rng = np.random.default_rng(seed)
    return spec.hover_action + rng.uniform(-0.2, 0.2, (n_steps, n_envs, 4))


def _shifted_loop(spec, state, actions, delay):
    """Reference: one dynamics.step per physics step, the command applied at physics step g being
    that of control step (g - delay) // k, the hover command before the first."""
    k = spec.physics_steps_per_control
    hover = ctl.action_to_command(spec.hover_action[None], spec.params, spec.control)
    commands = [ctl.action_to_command(a[None], spec.params, spec.control) for a in actions]
    states = []
    s = state[None].copy()
    for g in range(len(actions) * k):
        src = (g - delay) // k
        s = dynamics.step(s, commands[src] if src >= 0 else hover, spec.params, spec.control, n_steps=1)
        if (g + 1) % k == 0:
            states.append(s[0].copy())
    return np.array(states)


def _run(spec, state, delays, actions):
    """Step episodes through episode.step: states (n, steps, S.SIZE) and rewards (steps, n)."""
    eps, _ = episode.start(spec, state, delays)
    states, rewards = [], []
    for a in actions:
        r = episode.step(spec, eps, a)
        eps = r.episodes
        states.append(eps.state)
        rewards.append(r.reward)
    return np.stack(states, axis=1), np.array(rewards)


@pytest.mark.parametrize("control", ["motors", "ctbr"])
def test_delay_equals_plain_loop_with_commands_shifted(control):
    spec = _spec(control=control, action_delay_s=(0.0, 0.05), randomize_init=True)
    k = spec.physics_steps_per_control
    delays = np.array([0, 1, k - 1, k, k + 3, 2 * k + 1, spec.max_delay_steps])
    n = len(delays)
    state = core.initial_state(spec.task, spec.params, np.random.default_rng(3), n)
    actions = _actions(spec, 12, n)
    got, _ = _run(spec, state, delays, actions)
    for i, d in enumerate(delays):
        np.testing.assert_array_equal(got[i], _shifted_loop(spec, state[i], actions[:, i], int(d)), err_msg=f"delay {d}")


def test_zero_delay_is_bit_identical_to_no_delay():
    plain = _spec(randomize_init=True)
    zero = _spec(randomize_init=True, action_delay_s=(0.0, 0.0))
    ranged = _spec(randomize_init=True, action_delay_s=(0.0, 0.04))
    actions = _actions(plain, 10, 5)
    state = core.initial_state(plain.task, plain.params, np.random.default_rng(1), 5)
    results = []
    for spec, delays in ((plain, None), (zero, None), (ranged, np.zeros(5, dtype=int))):
        results.append(_run(spec, state, delays, actions))
    for state, rewards in results[1:]:
        np.testing.assert_array_equal(state, results[0][0])
        np.testing.assert_array_equal(rewards, results[0][1])
    # and a task without a delay range draws the very starts it drew before delays existed
    np.testing.assert_array_equal(
        core.sample_init_noise(zero.task, np.random.default_rng(7), 4)[:, : core.START_NOISE_SIZE],
        np.random.default_rng(7).uniform(-1.0, 1.0, (4, core.START_NOISE_SIZE)),
    )


def test_delays_are_uniform_over_the_range_rounded_to_physics_steps_and_seeded():
    spec = _spec(action_delay_s=(0.004, 0.03))
    dt = spec.params.physics_dt_s
    eps_a, _ = episode.reset(spec, np.random.default_rng(5), 4000)
    eps_b, _ = episode.reset(spec, np.random.default_rng(5), 4000)
    np.testing.assert_array_equal(eps_a.delay_steps, eps_b.delay_steps)
    d = eps_a.delay_steps
    assert d.min() == round(0.004 / dt) and d.max() == round(0.03 / dt)
    assert abs(d.mean() * dt - 0.017) < 0.001  # the mean of U(0.004, 0.03), to rounding
    # each env of a batch draws what it would draw alone from the same generator state
    rng = np.random.default_rng(9)
    alone = [episode.reset(spec, rng, 1)[0].delay_steps[0] for _ in range(5)]
    np.testing.assert_array_equal(alone, episode.reset(spec, np.random.default_rng(9), 5)[0].delay_steps)
    # a fixed delay draws nothing
    fixed = _spec(action_delay_s=(0.01, 0.01))
    assert set(episode.reset(fixed, None, 3)[0].delay_steps) == {round(0.01 / dt)}


def test_seeded_rollouts_with_delay_are_deterministic_and_delay_changes_them():
    spec = _spec(action_delay_s=(0.0, 0.04), randomize_init=True)

    def run(s):
        eps, obs = episode.reset(s, np.random.default_rng(11), 8)
        policy = rollout.constant_policy(s.hover_action + 0.05)
        return rollout.rollout(s, policy, eps, obs).returns

    np.testing.assert_array_equal(run(spec), run(spec))
    assert not np.array_equal(run(spec), run(_spec(randomize_init=True)))


def test_delay_reaches_the_task_from_training_config_overrides_and_gym_envs():
    import gymnasium as gym

    import arsquad  # noqa: F401
    from arsquad.ars.config import TrainConfig
    from arsquad.ars.trainer import build_spec

    cfg = TrainConfig(name="t", task_overrides={"action_delay_s": [0.0, 0.02]})
    assert build_spec(cfg).task.action_delay_s == (0.0, 0.02)
    env = gym.make("arsquad/Hover-v0", vehicle="x500", action_delay_s=(0.01, 0.01))
    env.reset(seed=0)
    assert env.unwrapped._episodes.delay_steps[0] == round(0.01 / env.unwrapped.spec_.params.physics_dt_s)
    venv = gym.make_vec("arsquad/Hover-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        vehicle="x500", action_delay_s=(0.0, 0.04))  # fmt: skip
    venv.reset(seed=0)
    for _ in range(3):
        venv.step(venv.hover_action)
    assert venv._episodes.delay_steps.shape == (3,)


@pytest.mark.parametrize(
    "value, message",
    [
        ((-0.01, 0.02), "action_delay_s: must be >= 0"),
        ((0.03, 0.02), "action_delay_s: min 0.03 s must be <= max 0.02 s"),
        ((0.0, 9.0), "action_delay_s: max 9.0 s must be below runtime_s"),
        ((0.0, float("nan")), "action_delay_s[1]: must be finite"),
    ],
)
def test_bad_delays_are_one_line_errors_naming_the_key(value, message):
    with pytest.raises(ConfigError) as e:
        load_task("hover", action_delay_s=value)
    assert message in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="action_delay_s"):
        load_task("hover", action_delay_s=[0.01])


def test_eval_flies_a_policy_with_the_delay_it_was_trained_with():
    import dataclasses

    from arsquad.ars import evaluate
    from arsquad.ars import policy as policy_io

    shipped = policy_io.load("policies/hover-x500-motors.yaml")
    trained = dataclasses.replace(shipped, provenance={**shipped.provenance, "task_overrides": {"action_delay_s": [0.0, 0.06]}})
    spec = evaluate.policy_spec(trained, randomize=True)
    assert spec.task.action_delay_s == (0.0, 0.06) and spec.task.randomize_init
    delayed = evaluate.evaluate(spec, trained, 6, seed=0).result
    again = evaluate.evaluate(spec, trained, 6, seed=0).result
    plain = evaluate.evaluate(evaluate.policy_spec(shipped, randomize=True), shipped, 6, seed=0).result
    np.testing.assert_array_equal(delayed.returns, again.returns)
    assert not np.array_equal(delayed.returns, plain.returns)
