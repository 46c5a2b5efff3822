"""Wall-clock from a zero policy to hover success, ARS on the built-in simulator.

    python tools/bench_train.py [--seeds 5] [--configs hover-x500-motors,hover-x500-ctbr,hover-udacity-motors]
                                [--without-delay] [--crossover] [--first-iteration]

For each shipped config and seed: train with --until-success (success rate >= the config's
target, 0.95, over 100 randomised evaluation episodes; evaluations every 10 iterations are
included in the wall time), one run at a time. Prints per run and the median over seeds, the
time per iteration (training rollouts only, and with evaluations) and the process's CPU time
(less sensitive to a busy machine than the wall time), next to the figures measured before the
fused rollouts (BEFORE). --without-delay trains without the configs' action_delay_s, as the
configs were when BEFORE was measured. --crossover times one fused rollout on 1 and 2 threads
over batch sizes (where ars.fused.PARALLEL_MIN_EPISODES comes from). --first-iteration times, in
fresh processes, the wall time from launching `arsquad train hover-x500-motors` to the end of its
first ARS iteration (interpreter start, imports, loading the cached kernels and the first
evaluation of 100 episodes included), and which heavy modules the process had loaded by then.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import tempfile
import time
from pathlib import Path

from arsquad.ars import algorithm
from arsquad.ars.config import load_train_config
from arsquad.ars.trainer import Trainer

DEFAULT_CONFIGS = "hover-x500-motors,hover-x500-ctbr,hover-udacity-motors"
# median seconds to success over seeds 0-4 before the fused rollouts (commit 3023aba, this 2-core
# machine, configs without action delay, one other heavy process running)
BEFORE = {"hover-x500-motors": 5.09, "hover-x500-ctbr": 9.61, "hover-udacity-motors": 5.58}


def one_run(name: str, seed: int, folder: Path, without_delay: bool = False) -> dict:
    cfg = dataclasses.replace(load_train_config(name), seed=seed)
    if without_delay:
        overrides = {k: v for k, v in cfg.task_overrides.items() if k != "action_delay_s"}
        cfg = dataclasses.replace(cfg, task_overrides=overrides)
    trainer = Trainer.create(cfg, folder / f"{name}-{seed}")
    iterate = algorithm.iterate
    spent = []

    def timed(*a, **k):  # time the ARS iterations alone (rollouts + update), not evaluations
        t0 = time.perf_counter()
        out = iterate(*a, **k)
        spent.append(time.perf_counter() - t0)
        return out

    algorithm.iterate = timed
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        result = trainer.run(until_success=True)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        algorithm.iterate = iterate
    return {
        "config": name,
        "seed": seed,
        "reached": result.reached_target,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "iterations": result.iterations,
        "env_steps": result.timesteps,
        "success_rate": result.eval_summary["success_rate"],
        "iteration_ms": round(1000 * statistics.mean(spent), 1),
        "iteration_with_eval_ms": round(1000 * wall / max(result.iterations, 1), 1),
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--configs", default=DEFAULT_CONFIGS)
    p.add_argument("--without-delay", action="store_true", help="train without the configs' action_delay_s")
    p.add_argument("--crossover", action="store_true", help="only time fused rollouts on 1 and 2 threads")
    p.add_argument("--first-iteration", action="store_true", help="only time `arsquad train` to its first iteration")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.first_iteration:
        first_iteration()
        return
    # compile every kernel before any timing (a no-op when tools/setup.sh warmed numba's cache)
    from arsquad.warmup import warm

    warm()
    if args.crossover:
        crossover()
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.configs.split(","):
            for seed in range(args.seeds):
                rows.append(one_run(name, seed, Path(tmp), args.without_delay))
                if not args.json:
                    r = rows[-1]
                    print(f"{name:<24} seed {seed}: {'success' if r['reached'] else 'NOT reached'} "
                          f"in {r['wall_s']:6.2f} s ({r['cpu_s']:.2f} s CPU), {r['iterations']:4d} iterations, {r['env_steps']:,} env steps, "
                          f"{r['iteration_ms']:.1f} ms/iteration ({r['iteration_with_eval_ms']:.1f} with evaluations)",
                          flush=True)  # fmt: skip
    summary = []
    for name in args.configs.split(","):
        runs = [r for r in rows if r["config"] == name]
        walls = [r["wall_s"] if r["reached"] else float("inf") for r in runs]
        summary.append({
            "config": name,
            "median_wall_s_to_success": statistics.median(walls),
            "median_cpu_s": statistics.median(r["cpu_s"] for r in runs),
            "before_s": BEFORE.get(name),
            "reached": sum(r["reached"] for r in runs),
            "seeds": len(runs),
            "median_iterations": statistics.median(r["iterations"] for r in runs),
            "mean_iteration_ms": round(statistics.mean(r["iteration_ms"] for r in runs), 1),
        })  # fmt: skip
    if args.json:
        print(json.dumps({"runs": rows, "summary": summary}, indent=2))
        return
    print()
    for s in summary:
        before = f", before {s['before_s']:.2f} s ({s['before_s'] / s['median_wall_s_to_success']:.1f}x)" if s["before_s"] else ""
        print(f"{s['config']:<24} median {s['median_wall_s_to_success']:.2f} s to success{before} "
              f"({s['reached']}/{s['seeds']} seeds reached), median {s['median_cpu_s']:.2f} s CPU, "
              f"median {s['median_iterations']} iterations, {s['mean_iteration_ms']} ms per iteration")  # fmt: skip


# run as `python -c`: `arsquad train` (cli.main) whose first ARS iteration prints the wall clock
# and the heavy modules loaded, then ends the process
_FIRST_ITERATION = """
import os, sys, time
from arsquad.ars import algorithm
iterate = algorithm.iterate
def first(*args, **kwargs):
    out = iterate(*args, **kwargs)
    heavy = [m for m in ("numba", "gymnasium", "yaml", "matplotlib", "rerun", "scipy", "torch", "ray", "pymavlink") if m in sys.modules]
    print(time.time(), time.process_time(), ",".join(heavy), flush=True)
    os._exit(0)
