"""Observation latency, observation noise and domain randomisation (task.observation_delay_s,
task.observation_noise, task.domain_randomization): strict config, the draws, what the policy
sees against the true state, the gust's statistics, and defaults that change nothing."""

import numpy as np
import pytest

from arsquad.config import ConfigError
from arsquad.sim.layout import P
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks import core, episode, rollout
from arsquad.tasks.config import load_task
from arsquad.tasks.core import O, W
from arsquad.tasks.episode import EpisodeSpec

ROBUST = {
    "observation_delay_s": (0.0, 0.06),
    "observation_noise": {"position_m": 0.02, "velocity_m_s": 0.05, "attitude_rad": 0.01, "body_rates_rad_s": 0.05},
    "domain_randomization": {"mass_rel": 0.2, "inertia_rel": 0.2, "thrust_rel": 0.1, "motor_tau_rel": 0.2,
                             "wind_speed_m_s": (1.0, 4.0), "gust_std_m_s": 0.5, "gust_tau_s": 2.0},
}  # fmt: skip


def _spec(control="motors", runtime_s=0.6, **task):
    return EpisodeSpec(load_vehicle("x500"), load_task("hover", runtime_s=runtime_s, **task), control)


@pytest.mark.parametrize(
    "override, message",
    [
        ({"observation_delay_s": (-0.01, 0.02)}, "observation_delay_s: must be >= 0"),
        ({"observation_delay_s": (0.03, 0.02)}, "observation_delay_s: min 0.03 s must be <= max 0.02 s"),
        ({"observation_delay_s": (0.0, 9.0)}, "observation_delay_s: max 9.0 s must be below runtime_s"),
        ({"observation_noise": {"position_m": -0.1}}, r"observation_noise.position_m: must be finite and >= 0"),
        ({"observation_noise": {"attitude_deg": 1.0}}, "attitude_deg"),
        ({"domain_randomization": {"mass_rel": 0.7}}, r"domain_randomization.mass_rel: must lie in \[0, 0.5\]"),
        ({"domain_randomization": {"wind_speed_m_s": (5.0, 3.0)}}, "domain_randomization.wind_speed_m_s: needs 0 <= min <= max"),
        ({"domain_randomization": {"gust_tau_s": 0.0}}, "domain_randomization.gust_tau_s: must be > 0"),
        ({"domain_randomization": {"gust_std_m_s": "lots"}}, "gust_std_m_s"),
    ],
)
def test_bad_values_are_one_line_errors_naming_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load_task("hover", **override)


def test_defaults_randomise_nothing_and_draw_what_they_drew_before():
    plain = load_task("hover", randomize_init=True, action_delay_s=(0.0, 0.04))
    assert not plain.randomizes_world
    noise = core.sample_init_noise(plain, np.random.default_rng(7), 6)
    want = np.random.default_rng(7).uniform(-1.0, 1.0, (6, core.START_NOISE_SIZE + 1))
    np.testing.assert_array_equal(noise[:, : core.START_NOISE_SIZE + 1], want)
    assert not noise[:, core.WN.FIRST :].any()
    spec = EpisodeSpec(load_vehicle("x500"), plain, "motors")
    eps, obs = episode.start_from_noise(spec, noise)
    np.testing.assert_array_equal(eps.world.params, np.repeat(spec.params.kernel_array[None], 6, axis=0))
    np.testing.assert_array_equal(obs, core.observation(plain, eps.state))
    assert not eps.world.world.any()
    # an episode of a randomised world draws its start and delay first, the same as before
    robust = load_task("hover", randomize_init=True, action_delay_s=(0.0, 0.04), **ROBUST)
    noise_r = core.sample_init_noise(robust, np.random.default_rng(7), 1)
    np.testing.assert_array_equal(noise_r[:, : core.WN.FIRST], noise[:1, : core.WN.FIRST])
    assert noise_r[:, core.WN.FIRST :].all()
    # and a batch draws what one reset after another draws
    rng = np.random.default_rng(3)
    alone = np.concatenate([core.sample_init_noise(robust, rng, 1) for _ in range(5)])
    np.testing.assert_array_equal(alone, core.sample_init_noise(robust, np.random.default_rng(3), 5))


