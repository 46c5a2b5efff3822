"""tools/baselines.py: every baseline trains on the arsquad env, yields an evaluable policy, and
is judged by the very evaluation ARS gets (same episodes, same success criterion).

Needs the `baselines` extra (torch 2.13.0, stable-baselines3, sb3-contrib); tools/setup.sh
installs it, so CI runs these tests."""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from arsquad.ars import evaluate as ars_evaluate
from arsquad.ars.policy import act
from arsquad.ars.trainer import Trainer, build_spec, make_policy

ROOT = Path(__file__).resolve().parents[2]


def load_tool():
    spec = importlib.util.spec_from_file_location("baselines_tool", ROOT / "tools" / "baselines.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


bl = load_tool()

# smoke sizes: a few hundred env steps per algorithm, episodes of 1 s (50 control steps)
SMOKE = {
    "ddpg": {"learning_starts": 50, "batch_size": 32, "eval_every": 200},
    "td3": {"learning_starts": 50, "batch_size": 32, "eval_every": 200},
    "ppo": {"n_steps": 128, "batch_size": 32, "n_epochs": 2, "eval_every": 128},
    "ars-sb3": {"n_delta": 2, "n_top": 1, "eval_every": 200},
}


def smoke_config(task="hover"):
    cfg = bl.train_config(task)
    return dataclasses.replace(
        cfg,
        task_overrides={**cfg.task_overrides, "runtime_s": 1.0},
        eval=dataclasses.replace(cfg.eval, episodes=6),
    )


def test_evaluation_of_a_batch_policy_is_the_ars_evaluation():
    """The baselines' evaluation, given ARS's own policy, reproduces `evaluate` exactly."""
    cfg = smoke_config()
    trainer = Trainer(cfg, Path("/nonexistent"))
    rng = np.random.default_rng(3)
    state = dataclasses.replace(trainer.state, weights=rng.normal(0, 0.02, trainer.state.weights.shape))
    policy = make_policy(trainer.spec, cfg, state, {})
    ours = bl.evaluate_batch_policy(cfg, lambda o, idx: act(policy, o))
    theirs = ars_evaluate.evaluate(build_spec(cfg), policy, cfg.eval.episodes, cfg.eval.seed).summary()
    assert ours == theirs
    assert ours["episodes"] == 6 and 0 < ours["mean_steps"] <= 50


def test_sb3_policy_in_the_batched_evaluation_flies_as_in_the_gym_env():
    """Episode 0 of the evaluation (starts from cfg.eval.seed) equals stepping the gym env the agent
    trained in, reset with the same seed and driven by model.predict: same return, same success."""
    import torch
    from stable_baselines3 import TD3

    torch.set_num_threads(1)
    cfg = dataclasses.replace(smoke_config(), eval=dataclasses.replace(smoke_config().eval, episodes=1))
    env = bl.make_env(cfg)
    model = TD3("MlpPolicy", env, seed=1, device="cpu", learning_starts=10, batch_size=16,
                policy_kwargs={"net_arch": [16]})  # fmt: skip
    model.learn(60)
    summary = bl.evaluate_batch_policy(cfg, bl.sb3_batch_policy(model, env.observation_space))
    obs, _ = env.reset(seed=cfg.eval.seed)
    total, done, steps = 0.0, False, 0
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        steps += 1
        done = terminated or truncated
    assert summary["mean_return"] == pytest.approx(total, rel=1e-9, abs=1e-9)
    assert summary["mean_steps"] == steps
    assert summary["success_rate"] == float(info["success"])


@pytest.mark.parametrize("algo", ["ddpg", "td3", "ppo", "ars-sb3"])
def test_each_baseline_trains_and_is_evaluated_on_the_shared_episodes(algo, monkeypatch):
    monkeypatch.setitem(bl.HYPERPARAMETERS, algo, {**bl.HYPERPARAMETERS[algo], **SMOKE[algo]})
    cfg = smoke_config()
    out = bl.run(algo, "hover", seed=0, limit_s=0.0, cfg=cfg)  # limit 0: stop after one chunk
    row, curve, rec = out.row, out.curve, out.recorder
    assert len(curve) == 1 and curve[0]["eval_episodes"] == cfg.eval.episodes
    assert row["timesteps"] >= SMOKE[algo]["eval_every"] and row["episodes"] == rec.episodes > 0
    # training episodes are 1 s long (50 control steps) or end early, and sum to the env steps
    assert all(1 <= n <= 50 for n in rec.lengths) and sum(rec.lengths) <= row["timesteps"]
    assert row["stop"] == ("success" if row["success"] else "limit")
    assert row["success"] == (row["final_success_rate"] >= cfg.eval.success_target)
    rate = row["final_success_rate"]
    assert rate * cfg.eval.episodes == pytest.approx(round(rate * cfg.eval.episodes))


def test_arsquad_runs_under_the_same_protocol_and_records_training_episodes():
    cfg = smoke_config()
    cfg = dataclasses.replace(cfg, ars=dataclasses.replace(cfg.ars, n_directions=4, top_directions=2))
    out = bl.run("arsquad", "hover", seed=0, limit_s=0.0, record=True, cfg=cfg)
    # one chunk of 5 iterations of 2N = 8 rollouts each, every one recorded with its positions
    assert out.row["episodes"] == 5 * 8 == len(out.recorder.positions)
    assert out.row["timesteps"] == sum(out.recorder.lengths)
    first = out.recorder.positions[0]
    assert first.shape == (out.recorder.lengths[0] + 1, 3)
    np.testing.assert_allclose(first[0], cfg_start(cfg), atol=0.5 + 1e-6)  # randomised within 0.5 m


def cfg_start(cfg):
    return np.asarray(build_spec(cfg).task.start_position_enu_m)


def test_tables_and_curves_round_trip(tmp_path):
    rows = [
        {"algo": "ddpg", "task": "hover", "seed": s, "success": s == 0, "episodes_to_success": 10 if s == 0 else "",
         "steps_to_success": 2500 if s == 0 else "", "wall_s_to_success": 12.0 if s == 0 else "",
         "success_at_1000_episodes": "", "final_success_rate": 1.0 if s == 0 else 0.2, "final_mean_return": -5.0,
         "episodes": 10, "timesteps": 2500, "wall_s": 12.0, "limit_s": 20.0, "stop": "success" if s == 0 else "limit"}
        for s in range(2)
    ]  # fmt: skip
    bl.write_results(tmp_path, rows)
    (summary,) = bl.summary_rows(rows)
    assert summary["runs"] == 2 and summary["successes"] == 1 and summary["median_wall_s_to_success"] == 12.0
    assert summary["mean_final_success_rate"] == pytest.approx(0.6)
    assert (tmp_path / "results.csv").read_text().count("\n") == 3
    assert "| ddpg | hover | 2 | 1 |" in (tmp_path / "summary.md").read_text()


def test_the_episode_budget_stops_a_run_at_the_first_evaluation_past_it():
    cfg = smoke_config()
    cfg = dataclasses.replace(cfg, ars=dataclasses.replace(cfg.ars, n_directions=4, top_directions=2))
    out = bl.run("arsquad", "hover", seed=0, limit_s=1e9, cfg=cfg, max_episodes=41)
    # chunks of 5 iterations x 8 rollouts: 40 episodes are under the budget, 80 reach it
    assert [c["episodes"] for c in out.curve] == [40, 80]
    assert out.row["stop"] == "episodes" and not out.row["success"]
    assert out.row["success_at_1000_episodes"] == ""  # never reached the paper's 1000
