"""The fused rollout (one compiled call per batch) against a plain step-by-step loop over
dynamics.step and the task functions: the same returns, steps, outcomes and state statistics,
bit for bit; threads do not change them."""

import numpy as np
import pytest

from arsquad.ars import fused
from arsquad.ars.normalizer import StatAccumulator
from arsquad.ars.policy import inverse_std, linear_actions
from arsquad.sim import control as ctl
from arsquad.sim import dynamics
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks import core, episode, kernels
from arsquad.tasks.config import load_task
from arsquad.sim.layout import P
from arsquad.tasks.core import O, W
from arsquad.tasks.episode import EpisodeSpec


def _plain_loop(spec, state, delays, weights, policy_of, offset, mean, inv_std, world=None):
    """Reference: each episode alone, physics one dynamics.step per physics step with the
    command of step (g - delay) // k, then the task functions of tasks.core. With a world (no
    gusts, no observation noise): each episode's own parameter row with its constant wind, and
    the policy acting on the observation of its observation delay ago."""
    k = spec.physics_steps_per_control
    task = spec.task
    hover = ctl.action_to_command(spec.hover_action[None], spec.params, spec.control)
    out = {key: [] for key in ("returns", "steps", "success", "crashed", "out", "rms", "final")}
    seen = {}  # control step -> observations acted on, in batch order
    for e in range(len(state)):
        s = state[e : e + 1].copy()
        memory = core.initial_memory(spec.task, s)
        commands, total, g = [], 0.0, 0
        rows, history, lag = None, [], 0
        if world is not None:
            rows = world.params[e : e + 1].copy()
            rows[:, P.WIND] = world.world[e, W.WIND_MEAN0 : W.WIND_MEAN0 + 3]
            lag = int(world.world[e, W.OBS_DELAY])
            rng = world.rng[e : e + 1].copy()  # the episode's generator, for the loss draws
        for t in range(spec.task.max_steps):
            obs = core.observation(spec.task, s)
            # a lost observation: the previous one received again (the start's is never lost here:
            # the reset's own draw already decided it; 2 s tasks do not start in a loss)
            if t > 0 and task.observation_loss > 0 and lost_obs:
                obs = history[-1]
            history.append(obs)
            obs = history[max(t - lag, 0)]
            seen.setdefault(t, []).append(obs[0])
            action = linear_actions(weights[policy_of[e]], offset, mean, inv_std, obs)
            command = ctl.action_to_command(action, spec.params, spec.control)
            # a lost command: the vehicle keeps the last one it received (hover before the first)
            if task.action_loss > 0 and kernels.uniform_row(rng, 0) < task.action_loss:
                command = commands[-1] if commands else hover
            commands.append(command)
            for _ in range(k):
                src = (g - delays[e]) // k
                s = dynamics.step(s, commands[src] if src >= 0 else hover, spec.params, spec.control, param_rows=rows)
                g += 1
            if task.observation_loss > 0:
                lost_obs = kernels.uniform_row(rng, 0) < task.observation_loss
            crashed, oob = core.termination(spec.task, s)
            failed = crashed | oob
            reward, memory = core.step_reward(spec.task, s, memory, failed)
            total += reward[0]
            if failed[0] or core.truncation(spec.task, memory)[0]:
                break
        out["returns"].append(total)
        out["steps"].append(memory.step[0])
        out["success"].append(core.success(spec.task, s, memory, failed)[0])
        out["crashed"].append(crashed[0])
        out["out"].append(oob[0])
        out["rms"].append(core.rms_error_second_half_m(memory)[0])
        out["final"].append(np.linalg.norm(core.observation(spec.task, s)[:, O.POS_ERR], axis=1)[0])
    acc = StatAccumulator(O.SIZE)
    for t in sorted(seen):
        acc.add(np.array(seen[t]))
    return {key: np.array(v) for key, v in out.items()}, acc


