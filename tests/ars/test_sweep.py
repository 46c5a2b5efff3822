"""`arsquad sweep`: seed drawing, grid parsing, the tables' statistics, and a short real sweep on
a process pool whose rows agree with the run folders and with in-process training runs."""

import csv
import dataclasses
import json
import os

import numpy as np
import pytest
import yaml

from arsquad import config
from arsquad.ars import sweep as sw
from arsquad.ars.config import load_train_config
from arsquad.ars.trainer import Trainer
from arsquad.errors import UserError


def tiny_config():
    """Hover from the exact start (the zero policy = the hover command holds it), 6 iterations at
    most, evaluated every 2: a gentle step size succeeds at the first evaluation, a violent one
    does not, so the sweep sees both outcomes within a second of training."""
    cfg = load_train_config("hover-udacity-motors")
    return dataclasses.replace(
        cfg,
        randomize_init=False,
        task_overrides={"runtime_s": 1.0},
        ars=dataclasses.replace(cfg.ars, iterations=6, n_directions=4, top_directions=2, step_size=1e-4),
        eval=dataclasses.replace(cfg.eval, every=2, episodes=4, trace_episodes=1),
        checkpoint_every=2,
    )


GENTLE = sw.Point("gentle", {"step_size": 1e-4, "noise": 0.01})
VIOLENT = sw.Point("violent", {"step_size": 50.0, "noise": 2.0})


