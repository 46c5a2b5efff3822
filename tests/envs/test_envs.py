"""The gymnasium contract: checker, seeding, vector env equal to N single envs, info, errors."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import arsquad  # noqa: F401  (registers the environments)
from arsquad.envs.single import QuadEnv
from arsquad.envs.vector import QuadVectorEnv

ENV_IDS = ["arsquad/Hover-v0", "arsquad/Takeoff-v0"]
INFO_KEYS = ("sim_time_s", "position_m", "velocity_m_s", "quaternion_wxyz", "body_rates_rad_s", "rotor_speeds_rad_s")


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("control", ["motors", "ctbr"])
def test_env_checker_passes_without_warnings(env_id, control):
    env = gym.make(env_id, vehicle="x500", control=control, randomize_init=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)


def test_make_vec_returns_native_vector_env_with_autoreset_mode():
    envs = gym.make_vec("arsquad/Hover-v0", num_envs=4, vectorization_mode="vector_entry_point", vehicle="x500")
    assert isinstance(envs, QuadVectorEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert envs.observation_space.shape == (4, 13)
    assert envs.action_space.shape == (4, 4)


def test_seeded_resets_are_deterministic():
    env = gym.make("arsquad/Hover-v0", vehicle="crazyflie", randomize_init=True)
    o1, _ = env.reset(seed=123)
    a = env.action_space.sample()
    s1 = env.step(a)
    o2, _ = env.reset(seed=123)
    s2 = env.step(a)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(s1[0], s2[0])
    assert s1[1] == s2[1]
    o3, _ = env.reset(seed=124)
    assert not np.array_equal(o1, o3)


def _compare_infos(native: dict, reference: dict) -> None:
    assert set(native) == set(reference)
    for key in reference:
        np.testing.assert_allclose(
            np.asarray(native[key], dtype=float), np.asarray(reference[key], dtype=float), rtol=0, atol=1e-12,
            err_msg=key,
        )


@pytest.mark.parametrize("control, delay_s", [("motors", (0.0, 0.0)), ("ctbr", (0.0, 0.0)), ("ctbr", (0.0, 0.05))])
def test_vector_env_equals_sync_vector_env_of_single_envs(control, delay_s):
    """Step by step, through crashes and NEXT_STEP autoresets, with seeds seed + i (and each
    episode's action delay drawn by its own env)."""
    _assert_native_equals_sync(control, delay_s)


def test_vector_env_equals_sync_when_starts_run_out_and_on_two_threads(monkeypatch):
    """The same, with two prepared starts per env (so autoresets refill them again and again) and
    the batch split across two threads."""
    from arsquad.envs import vector

    monkeypatch.setattr(vector, "RESETS_AHEAD", 2)
    monkeypatch.setattr(vector, "PARALLEL_MIN_ENVS", 2)
    monkeypatch.setenv("NUMBA_NUM_THREADS", "2")
    _assert_native_equals_sync("motors", (0.0, 0.04))


# observation latency and noise, the randomised vehicle, wind and gusts (tasks.config)
ROBUST = dict(
    observation_delay_s=(0.0, 0.06),
    observation_noise={"position_m": 0.02, "velocity_m_s": 0.05, "attitude_rad": 0.01, "body_rates_rad_s": 0.05},
    domain_randomization={"mass_rel": 0.2, "inertia_rel": 0.2, "thrust_rel": 0.1, "motor_tau_rel": 0.2,
                          "wind_speed_m_s": (0.0, 6.0), "gust_std_m_s": 1.0},
)  # fmt: skip


@pytest.mark.parametrize("control, world", [("motors", ROBUST), ("ctbr", ROBUST),
                                            ("motors", {**ROBUST, "action_loss": 0.2, "observation_loss": 0.2})])
def test_vector_env_equals_sync_vector_env_in_a_randomised_world(control, world):
    """The same through autoresets with the world randomised: each new episode draws its own
    vehicle, wind and delays, and the noise, gusts and link losses follow the episode's own generator."""
    _assert_native_equals_sync(control, (0.0, 0.04), **world)


def test_vector_env_equals_sync_in_a_randomised_world_when_starts_run_out_on_two_threads(monkeypatch):
    from arsquad.envs import vector

    monkeypatch.setattr(vector, "RESETS_AHEAD", 2)
    monkeypatch.setattr(vector, "PARALLEL_MIN_ENVS", 2)
    monkeypatch.setenv("NUMBA_NUM_THREADS", "2")
    _assert_native_equals_sync("ctbr", (0.0, 0.04), **ROBUST)


def _assert_native_equals_sync(control, delay_s, **world):
    n = 5
    kwargs = dict(
        vehicle="x500", control=control, randomize_init=True, runtime_s=0.8,
        start_position_enu_m=(0, 0, 0.3), target_position_enu_m=(0, 0, 0.3),
        init_randomization={"position_m": 0.1}, action_delay_s=delay_s, **world,
    )  # fmt: skip
    native = gym.make_vec("arsquad/Hover-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    reference = SyncVectorEnv([lambda: QuadEnv(task="hover", **kwargs) for _ in range(n)])
    o_n, i_n = native.reset(seed=7)
    o_r, i_r = reference.reset(seed=7)
    np.testing.assert_array_equal(o_n, o_r)
    _compare_infos(i_n, i_r)
    rng = np.random.default_rng(0)
    saw_end = saw_crash = False
    for t in range(60):
        # random actions: on average below hover, so some episodes end on the ground, others run out
        actions = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        actions[:2] = native.hover_action[:2] + rng.normal(0, 0.02, (2, 4))  # these run out
        actions[2:, 0] = rng.uniform(-1, -0.5, n - 2)  # these sink to the ground: low thrust
        out_n = native.step(actions)
        out_r = reference.step(actions)
        np.testing.assert_array_equal(out_n[0], out_r[0])
        np.testing.assert_array_equal(out_n[1], out_r[1])
        np.testing.assert_array_equal(out_n[2], out_r[2])
        np.testing.assert_array_equal(out_n[3], out_r[3])
        _compare_infos(out_n[4], out_r[4])
        saw_end |= bool(np.any(out_n[3]))
        saw_crash |= bool(np.any(out_n[2]))
    assert saw_end and saw_crash, "the run must exercise both kinds of episode end and the autoreset"


def test_info_carries_true_state_in_si_units():
    env = gym.make("arsquad/Hover-v0", vehicle="x500")
    _, info = env.reset(seed=0)
    for key in INFO_KEYS:
        assert key in info
    np.testing.assert_array_equal(info["position_m"], [0, 0, 10])
    np.testing.assert_array_equal(info["quaternion_wxyz"], [1, 0, 0, 0])
    params = env.unwrapped.spec_.params
    np.testing.assert_allclose(info["rotor_speeds_rad_s"], params.hover_rotor_speed_rad_s)
    _, _, _, _, info = env.step(env.unwrapped.hover_action)
    assert info["sim_time_s"] == pytest.approx(0.02)


@pytest.mark.parametrize("control", ["motors", "ctbr"])
@pytest.mark.parametrize("vehicle", ["udacity", "x500", "crazyflie"])
def test_hover_action_holds_a_level_vehicle_at_rest(vehicle, control):
    env = gym.make("arsquad/Hover-v0", vehicle=vehicle, control=control, runtime_s=10.0)
    env.reset(seed=0)
    a = env.unwrapped.hover_action  # float32: the rounding of the action is the only error
    for _ in range(500):
        _, _, terminated, truncated, info = env.step(a)
        assert not terminated
    assert truncated and info["success"]
    assert np.linalg.norm(info["position_m"] - [0, 0, 10]) < 1e-3


def test_success_reported_only_on_the_last_step():
    env = gym.make("arsquad/Hover-v0", vehicle="x500", runtime_s=0.1)
    env.reset(seed=0)
    for _ in range(4):
        *_, info = env.step(env.unwrapped.hover_action)
        assert "success" not in info
    *_, truncated, info = env.step(env.unwrapped.hover_action)
    assert truncated and info["success"] is True


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_raise_value_error(bad):
    env = gym.make("arsquad/Hover-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0, bad, 0, 0], dtype=np.float32))
    venv = gym.make_vec("arsquad/Hover-v0", num_envs=2, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.array([[0, 0, 0, 0], [0, 0, bad, 0]], dtype=np.float32))


def test_bad_keyword_arguments_are_clear_errors():
    from arsquad.config import ConfigError

    with pytest.raises(ConfigError, match="runtime_secs"):
        gym.make("arsquad/Hover-v0", runtime_secs=3)
    with pytest.raises(ValueError, match="control level"):
        gym.make("arsquad/Hover-v0", control="thrust")
    with pytest.raises(ConfigError, match="no such vehicle"):
        gym.make("arsquad/Hover-v0", vehicle="boeing747")
    with pytest.raises(ValueError, match="divide the physics rate"):
        gym.make("arsquad/Hover-v0", vehicle="x500", control_rate_hz=30.0)


def test_vehicle_yaml_path_accepted(tmp_path):
    from pathlib import Path

    import yaml

    src = Path(arsquad.__file__).parent / "configs" / "vehicles" / "x500.yaml"
    data = yaml.safe_load(src.read_text())
    data["mass_kg"] = 2.5
    path = tmp_path / "heavy.yaml"
    path.write_text(yaml.safe_dump(data))
    env = gym.make("arsquad/Hover-v0", vehicle=str(path))
    assert env.unwrapped.spec_.params.mass_kg == 2.5