def test_world_draws_lie_in_their_ranges_and_are_seeded():
    spec = _spec(**ROBUST)
    p = spec.params
    eps_a, _ = episode.reset(spec, np.random.default_rng(5), 4000)
    eps_b, _ = episode.reset(spec, np.random.default_rng(5), 4000)
    for a, b in zip(eps_a._arrays(), eps_b._arrays()):
        np.testing.assert_array_equal(a, b)
    rows, world = eps_a.world.params, eps_a.world.world
    mass = rows[:, P.MASS] / p.mass_kg
    assert 0.8 <= mass.min() < 0.81 and 1.19 < mass.max() <= 1.2
    inertia = rows[:, P.INERTIA] / np.asarray(p.inertia_kg_m2)
    np.testing.assert_allclose(inertia, np.repeat(inertia[:, :1], 3, axis=1))  # one factor, all axes
    np.testing.assert_array_equal(rows[:, P.CTRL_INERTIA], np.tile(p.inertia_kg_m2, (4000, 1)))  # the mixer's: nominal
    assert 0.9 <= rows[:, P.THRUST_SCALE].min() and rows[:, P.THRUST_SCALE].max() <= 1.1
    np.testing.assert_allclose(rows[:, P.TAU_UP] / p.motor_tau_up_s, rows[:, P.TAU_DOWN] / p.motor_tau_down_s)
    speed = np.linalg.norm(world[:, W.WIND_MEAN0 : W.WIND_MEAN0 + 3], axis=1)
    assert 1.0 <= speed.min() < 1.05 and 3.95 < speed.max() <= 4.0
    assert not world[:, W.WIND_MEAN0 + 2].any()  # horizontal
    heading = np.arctan2(world[:, W.WIND_MEAN0 + 1], world[:, W.WIND_MEAN0])
    assert np.histogram(heading, bins=4, range=(-np.pi, np.pi))[0].min() > 850  # every direction
    delays = world[:, W.OBS_DELAY]
    assert set(np.unique(delays)) == {0, 1, 2, 3}  # 0-60 ms at 50 Hz, whole control periods
    assert len(np.unique(eps_a.world.rng)) == 4000


def _step_hover(spec, eps, n_steps):
    true, seen = [], []
    for _ in range(n_steps):
        r = episode.step(spec, eps, np.repeat(spec.hover_action[None] + 0.02, eps.n, axis=0))
        eps = r.episodes
        true.append(r.true_obs)
        seen.append(r.obs)
    return eps, np.array(true), np.array(seen)


def test_the_policy_sees_the_observation_of_its_delay_ago():
    spec = _spec(observation_delay_s=(0.0, 0.08), randomize_init=True)
    eps, first = episode.reset(spec, np.random.default_rng(2), 40)
    start_obs = core.observation(spec.task, eps.state)
    eps, true, seen = _step_hover(spec, eps, 12)
    d = eps.world.world[:, W.OBS_DELAY].astype(int)
    assert set(d) == {0, 1, 2, 3, 4}
    np.testing.assert_array_equal(first, start_obs)
    for t in range(12):
        for e in range(40):
            want = true[t - d[e], e] if t - d[e] >= 0 else start_obs[e]  # the start's before the first d
            np.testing.assert_array_equal(seen[t, e], want, err_msg=f"step {t}, episode {e}, delay {d[e]}")


