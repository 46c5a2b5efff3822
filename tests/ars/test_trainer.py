"""Training runs: determinism, resume, run folder, a real training run to hover success."""

import csv
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from arsquad.ars import policy as pol
from arsquad.ars.config import load_train_config
from arsquad.ars.trainer import LOG_COLUMNS, RunError, Trainer
from arsquad.tasks.trace import load_traces


def small_config(**ars):
    cfg = load_train_config("hover-x500-motors")
    return dataclasses.replace(
        cfg,
        ars=dataclasses.replace(cfg.ars, iterations=12, n_directions=4, top_directions=2, **ars),
        eval=dataclasses.replace(cfg.eval, every=4, episodes=6, trace_episodes=2),
        checkpoint_every=3,
    )


def test_seeded_runs_are_identical_and_seeds_differ(tmp_path):
    a = Trainer.create(small_config(), tmp_path / "a").run()
    b = Trainer.create(small_config(), tmp_path / "b").run()
    c = Trainer.create(dataclasses.replace(small_config(), seed=1), tmp_path / "c").run()
    np.testing.assert_array_equal(a.policy.weights, b.policy.weights)
    np.testing.assert_array_equal(a.policy.obs_std, b.policy.obs_std)
    assert a.timesteps == b.timesteps
    assert not np.array_equal(a.policy.weights, c.policy.weights)


def test_resume_gives_the_same_policy_as_an_uninterrupted_run(tmp_path):
    full = Trainer.create(small_config(), tmp_path / "full").run()
    first = Trainer.create(small_config(), tmp_path / "split").run(stop_after=5)
    assert first.iterations == 5 and not (tmp_path / "split" / "policy.yaml").exists()
    resumed = Trainer.resume(tmp_path / "split")
    assert resumed.state.iteration == 5
    second = resumed.run()
    assert second.iterations == 12
    np.testing.assert_array_equal(second.policy.weights, full.policy.weights)
    np.testing.assert_array_equal(second.policy.obs_mean, full.policy.obs_mean)
    assert second.timesteps == full.timesteps
    with open(tmp_path / "split" / "log.csv") as f_split, open(tmp_path / "full" / "log.csv") as f_full:
        split_rows, full_rows = list(csv.DictReader(f_split)), list(csv.DictReader(f_full))
    assert [r["iteration"] for r in split_rows] == [r["iteration"] for r in full_rows]
    for rs, rf in zip(split_rows, full_rows):
        assert {k: v for k, v in rs.items() if k != "wall_s"} == {k: v for k, v in rf.items() if k != "wall_s"}


def test_run_folder_contents(tmp_path):
    run = tmp_path / "run"
    result = Trainer.create(small_config(), run).run()
    assert yaml.safe_load((run / "config.yaml").read_text())["name"] == "hover-x500-motors"
    with open(run / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == LOG_COLUMNS
    assert [int(r["iteration"]) for r in rows] == list(range(13))
    assert all(r["eval_success_rate"] for r in rows if int(r["iteration"]) % 4 == 0)
    steps = [int(r["timesteps"]) for r in rows]
    assert steps == sorted(steps) and steps[-1] == result.timesteps
    traces = load_traces(run / "traces" / "eval_0012.npz")
    assert len(traces) >= 2
    t = traces[0]
    assert t.position_enu_m.shape == (len(t), 3) and np.isfinite(t.reward[1:]).all()
    p = pol.load(run / "policy.yaml")
    assert p.provenance["iterations"] == 12 and p.provenance["seed"] == 0
    assert not list(run.rglob("*.tmp"))  # atomic writes leave no temporaries
    with pytest.raises(RunError, match="exists"):
        Trainer.create(small_config(), run)


def test_short_real_training_reaches_hover_success_on_x500(tmp_path):
    """From a zero policy to >= 95% success over 100 randomised evaluation episodes."""
    cfg = load_train_config("hover-x500-motors")
    result = Trainer.create(cfg, tmp_path / "x500").run(until_success=True)
    assert result.reached_target, result.eval_summary
    assert result.eval_summary["success_rate"] >= 0.95 and result.eval_summary["episodes"] == 100
    # the saved policy flies as well through `arsquad eval` (fresh episodes, another seed)
    out = subprocess.run(
        [sys.executable, "-m", "arsquad.cli", "eval", str(tmp_path / "x500" / "policy.yaml"),
         "--episodes", "100", "--randomize", "--seed", "7", "--json"],
        capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    summary = json.loads(out.stdout)
    assert summary["success_rate"] >= 0.9 and summary["crashes"] == 0
    for key in ("episodes", "success_rate", "mean_return", "std_return", "rms_position_error_m", "crashes"):
        assert key in summary


def test_run_folder_writes_keep_their_order_and_a_failed_write_is_raised(tmp_path):
    """Checkpoints, the log and the trace files are written on a background thread: in order, on
    disk by flush(), and a write that fails is raised there (the writes after it are not made)."""
    from arsquad.ars.policy import atomic_write_text
    from arsquad.ars.trainer import _FileWriter

    w = _FileWriter()
    for i in range(50):
        w.call(atomic_write_text, tmp_path / "a.txt", str(i))
    w.flush()
    assert (tmp_path / "a.txt").read_text() == "49"
    (tmp_path / "file").write_text("x")
    w.call(atomic_write_text, tmp_path / "file" / "b.txt", "its folder is a file")
    w.call(atomic_write_text, tmp_path / "c.txt", "after the failure")
    with pytest.raises(OSError):
        w.flush()
    assert not (tmp_path / "c.txt").exists()
    w.call(atomic_write_text, tmp_path / "d.txt", "again")
    w.flush()
    assert (tmp_path / "d.txt").read_text() == "again"
