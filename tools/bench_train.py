"""Wall-clock from a zero policy to hover success, ARS on the built-in simulator.

    python tools/bench_train.py [--seeds 5] [--configs hover-x500-motors,hover-x500-ctbr,hover-udacity-motors]

For each shipped config and seed: train with --until-success (success rate >= the config's
target, 0.95, over 100 randomised evaluation episodes; evaluations every 10 iterations are
included in the wall time), one run at a time. Prints per run and the median over seeds, and the
time per iteration (training rollouts only, and with evaluations).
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


def one_run(name: str, seed: int, folder: Path) -> dict:
    cfg = dataclasses.replace(load_train_config(name), seed=seed)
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
        t0 = time.perf_counter()
        result = trainer.run(until_success=True)
        wall = time.perf_counter() - t0
    finally:
        algorithm.iterate = iterate
    return {
        "config": name,
        "seed": seed,
        "reached": result.reached_target,
        "wall_s": round(wall, 2),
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
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    # compile the dynamics kernel before any timing (numba caches it on disk afterwards)
    load_train_config("hover-x500-motors")
    from arsquad.sim import dynamics
    from arsquad.sim.vehicle import load_vehicle

    v = load_vehicle("x500")
    dynamics.step(dynamics.hover_state(v), [[0.5] * 4], v, "motors")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.configs.split(","):
            for seed in range(args.seeds):
                rows.append(one_run(name, seed, Path(tmp)))
                if not args.json:
                    r = rows[-1]
                    print(f"{name:<24} seed {seed}: {'success' if r['reached'] else 'NOT reached'} "
                          f"in {r['wall_s']:6.2f} s, {r['iterations']:4d} iterations, {r['env_steps']:,} env steps, "
                          f"{r['iteration_ms']:.1f} ms/iteration ({r['iteration_with_eval_ms']:.1f} with evaluations)",
                          flush=True)  # fmt: skip
    summary = []
    for name in args.configs.split(","):
        runs = [r for r in rows if r["config"] == name]
        walls = [r["wall_s"] if r["reached"] else float("inf") for r in runs]
        summary.append({
            "config": name,
            "median_wall_s_to_success": statistics.median(walls),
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
        print(f"{s['config']:<24} median {s['median_wall_s_to_success']:.2f} s to success "
              f"({s['reached']}/{s['seeds']} seeds reached), median {s['median_iterations']} iterations, "
              f"{s['mean_iteration_ms']} ms per iteration")  # fmt: skip


if __name__ == "__main__":
    main()
