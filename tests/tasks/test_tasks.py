"""Task definitions: rewards against hand-worked values, termination, success criteria."""

import numpy as np
import pytest

from arsquad.config import ConfigError
from arsquad.sim.dynamics import make_state
from arsquad.sim.layout import S
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks import core, episode, rollout
from arsquad.tasks.config import load_task
from arsquad.tasks.core import O


def _states(positions):
    return make_state(len(positions), position_enu_m=np.asarray(positions, dtype=float))


def test_hover_reward_is_paper_eq2_and_udacity_variant():
    task = load_task("hover")
    s = _states([[1.0, -2.0, 10.5], [0, 0, 10]])
    mem = core.initial_memory(task, s)
    r, _ = core.step_reward(task, s, mem, np.zeros(2, dtype=bool))
    np.testing.assert_allclose(r, [-(1 + 2 + 0.5), 0.0])
    task_u = load_task("hover", reward="udacity")
    r, _ = core.step_reward(task_u, s, mem, np.zeros(2, dtype=bool))
    np.testing.assert_allclose(r, [1 - 0.3 * 3.5, 1.0])


def test_early_end_costs_the_worst_step_reward_for_every_remaining_step():
    task = load_task("hover", runtime_s=1.0)  # 50 steps
    # the farthest corner of the box from (0, 0, 10): 150 + 150 + 290 m
    assert task.max_distance_l1_m == 590.0
    s = _states([[0, 0, 7.0]])
    mem = core.initial_memory(task, s)  # step 0 -> this is step 1, 49 remain
    r, _ = core.step_reward(task, s, mem, np.array([True]))
    assert r[0] == pytest.approx(-3.0 - 49 * 590.0)
    # staying put at 3 m for the remaining 49 steps instead would have earned more
    assert r[0] < -3.0 * 50
    r_off, _ = core.step_reward(load_task("hover", runtime_s=1.0, penalize_early_end=False), s, mem, np.array([True]))
    assert r_off[0] == pytest.approx(-3.0)


def test_takeoff_reward_closing_opening_and_one_crossing_bonus():
    task = load_task("takeoff")
    tor = task.takeoff
    s0 = _states([[0, 0, 10.0]])
    mem = core.initial_memory(task, s0)
    # climbing: height error shrinks 140 -> 139
    r, mem = core.step_reward(task, _states([[0, 0, 11.0]]), mem, np.array([False]))
    assert r[0] == pytest.approx(tor.closing_reward - tor.distance_weight * 139)
    # sinking: error grows
    r, mem = core.step_reward(task, _states([[0, 0, 10.5]]), mem, np.array([False]))
    assert r[0] == pytest.approx(-tor.opening_penalty - tor.distance_weight * 139.5)
    # crossing 150 m: closing and the bonus, once
    r, mem = core.step_reward(task, _states([[0, 0, 150.2]]), mem, np.array([False]))
    assert r[0] == pytest.approx(tor.closing_reward + tor.crossing_bonus - tor.distance_weight * 0.2)
    r, mem = core.step_reward(task, _states([[0, 0, 150.1]]), mem, np.array([False]))
    assert r[0] == pytest.approx(tor.closing_reward - tor.distance_weight * 0.1)
    # holding still (a change within the deadband) is neither closing nor opening; the hold
    # bonus (0 in the paper's task) pays per step within hold_radius_m
    held = load_task("takeoff", takeoff={"hold_bonus": 2.0, "crossing_bonus": 0.0})
    r_held, _ = core.step_reward(held, _states([[0, 0, 150.5]]), core.initial_memory(held, _states([[0, 0, 150.5]])), np.array([False]))
    assert r_held[0] == pytest.approx(2.0 - held.takeoff.distance_weight * 0.5)
    r, mem = core.step_reward(task, _states([[0, 0, 150.1 - tor.deadband_m / 2]]), mem, np.array([False]))
    assert r[0] == pytest.approx(-tor.distance_weight * (0.1 - tor.deadband_m / 2))