def test_observation_noise_has_the_configured_spread_and_keeps_unit_quaternions():
    noise = {"position_m": 0.03, "velocity_m_s": 0.1, "attitude_rad": 0.02, "body_rates_rad_s": 0.2}
    spec = _spec(observation_noise=noise, randomize_init=True)
    eps, _ = episode.reset(spec, np.random.default_rng(4), 500)
    _, true, seen = _step_hover(spec, eps, 10)
    err = (seen - true).reshape(-1, O.SIZE)
    np.testing.assert_allclose(err[:, O.POS_ERR].std(axis=0), 0.03, rtol=0.05)
    np.testing.assert_allclose(err[:, O.VEL].std(axis=0), 0.1, rtol=0.05)
    np.testing.assert_allclose(err[:, O.RATES].std(axis=0), 0.2, rtol=0.05)
    assert abs(err[:, O.POS_ERR].mean()) < 0.002
    q = seen.reshape(-1, O.SIZE)[:, O.QUAT]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert q[:, 0].min() >= 0
    # the angle between the seen and the true attitude: |d| of a 3-axis N(0, 0.02^2) rotation
    qt = true.reshape(-1, O.SIZE)[:, O.QUAT]
    angle = 2 * np.arccos(np.clip(np.abs(np.sum(q * qt, axis=1)), 0, 1))
    assert np.sqrt(np.mean(angle**2)) == pytest.approx(0.02 * np.sqrt(3), rel=0.05)


def test_gusts_are_an_ornstein_uhlenbeck_wind_with_the_configured_statistics():
    dr = {"wind_speed_m_s": (2.0, 2.0), "gust_std_m_s": 0.8, "gust_tau_s": 0.5}
    spec = _spec(domain_randomization=dr, runtime_s=4.0)
    eps, _ = episode.reset(spec, np.random.default_rng(8), 2000)
    mean_wind = eps.world.world[:, W.WIND_MEAN0 : W.WIND_MEAN0 + 3].copy()
    gusts = [eps.world.world[:, W.GUST0 : W.GUST0 + 3].copy()]
    for _ in range(25):  # 0.5 s: one correlation time
        eps = episode.step(spec, eps, np.repeat(spec.hover_action[None], eps.n, axis=0)).episodes
        gusts.append(eps.world.world[:, W.GUST0 : W.GUST0 + 3].copy())
    np.testing.assert_array_equal(eps.world.world[:, W.WIND_MEAN0 : W.WIND_MEAN0 + 3], mean_wind)  # constant
    g = np.array(gusts)
    np.testing.assert_allclose(g[0].std(axis=0), 0.8, rtol=0.06)  # stationary from the start
    np.testing.assert_allclose(g[-1].std(axis=0), 0.8, rtol=0.06)
    corr = np.mean(g[0] * g[-1]) / np.mean(g[0] * g[0])
    assert corr == pytest.approx(np.exp(-1.0), abs=0.05)  # exp(-0.5 s / tau)


def test_wind_moves_a_hovering_vehicle_downwind():
    spec = _spec(domain_randomization={"wind_speed_m_s": (5.0, 5.0)}, runtime_s=2.0)
    eps, obs = episode.reset(spec, np.random.default_rng(1), 16)
    wind = eps.world.world[:, W.WIND_MEAN0 : W.WIND_MEAN0 + 2]
    start = eps.state[:, :2].copy()
    r = rollout.rollout(spec, rollout.constant_policy(spec.hover_action), eps, obs, record=range(16))
    for e in range(16):
        drift = r.traces[e].position_enu_m[-1][:2] - start[e]
        assert np.linalg.norm(drift) > 0.2  # x500: 0.15 m/s^2 of drag at 5 m/s, for 2 s
        # downwind on each axis (the body drag is quadratic per body axis, so the drift leans
        # towards the stronger axis: drift_x / drift_y = (wind_x / wind_y)^2 at the start)
        np.testing.assert_array_equal(np.sign(drift), np.sign(wind[e]))
    # the fused rollout (training, eval) sees the same world
    from arsquad.ars import fused

    lin = (np.zeros((4, O.SIZE)), spec.hover_action, np.zeros(O.SIZE), np.ones(O.SIZE))
    got, _ = fused.rollout_linear(spec, eps, *lin)
    np.testing.assert_array_equal(got.returns, r.returns)
    np.testing.assert_array_equal(got.final_position_error_m, r.final_position_error_m)