def test_seeds_are_distinct_uniform_in_range_and_reproducible_from_the_recorded_rng_seed():
    seeds = sw.draw_seeds(100, 0, 1000, rng_seed=0)
    assert len(set(seeds)) == 100 and all(0 <= s < 1000 for s in seeds)
    assert seeds == sw.draw_seeds(100, 0, 1000, rng_seed=0)
    assert seeds != sw.draw_seeds(100, 0, 1000, rng_seed=1)
    # uniform over the range: all of a 10-seed range is drawn, and a big draw covers each decile
    assert sw.draw_seeds(10, 5, 15, rng_seed=3) == list(range(5, 15))
    many = np.array(sw.draw_seeds(900, 0, 1000, rng_seed=2))
    assert np.all(np.bincount(many // 100, minlength=10) >= 80)


@pytest.mark.parametrize(
    "call",
    [
        lambda: sw.draw_seeds(11, 0, 10, 0),
        lambda: sw.draw_seeds(0, 0, 10, 0),
        lambda: sw.parse_seed_range("0-1000"),
        lambda: sw.parse_seed_range("10:10"),
        lambda: sw.parse_grid("alpha=0.1"),
        lambda: sw.parse_grid("n_directions=8.5"),
        lambda: sw.parse_grid("noise="),
        lambda: sw.grid_points({"n_directions": [2], "top_directions": [4]}, load_train_config("hover-udacity-motors")),
    ],
)
def test_bad_arguments_are_one_line_user_errors(call):
    with pytest.raises(UserError) as err:
        call()
    assert "\n" not in str(err.value)


def test_grid_is_the_cartesian_product_without_invalid_top_b():
    grid = sw.parse_grid("step_size=0.01,0.03; n_directions=8,16; top_directions=4,16")
    assert grid == {"step_size": [0.01, 0.03], "n_directions": [8, 16], "top_directions": [4, 16]}
    points, skipped = sw.grid_points(grid, load_train_config("hover-udacity-motors"))
    assert len(points) == 6 and skipped == ["a0.01-N8-b16", "a0.03-N8-b16"]
    assert all(p.overrides["top_directions"] <= p.overrides["n_directions"] for p in points)
    assert len({p.label for p in points}) == 6


def test_summary_statistics_are_over_the_successful_runs_only():
    base = load_train_config("hover-udacity-motors")
    rows = [
        {"label": "base", "seed": s, "success": ok, "iterations": it, "timesteps": it * 10, "wall_s": it / 10}
        for s, (ok, it) in enumerate([(True, 10), (True, 20), (True, 30), (True, 40), (False, 600)])
    ]
    (row,) = sw.summarize(rows, [sw.BASE], base)
    assert row["runs"] == 5 and row["successes"] == 4 and row["success_fraction"] == 0.8
    assert (row["iterations_q25"], row["iterations_median"], row["iterations_q75"]) == (17.5, 25.0, 32.5)
    assert row["timesteps_median"] == 250.0 and row["wall_s_median"] == pytest.approx(2.5)
    (none,) = sw.summarize([dict(r, success=False) for r in rows], [sw.BASE], base)
    assert none["success_fraction"] == 0 and np.isnan(none["iterations_median"])


def test_a_short_sweep_on_two_workers_matches_its_run_folders_and_in_process_runs(tmp_path):
    base = tiny_config()
    seeds = sw.draw_seeds(3, 0, 1000, rng_seed=7)
    rows_seen = []
    env_before = {v: os.environ.get(v) for v in sw.THREAD_VARS}
    result = sw.sweep(base, seeds, tmp_path / "out", [GENTLE, VIOLENT], workers=2,
                      meta={"rng_seed": 7}, progress=rows_seen.append)  # fmt: skip
    out = result.out
    assert {v: os.environ.get(v) for v in sw.THREAD_VARS} == env_before  # this process: untouched
    assert len(result.rows) == len(rows_seen) == 6
    runs = sw.read_runs(out)
    assert [(r["label"], r["seed"]) for r in runs] == [(p.label, s) for p in (GENTLE, VIOLENT) for s in seeds]
    for r in runs:
        # the row is what the run folder says: the log's last row and the final policy
        run_dir = out / "runs" / f"{r['label']}-seed{r['seed']}"
        with (run_dir / "log.csv").open() as f:
            last = list(csv.DictReader(f))[-1]
        assert (int(last["iteration"]), int(last["timesteps"])) == (r["iterations"], r["timesteps"])
        assert float(last["eval_success_rate"]) == r["eval_success_rate"]
        assert r["success"] == (r["eval_success_rate"] >= base.eval.success_target)
        assert r["eval_episodes"] == base.eval.episodes
        assert yaml.safe_load((run_dir / "config.yaml").read_text())["seed"] == r["seed"]
        assert (run_dir / "policy.yaml").exists()
    gentle = [r for r in runs if r["label"] == "gentle"]
    violent = [r for r in runs if r["label"] == "violent"]
    assert all(r["success"] and r["iterations"] == 2 for r in gentle)  # stopped at the first evaluation
    assert not any(r["success"] for r in violent) and all(r["iterations"] == 6 for r in violent)
    # a worker's run equals the same run trained in this process
    cfg = dataclasses.replace(VIOLENT.apply(base), seed=seeds[0])
    direct = Trainer.create(cfg, tmp_path / "direct").run(until_success=True)
    assert (direct.iterations, direct.timesteps) == (violent[0]["iterations"], violent[0]["timesteps"])
    assert direct.eval_summary["mean_return"] == pytest.approx(violent[0]["eval_mean_return"], rel=1e-12)
    # the summary table and the record of what ran
    with (out / "summary.csv").open() as f:
        summary = {r["label"]: r for r in csv.DictReader(f)}
    assert float(summary["gentle"]["success_fraction"]) == 1.0
    assert float(summary["violent"]["success_fraction"]) == 0.0
    assert float(summary["gentle"]["timesteps_median"]) == np.median([r["timesteps"] for r in gentle])
    assert "| gentle |" in (out / "summary.md").read_text()
    info = json.loads((out / "sweep.json").read_text())
    assert info["seeds"] == seeds and info["rng_seed"] == 7 and info["workers"] == 2
    assert info["wall_s"] > 0 and info["config"] == config.to_dict(base)


def test_command_line_runs_a_sweep_and_reports_user_errors(tmp_path, capsys):
    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(yaml.safe_dump(config.to_dict(tiny_config()), sort_keys=False))
    out = tmp_path / "cli"
    code = sw.main([str(cfg_path), "--seeds", "2", "--seed-range", "0:10", "--rng-seed", "1",
                    "--out", str(out), "--quiet", "--grid", "noise=0.01;step_size=1e-4"])  # fmt: skip
    assert code == 0
    runs = sw.read_runs(out)
    assert [r["seed"] for r in runs] == sw.draw_seeds(2, 0, 10, 1)
    assert {r["label"] for r in runs} == {"nu0.01-a0.0001"}
    assert "success_fraction" in capsys.readouterr().out
    # the same folder again: refused, one line, exit code 2
    assert sw.main([str(cfg_path), "--seeds", "2", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "not empty" in err and "\n" not in err
    assert sw.main([str(cfg_path), "--seed-range", "5:1", "--out", str(tmp_path / "x")]) == 2


def test_add_parser_registers_the_sweep_verb():
    import argparse

    parser = argparse.ArgumentParser()
    sw.add_parser(parser.add_subparsers(dest="verb"))
    args = parser.parse_args(["sweep", "hover-udacity-motors", "--seeds", "100", "--seed-range", "0:1000"])
    assert args.func is sw.cmd_sweep and args.seeds == 100 and args.seed_range == "0:1000"
    assert args.workers == 2 and args.grid is None