def test_observation_layout():
    task = load_task("hover")
    q = np.array([-0.5, 0.5, 0.5, 0.5])  # w < 0: the observation uses the w >= 0 twin
    s = make_state(1, (1, 2, 13), (0.1, 0.2, 0.3), q, (0.4, 0.5, 0.6))
    obs = core.observation(task, s)[0]
    np.testing.assert_allclose(obs[O.POS_ERR], [1, 2, 3])
    np.testing.assert_allclose(obs[O.VEL], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(obs[O.QUAT], -q)
    np.testing.assert_allclose(obs[O.RATES], [0.4, 0.5, 0.6])
    assert len(O.NAMES) == O.SIZE


def test_termination_by_bounds_and_crash():
    task = load_task("hover")
    s = _states([[0, 0, 10], [151, 0, 10], [0, 0, 0.0], [0, 0, 301]])
    s[0, S.CRASHED] = 1.0
    crashed, out = core.termination(task, s)
    np.testing.assert_array_equal(crashed, [True, False, False, False])
    np.testing.assert_array_equal(out, [False, True, True, True])


def test_randomised_starts_within_the_stated_ranges():
    task = load_task("hover", randomize_init=True)
    params = load_vehicle("x500")
    s = core.initial_state(task, params, np.random.default_rng(0), 2000)
    d = s[:, S.POS] - np.array(task.start_position_enu_m)
    assert np.abs(d).max() <= 0.5 and np.abs(d).max() > 0.45
    assert np.abs(s[:, S.VEL]).max() <= 0.5
    assert np.abs(s[:, S.RATES]).max() <= 0.5
    from arsquad.sim.frames import euler_from_quat

    e = np.degrees(euler_from_quat(s[:, S.QUAT]))
    assert np.abs(e[:, :2]).max() <= 10 + 1e-9 and np.abs(e[:, :2]).max() > 9
    assert np.abs(e[:, 2]).max() <= 30 + 1e-9 and np.abs(e[:, 2]).max() > 28


def test_hover_success_criterion_rms_over_second_half():
    """A vehicle held 0.09 m off target in the second half succeeds; 0.11 m fails."""
    task = load_task("hover", runtime_s=0.2)  # 10 steps
    for offset, expect in ((0.09, True), (0.11, False)):
        s = _states([[0, 0, 10.0]])
        mem = core.initial_memory(task, s)
        for k in range(10):
            z = 10.0 + (5.0 if k < 5 else offset)  # the first half does not count
            st = _states([[0, 0, z]])
            _, mem = core.step_reward(task, st, mem, np.array([False]))
        assert mem.sq_error_count[0] == 5
        assert core.success(task, st, mem, np.array([False]))[0] == expect
        assert not core.success(task, st, mem, np.array([True]))[0]  # a failed episode never succeeds


def test_takeoff_success_needs_final_error_and_window():
    task = load_task("takeoff", runtime_s=4.0, takeoff_window_s=2.0)  # 200 steps, window 100
    def run(height_fn):
        s = _states([[0, 0, 10.0]])
        mem = core.initial_memory(task, s)
        for k in range(task.max_steps):
            st = _states([[0, 0, height_fn(k)]])
            _, mem = core.step_reward(task, st, mem, np.array([False]))
        return core.success(task, st, mem, np.array([False]))[0]
    assert run(lambda k: 150.5)
    assert not run(lambda k: 151.5)  # final error 1.5 m > 1 m
    assert not run(lambda k: 152.5 if k == 150 else 150.0)  # 2.5 m inside the final 2 s
    assert run(lambda k: 140.0 if k < 100 else 150.0)  # before the window it does not count


def test_rollout_stops_finished_episodes_and_records():
    spec = episode.EpisodeSpec(load_vehicle("x500"), load_task("hover", runtime_s=3.0), "motors")
    eps, obs = episode.reset(spec, None, 3)
    hover = spec.hover_action
    def policy(o, idx):
        a = np.repeat(hover[None], len(idx), axis=0)
        a[idx == 1] = -1.0  # env 1 cuts its motors: falls 10 m in about 1.6 s, crashes
        return a
    res = rollout.rollout(spec, policy, eps, obs, record=(0, 1))
    assert res.steps[0] == 150 and res.success[0] and res.returns[0] == pytest.approx(0.0, abs=1e-9)
    assert res.crashed[1] and res.steps[1] < 100 and not res.success[1]
    tr = res.traces[1]
    assert len(tr) == res.steps[1] + 1 and np.isnan(tr.reward[0])
    assert tr.total_reward == pytest.approx(res.returns[1])


def test_bad_task_overrides_are_one_line_errors():
    with pytest.raises(ConfigError, match="runtime_s: must be > 0"):
        load_task("hover", runtime_s=-1.0)
    with pytest.raises(ConfigError, match="reward: must be one of"):
        load_task("hover", reward="l2")
    with pytest.raises(ConfigError, match="target_position_enu_m: must lie inside the bounds"):
        load_task("hover", target_position_enu_m=(0, 0, 500))
    with pytest.raises(ConfigError, match="no such task"):
        load_task("hoverr")