def _case(task, vehicle, control, delay_s, n=12, seed=0, **world):
    # hover: a narrow box, so that some episodes end early (out of bounds)
    box = {"bounds_min_enu_m": (-150.0, -150.0, 9.4), "bounds_max_enu_m": (150.0, 150.0, 10.6)}
    extra = {"runtime_s": 1.0, **box} if task == "hover" else {"runtime_s": 2.5}
    task_cfg = load_task(task, randomize_init=True, action_delay_s=delay_s, **extra, **world)
    spec = EpisodeSpec(load_vehicle(vehicle), task_cfg, control)
    eps, _ = episode.reset(spec, np.random.default_rng(seed), n)
    rng = np.random.default_rng(seed + 1)
    weights = rng.normal(0.0, 0.3, (n // 2, 4, O.SIZE))  # some policies crash, some hold
    policy_of = np.repeat(np.arange(n // 2), 2)
    mean = rng.normal(0.0, 0.1, O.SIZE)
    inv_std = inverse_std(rng.uniform(0.5, 2.0, O.SIZE))
    return spec, eps, weights, policy_of, spec.hover_action, mean, inv_std


@pytest.mark.parametrize(
    "task, vehicle, control, delay_s",
    [
        ("hover", "x500", "motors", (0.0, 0.0)),
        ("hover", "x500", "ctbr", (0.0, 0.05)),
        ("hover", "udacity", "motors", (0.01, 0.03)),
        ("takeoff", "udacity", "motors", (0.0, 0.0)),
    ],
)
def test_fused_rollout_equals_plain_step_by_step_loop(task, vehicle, control, delay_s):
    spec, eps, weights, policy_of, offset, mean, inv_std = _case(task, vehicle, control, delay_s)
    got, seen = fused.rollout_linear(spec, eps, weights, offset, mean, inv_std, policy_of, keep_observations=True)
    want, acc = _plain_loop(spec, eps.state, eps.delay_steps, weights, policy_of, offset, mean, inv_std)
    assert 0 < want["success"].sum() or want["crashed"].any() or want["out"].any() or want["steps"].min() > 0
    np.testing.assert_array_equal(got.returns, want["returns"])
    np.testing.assert_array_equal(got.steps, want["steps"])
    np.testing.assert_array_equal(got.success, want["success"])
    np.testing.assert_array_equal(got.crashed, want["crashed"])
    np.testing.assert_array_equal(got.out_of_bounds, want["out"])
    np.testing.assert_array_equal(got.rms_error_second_half_m, want["rms"])
    np.testing.assert_array_equal(got.final_position_error_m, want["final"])
    stat, ref = fused.state_statistics(seen, got.steps).stat(), acc.stat()
    assert stat.count == ref.count
    np.testing.assert_array_equal(stat.mean, ref.mean)
    np.testing.assert_array_equal(stat.m2, ref.m2)


def test_episode_lengths_differ_in_the_reference_cases():
    """The comparison above covers early ends as well as full-length episodes."""
    spec, eps, weights, policy_of, offset, mean, inv_std = _case("hover", "x500", "motors", (0.0, 0.0))
    r, _ = fused.rollout_linear(spec, eps, weights, offset, mean, inv_std, policy_of)
    assert r.steps.min() < spec.task.max_steps == r.steps.max()


def test_threads_do_not_change_the_results(monkeypatch):
    spec, eps, weights, policy_of, offset, mean, inv_std = _case("hover", "x500", "ctbr", (0.0, 0.04), n=80, seed=3)
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")
    one, seen_one = fused.rollout_linear(spec, eps, weights, offset, mean, inv_std, policy_of, keep_observations=True)
    monkeypatch.setenv("NUMBA_NUM_THREADS", "2")
    two, seen_two = fused.rollout_linear(spec, eps, weights, offset, mean, inv_std, policy_of, keep_observations=True)
    for field in ("returns", "steps", "success", "rms_error_second_half_m"):
        np.testing.assert_array_equal(getattr(one, field), getattr(two, field))
    acted = np.arange(spec.task.max_steps) < one.steps[:, None]  # rows past an episode's end are unused
    np.testing.assert_array_equal(seen_one[acted], seen_two[acted])


def test_non_finite_actions_are_a_value_error():
    spec, eps, weights, policy_of, offset, mean, inv_std = _case("hover", "x500", "motors", (0.0, 0.0), n=4)
    weights[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        fused.rollout_linear(spec, eps, weights, offset, mean, inv_std, policy_of)


def test_fused_traces_equal_the_step_by_step_tracer():
    from arsquad.tasks import rollout

    spec, eps, weights, policy_of, offset, mean, inv_std = _case("hover", "x500", "ctbr", (0.0, 0.03))
    record = (0, 5, 11)
    got, _ = fused.rollout_linear(spec, eps, weights, offset, mean, inv_std, policy_of, record=record)
    obs = core.observation(spec.task, eps.state)
    want = rollout.rollout(
        spec, lambda o, idx: linear_actions(weights[policy_of[idx]], offset, mean, inv_std, o), eps, obs, record=record
    )
    assert set(got.traces) == set(record)
    for i in record:
        for name, value in want.traces[i].__dict__.items():
            np.testing.assert_array_equal(getattr(got.traces[i], name), value, err_msg=f"episode {i}: {name}")


# a randomised world without gusts or observation noise: the plain loop can follow it
WORLD = {
    "observation_delay_s": (0.0, 0.06),
    "domain_randomization": {"mass_rel": 0.2, "inertia_rel": 0.2, "thrust_rel": 0.1, "motor_tau_rel": 0.3,
                             "wind_speed_m_s": (0.0, 6.0)},
}  # fmt: skip
# and everything: the step-by-step path (tasks.episode.step) and the vector env must follow it
ROBUST = {
    **WORLD,
    "observation_noise": {"position_m": 0.02, "velocity_m_s": 0.05, "attitude_rad": 0.01, "body_rates_rad_s": 0.05},
    "domain_randomization": {**WORLD["domain_randomization"], "gust_std_m_s": 1.0, "gust_tau_s": 1.0},
}


# a lossy link (task keys action_loss, observation_loss): the plain loop draws from each
# episode's generator in the kernels' order (the command's loss, then the observation's)
LOSSY = {**WORLD, "action_loss": 0.3, "observation_loss": 0.3}


@pytest.mark.parametrize("control, world", [("motors", WORLD), ("ctbr", WORLD), ("motors", LOSSY), ("ctbr", LOSSY)])
def test_fused_rollout_equals_plain_loop_in_a_randomised_world(control, world):
    spec, eps, weights, policy_of, offset, mean, inv_std = _case("hover", "x500", control, (0.0, 0.04), n=16, **world)
    assert len(set(eps.world.world[:, W.OBS_DELAY])) > 1 and len(set(eps.world.params[:, P.MASS])) == 16
    got, seen = fused.rollout_linear(spec, eps, weights, offset, mean, inv_std, policy_of, keep_observations=True)
    want, acc = _plain_loop(spec, eps.state, eps.delay_steps, weights, policy_of, offset, mean, inv_std, eps.world)
    for key, field in (("returns", "returns"), ("steps", "steps"), ("success", "success"), ("crashed", "crashed"),
                       ("out", "out_of_bounds"), ("rms", "rms_error_second_half_m"), ("final", "final_position_error_m")):  # fmt: skip
        np.testing.assert_array_equal(getattr(got, field), want[key], err_msg=key)
    stat, ref = fused.state_statistics(seen, got.steps).stat(), acc.stat()
    np.testing.assert_array_equal(stat.mean, ref.mean)
    # the world matters: the nominal world gives other returns
    nominal, _ = fused.rollout_linear(spec, episode.start(spec, eps.state, eps.delay_steps)[0], weights, offset, mean,
                                      inv_std, policy_of)  # fmt: skip
    assert not np.array_equal(nominal.returns, got.returns)


@pytest.mark.parametrize("control, world", [("motors", ROBUST), ("ctbr", ROBUST),
                                            ("motors", {**ROBUST, "action_loss": 0.2, "observation_loss": 0.2})])
def test_fused_rollout_equals_step_by_step_with_noise_and_gusts(control, world):
    """(tests/envs: the vector env equals single envs, which step through tasks.episode.step.)"""
    from arsquad.tasks import rollout

    spec, eps, weights, policy_of, offset, mean, inv_std = _case("hover", "x500", control, (0.0, 0.04), n=12, **world)
    record = tuple(range(12))
    got, seen = fused.rollout_linear(spec, eps, weights, offset, mean, inv_std, policy_of, keep_observations=True,
                                     record=record)  # fmt: skip
    observed = {}

    def observe(obs, idx):
        for o, i in zip(obs, idx):
            observed.setdefault(int(i), []).append(o.copy())

    policy = lambda o, idx: linear_actions(weights[policy_of[idx]], offset, mean, inv_std, o)  # noqa: E731
    want = rollout.rollout(spec, policy, eps, eps.sensed.copy(), record=record, observer=observe)
    for field in ("returns", "steps", "success", "crashed", "out_of_bounds", "rms_error_second_half_m",
                  "final_position_error_m"):  # fmt: skip
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
    for i in record:
        np.testing.assert_array_equal(seen[i, : got.steps[i]], np.array(observed[i]), err_msg=f"episode {i}")
        np.testing.assert_array_equal(got.traces[i].position_enu_m, want.traces[i].position_enu_m)
    assert got.steps.min() < spec.task.max_steps  # early ends too
