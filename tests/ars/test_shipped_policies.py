"""The policies shipped in policies/: each loads and flies its task from randomised starts."""

from pathlib import Path

import pytest

from arsquad.ars import evaluate
from arsquad.ars.policy import load

POLICIES = Path(__file__).resolve().parents[2] / "policies"
EXPECTED = ["hover-udacity-motors", "takeoff-udacity-motors", "hover-x500-motors", "hover-x500-ctbr",
            "hover-crazyflie-motors", "hover-px4-sih-ctbr", "hover-ardupilot-quad-ctbr"]  # fmt: skip


@pytest.mark.parametrize("name", EXPECTED)
def test_shipped_policy_succeeds_on_100_randomised_episodes(name):
    policy = load(POLICIES / f"{name}.yaml")
    assert f"{policy.task}-{policy.vehicle}-{policy.control}" == name  # vehicle names may hold a "-"
    spec = evaluate.policy_spec(policy, randomize=True)
    # seed 2024: other starts than the training run's own evaluation episodes
    summary = evaluate.evaluate(spec, policy, episodes=100, seed=2024).summary()
    assert summary["episodes"] == 100
    assert summary["success_rate"] >= 0.95, summary


def test_policies_readme_gives_a_command_for_each():
    text = (POLICIES / "README.md").read_text()
    for name in EXPECTED:
        assert f"arsquad train {name}" in text


ROBUST = ["hover-x500-motors-robust", "hover-x500-ctbr-robust"]


@pytest.mark.parametrize("name", ROBUST)
def test_robust_policy_succeeds_on_100_randomised_nominal_episodes(name):
    """Trained in a randomised world (latency, noise, vehicle, wind: its config), it must still
    hover the nominal world: the hover task without those options, randomised starts."""
    policy = load(POLICIES / f"{name}.yaml")
    assert f"{policy.task}-{policy.vehicle}-{policy.control}-robust" == name
    overrides = policy.provenance["task_overrides"]
    assert overrides["action_delay_s"][1] >= 0.06 and overrides["domain_randomization"]["mass_rel"] >= 0.1
    assert overrides["observation_noise"]["position_m"] > 0 and overrides["domain_randomization"]["wind_speed_m_s"][1] >= 3
    spec = evaluate.policy_spec(policy, task="hover", randomize=True)
    assert not spec.task.randomizes_world and spec.task.action_delay_s == (0.0, 0.0)
    summary = evaluate.evaluate(spec, policy, episodes=100, seed=2024).summary()
    assert summary["success_rate"] >= 0.95, summary


def test_policies_readme_gives_a_command_for_each_robust_policy():
    text = (POLICIES / "README.md").read_text()
    for name in ROBUST:
        assert f"arsquad train {name}" in text
