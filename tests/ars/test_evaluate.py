"""Evaluation: a screening evaluation decides the target exactly as the whole evaluation does."""

import csv
import dataclasses
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from arsquad.ars import evaluate
from arsquad.ars.config import load_train_config
from arsquad.ars.policy import load
from arsquad.ars.trainer import Trainer
from arsquad.tasks.rollout import RolloutResult

POLICIES = Path(__file__).resolve().parents[2] / "policies"


@pytest.mark.parametrize(
    "episodes, target, allowed",
    [(100, 0.95, 5), (100, 1.0, 0), (100, 0.951, 4), (10, 0.95, 0), (7, 0.5, 3), (1, 1.0, 0), (20, 0.05, 19)],
)
def test_failures_allowed_is_the_last_count_that_still_reaches_the_target(episodes, target, allowed):
    assert evaluate.failures_allowed(episodes, target) == allowed
    assert (episodes - allowed) / episodes >= target > (episodes - allowed - 1) / episodes


def _same_episodes(part: RolloutResult, whole: RolloutResult, n: int) -> None:
    for f in fields(RolloutResult):
        if f.name != "traces":
            np.testing.assert_array_equal(getattr(part, f.name), getattr(whole, f.name)[:n], err_msg=f.name)


@pytest.mark.parametrize("target", [0.95, 0.99, 1.0])
def test_screening_stops_early_and_decides_as_the_whole_evaluation(target):
    """A shipped policy (no failure on these starts), the same with its gains at 70 % (episodes
    12, 53 and 83 fail) and the hover offset alone (every episode fails): the screen's episodes
    equal the whole evaluation's first ones, it stops at the end of the chunk where more than the
    target allows have failed, and reached/not reached is the same."""
    good = load(POLICIES / "hover-x500-motors.yaml")
    weak = dataclasses.replace(good, weights=0.7 * good.weights)
    bad = dataclasses.replace(good, weights=np.zeros_like(good.weights))
    spec = evaluate.policy_spec(good, randomize=True)
    allowed = evaluate.failures_allowed(100, target)
    decisions, ran = set(), []
    for policy in (good, weak, bad):
        whole = evaluate.evaluate(spec, policy, 100, seed=3, record=2).result
        screen = evaluate.evaluate(spec, policy, 100, seed=3, record=2, success_target=target).result
        n = len(screen.returns)
        ran.append(n)
        _same_episodes(screen, whole, n)
        failed = np.cumsum(~whole.success)
        if failed[-1] > allowed:  # stops at the end of the chunk where the count passed `allowed`
            first_over = int(np.argmax(failed > allowed))
            assert n == min(100, (first_over // evaluate.SCREEN_EPISODES + 1) * evaluate.SCREEN_EPISODES)
        else:
            assert n == 100
        reached = np.mean(whole.success) >= target
        assert (np.mean(screen.success) >= target) == reached
        decisions.add(bool(reached))
        assert set(screen.traces) >= {0, 1}
        for i in (0, 1):
            np.testing.assert_array_equal(screen.traces[i].position_enu_m, whole.traces[i].position_enu_m)
    assert False in decisions  # the zero policy is screened out
    assert ran[1] == {0.95: 100, 0.99: 60, 1.0: 20}[target]  # the weak policy's 2nd failure is episode 53


def test_screened_training_stops_at_the_same_iteration_with_the_same_policy(tmp_path, monkeypatch):
    """Until success, the trainer screens its evaluations: the run ends where one that evaluates
    every episode ends, with the same weights, and the log says how many episodes each ran."""
    cfg = dataclasses.replace(load_train_config("hover-x500-motors"), seed=0)
    chunk = evaluate.SCREEN_EPISODES
    screened = Trainer.create(cfg, tmp_path / "screened").run(until_success=True)
    monkeypatch.setattr(evaluate, "SCREEN_EPISODES", 10**6)  # one chunk: every episode runs
    whole = Trainer.create(cfg, tmp_path / "whole").run(until_success=True)
    assert screened.reached_target and whole.reached_target
    assert screened.iterations == whole.iterations and screened.timesteps == whole.timesteps
    np.testing.assert_array_equal(screened.policy.weights, whole.policy.weights)
    assert screened.eval_summary["episodes"] == 100 and screened.eval_summary["success_rate"] >= 0.95
    with open(tmp_path / "screened" / "log.csv") as f:
        ran = [int(r["eval_episodes"]) for r in csv.DictReader(f) if r["eval_episodes"]]
    assert ran[-1] == 100 and min(ran) == chunk  # the zero policy's evaluation stops after one chunk