algorithm.iterate = first
from arsquad import cli
cli.main(["train", "hover-x500-motors", "--out", sys.argv[1], "--quiet"])
"""


def first_iteration(runs: int = 7) -> None:
    """Median wall time from launching `arsquad train hover-x500-motors` to its first iteration
    (numba's cache warmed first, as tools/setup.sh leaves it)."""
    import subprocess
    import sys

    from arsquad.warmup import warm

    warm()
    walls, cpus = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            t0 = time.time()
            out = subprocess.run([sys.executable, "-c", _FIRST_ITERATION, str(Path(tmp) / f"run{i}")],
                                 capture_output=True, text=True, timeout=300, check=True)  # fmt: skip
            t_end, cpu, heavy = out.stdout.split()
            walls.append(float(t_end) - t0)
            cpus.append(float(cpu))
            print(f"run {i}: first iteration after {walls[-1]:.3f} s ({cpus[-1]:.3f} s CPU); loaded: {heavy}", flush=True)
    print(f"median {statistics.median(walls):.3f} s to the first iteration ({statistics.median(cpus):.3f} s CPU), target <= 1 s")


def crossover(batches=(4, 8, 16, 32, 64, 128, 256, 512), repeats: int = 7) -> None:
    """Median wall time of one fused rollout (hover-x500-motors' shipped policy, randomised
    starts, 250 control steps) on one thread and split over two."""
    import os

    import numpy as np

    from arsquad.ars import evaluate, fused
    from arsquad.ars.policy import load
    from arsquad.tasks import episode

    policy = load("hover-x500-motors")
    spec = evaluate.policy_spec(policy, randomize=True)
    lin = (policy.weights, policy.action_offset, policy.obs_mean, policy.inv_std)
    saved, saved_env = fused.PARALLEL_MIN_EPISODES, os.environ.get("NUMBA_NUM_THREADS")
    fused.PARALLEL_MIN_EPISODES = 1
    try:
        print(f"{'episodes':>8} {'1 thread ms':>12} {'2 threads ms':>13}")
        for n in batches:
            eps, _ = episode.reset(spec, np.random.default_rng(0), n)
            row = []
            for threads in ("1", "2"):
                os.environ["NUMBA_NUM_THREADS"] = threads
                times = []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    fused.rollout_linear(spec, eps, *lin)
                    times.append(time.perf_counter() - t0)
                row.append(1000 * statistics.median(times))
            print(f"{n:>8} {row[0]:>12.2f} {row[1]:>13.2f}")
    finally:
        fused.PARALLEL_MIN_EPISODES = saved
        if saved_env is None:
            os.environ.pop("NUMBA_NUM_THREADS", None)
        else:
            os.environ["NUMBA_NUM_THREADS"] = saved_env


if __name__ == "__main__":
    main()
