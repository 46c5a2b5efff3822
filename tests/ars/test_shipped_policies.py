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
