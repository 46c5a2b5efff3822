"""Policy files: exact round trip, the one act, every bad-file error, the gymnasium helper."""

import numpy as np
import pytest
import yaml

from arsquad.ars import policy as pol
from arsquad.ars.policy import PolicyError
from arsquad.tasks.core import O


def make(control="motors", rng=None) -> pol.Policy:
    rng = rng or np.random.default_rng(0)
    std = rng.uniform(0.1, 2.0, O.SIZE)
    std[6] = 0.0  # a constant feature: counts as infinite std
    return pol.Policy(
        weights=rng.normal(size=(4, O.SIZE)) / 3,
        obs_mean=rng.normal(size=O.SIZE),
        obs_std=std,
        action_offset=np.full(4, 0.1234567890123),
        observation_names=O.NAMES,
        action_names=("a", "b", "c", "d"),
        control=control,
        vehicle="x500",
        task="hover",
        control_rate_hz=50.0,
        provenance={"seed": 3, "iterations": 10, "evaluation": {"success_rate": 1.0}},
    )


def test_round_trip_is_exact(tmp_path):
    p = make()
    pol.save(p, tmp_path / "p.yaml")
    q = pol.load(tmp_path / "p.yaml")
    assert q.equals(p)
    obs = np.random.default_rng(1).normal(size=(50, O.SIZE))
    np.testing.assert_array_equal(q.act(obs), p.act(obs))
    text = (tmp_path / "p.yaml").read_text()
    assert "format: arsquad-policy" in text and "version: 1" in text  # human-readable


def test_act_is_the_documented_linear_map():
    p = make()
    obs = np.random.default_rng(2).normal(size=O.SIZE)
    inv = np.where(p.obs_std < pol.STD_FLOOR, 0.0, 1.0 / np.where(p.obs_std == 0, 1, p.obs_std))
    expected = np.clip(p.action_offset + p.weights @ ((obs - p.obs_mean) * inv), -1, 1)
    np.testing.assert_allclose(pol.act(p, obs), expected, rtol=0, atol=1e-15)
    # the zero-std feature contributes nothing however large it is
    obs2 = obs.copy()
    obs2[6] += 1e6
    np.testing.assert_array_equal(pol.act(p, obs2), pol.act(p, obs))
    # batched rows equal single calls; per-row weights equal the shared map
    batch = np.random.default_rng(3).normal(size=(7, O.SIZE))
    np.testing.assert_array_equal(pol.act(p, batch), np.stack([pol.act(p, o) for o in batch]))
    per_row = np.repeat(p.weights[None], 7, axis=0)
    np.testing.assert_allclose(
        pol.linear_actions(per_row, p.action_offset, p.obs_mean, p.inv_std, batch), pol.act(p, batch), atol=1e-15
    )


def test_gym_policy_helper_returns_float32_actions():
    p = make()
    pi = pol.as_gym_policy(p)
    a = pi(np.zeros(O.SIZE, dtype=np.float32))
    assert a.dtype == np.float32 and a.shape == (4,)


def _write(tmp_path, data, name="bad.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    "mutate,needle",
    [
        (lambda d: d.update(version=2), "unknown policy version 2"),
        (lambda d: d.update(format="other"), "not an arsquad policy file"),
        (lambda d: d.update(weights=[[0.0] * 5] * 4), "weights: expected shape (4, 13)"),
        (lambda d: d["obs_mean"].__setitem__(2, float("nan")), "obs_mean: contains a non-finite number"),
        (lambda d: d["weights"][0].__setitem__(0, float("inf")), "weights: contains a non-finite number"),
        (lambda d: d.update(control="thrust"), "control: must be one of"),
        (lambda d: d.update(colour="red"), "colour: unknown key"),
        (lambda d: d.pop("obs_std"), "obs_std: missing key"),
        (lambda d: d.update(obs_std=[-1.0] * 13), "obs_std: must be >= 0"),
        (lambda d: d.update(control_rate_hz=0), "control_rate_hz"),
        (lambda d: d.update(weights="many"), "weights: expected"),
    ],
)
def test_bad_files_are_one_line_errors(tmp_path, mutate, needle):
    data = pol.to_dict(make())
    mutate(data)
    path = _write(tmp_path, data)
    with pytest.raises(PolicyError) as exc:
        pol.load(path)
    msg = str(exc.value)
    assert needle in msg and str(path) in msg and "\n" not in msg


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(PolicyError, match="cannot read"):
        pol.load(tmp_path / "missing.yaml")
    bad = tmp_path / "broken.yaml"
    bad.write_text("weights: [1, 2\n")
    with pytest.raises(PolicyError, match="not valid YAML"):
        pol.load(bad)
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(PolicyError, match="expected a mapping"):
        pol.load(bad)


def test_a_control_level_the_caller_cannot_fly_is_refused(tmp_path):
    path = tmp_path / "m.yaml"
    pol.save(make("motors"), path)
    assert pol.load(path, controls=("motors", "ctbr")).control == "motors"
    with pytest.raises(PolicyError, match="control level 'motors' cannot be flown here"):
        pol.load(path, controls=("ctbr",))


def test_policy_module_imports_only_numpy_and_yaml():
    import json
    import subprocess
    import sys

    code = "import json, sys; import arsquad.ars.policy; print(json.dumps(sorted(sys.modules)))"
    mods = set(json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                         timeout=60, check=True).stdout))  # fmt: skip
    for banned in ("numba", "arsquad.sim", "arsquad.envs", "arsquad.ars.trainer", "matplotlib", "rerun", "pymavlink"):
        assert banned not in mods, banned
