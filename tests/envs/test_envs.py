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


@pytest.mark.parametrize("control, world", [("motors", {}), ("ctbr", ROBUST)])
def test_single_env_equals_episode_step(control, world):
    """The single env's compiled step (the vector env's kernel on a batch of one, updating its
    rows in place) against tasks.episode.step from the same reset, step by step: observation,
    reward, flags and infos, through an episode's end and on past it, and after a new reset;
    the observations and infos it returned earlier stay as they were."""
    from arsquad.envs.spec import to_space
    from arsquad.tasks import episode

    kwargs = dict(vehicle="x500", control=control, randomize_init=True, runtime_s=0.5,
                  action_delay_s=(0.0, 0.04), **world)  # fmt: skip
    env = QuadEnv(task="hover", **kwargs)
    spec, space = env.spec_, env.observation_space
    rng = np.random.default_rng(1)
    kept = []
    for seed in (3, 4):
        obs, info = env.reset(seed=seed)
        eps, ref_obs = episode.reset(spec, np.random.default_rng(seed), 1)
        np.testing.assert_array_equal(obs, to_space(ref_obs[0], space))
        ended = 0
        for t in range(spec.task.max_steps + 3):  # on past the end: the env keeps stepping
            a = (env.hover_action + rng.normal(0, 0.05, 4)).astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(a)
            r = episode.step(spec, eps, a[None].astype(np.float64))
            eps = r.episodes
            np.testing.assert_array_equal(obs, to_space(r.obs[0], space))
            assert reward == r.reward[0] and terminated == r.terminated[0] and truncated == r.truncated[0]
            ref_info = {k: v[0] for k, v in episode.state_info(spec, eps).items()}
            ref_info |= {"crashed": r.crashed[0], "out_of_bounds": r.out_of_bounds[0]}
            if terminated or truncated:
                ref_info["success"] = r.success[0]
                ended += 1
            _compare_infos(info, ref_info)
            kept.append((obs, obs.copy(), info["position_m"], info["position_m"].copy()))
        assert ended == 4  # the last step and the three past it
    for obs, obs_then, pos, pos_then in kept:
        np.testing.assert_array_equal(obs, obs_then)
        np.testing.assert_array_equal(pos, pos_then)


def test_single_env_rejects_actions_of_the_wrong_size():
    env = gym.make("arsquad/Hover-v0", vehicle="x500")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions must have shape"):
        env.step(np.zeros(5, dtype=np.float32))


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


@pytest.mark.parametrize("imports", ["import arsquad; import gymnasium as gym", "import gymnasium as gym; import arsquad",
                                     "import arsquad; from gymnasium.envs import registration; import gymnasium as gym"])
def test_envs_are_registered_whichever_is_imported_first(imports):
    code = (
        f"{imports}; env = gym.make('arsquad/Takeoff-v0', vehicle='x500'); "
        "vec = gym.make_vec('arsquad/Hover-v0', num_envs=2, vectorization_mode='vector_entry_point'); "
        "print(type(env.unwrapped).__name__, type(vec).__name__, env.unwrapped.spec_.task.name)"
    )
    assert _python(code) == ["QuadEnv", "QuadVectorEnv", "takeoff"]


def test_importing_arsquad_or_its_cli_loads_no_gymnasium():
    code = "import sys; import arsquad.cli; arsquad.cli.build_parser(); print('gymnasium' in sys.modules)"
    assert _python(code) == ["False"]


def test_arsquad_imports_where_gymnasium_cannot_be_imported():
    """A companion computer running only policies: no gymnasium, no registration, no error."""
    code = (
        "import sys; sys.modules['gymnasium'] = None; import arsquad; from arsquad.ars import policy; "
        "print(policy.load(policy.resolve('hover-x500-motors')).weights.shape)"
    )
    assert _python(code) == ["(4,", "13)"]


@pytest.mark.parametrize("verb", ["train", "eval"])
def test_the_train_and_eval_verbs_import_neither_gymnasium_nor_the_other_verbs(verb):
    code = (
        "import sys, arsquad.cli as cli\n"
        "try:\n"
        f"    cli.main(['{verb}', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "heavy = ('gymnasium', 'bridge', 'multiprocessing', 'concurrent.futures.process', 'arsquad.ars.sweep')\n"
        "print('loaded:', *[m for m in heavy if m in sys.modules])"
    )
    out = _python(code)
    assert out[-1] == "loaded:" and f"arsquad {verb}" in " ".join(out)  # its own help, nothing heavy


def _python(code: str) -> list[str]:
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
