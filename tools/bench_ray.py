"""The Ray backend's cost on this machine, and what it buys on a cluster (issue 11; docs/ray.md).

(a) Per-iteration wall time of algorithm.iterate on LocalBackend and on RayBackend (2 workers of
    a local 2-CPU Ray cluster) at N = 32 and N = 512 directions; Ray's overhead = its iteration
    wall time minus the slowest shard's compute time (measured inside the worker).
(b) With --sweep: the 100-seed hover sweep on the local pool (2 processes) and on Ray tasks
    (2 CPUs); minutes.
(c) A simulated scaling table for 8, 64 and 512 workers: the measured per-direction compute
    time, per-iteration overhead and shard transfer sizes (pickled), extrapolated with an
    assumed network (--bandwidth-mbit, --rtt-ms); the sweep's from the measured run times
    (with --sweep), scheduled longest first.

    .venv/bin/python tools/bench_ray.py [--sweep] [--iterations 10] [--json out.json]
The figures depend on the machine's load: say whether it was busy when you quote them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def iteration_times(cfg, backend, table, iterations: int) -> tuple[list[float], list[list[float]]]:
    """Wall time of each iteration (after one warm-up iteration) and the shards' compute times."""
    from arsquad.ars import algorithm
    from arsquad.sim.control import ACTION_SIZE
    from arsquad.tasks.core import O

    state = algorithm.initial_state((ACTION_SIZE, O.SIZE), cfg.seed)
    state, _ = algorithm.iterate(state, cfg.ars, table, backend)
    walls, shards = [], []
    for _ in range(iterations):
        t0 = time.perf_counter()
        state, _ = algorithm.iterate(state, cfg.ars, table, backend)
        walls.append(time.perf_counter() - t0)
        shards.append(list(getattr(backend, "last_shard_s", [])))
    return walls, shards


def shard_bytes(cfg, table, n_per_shard: int) -> tuple[int, int]:
    """Pickled size of one shard's request (M, offsets, nu, normalisation, starts) and reply."""
    from arsquad.ars.trainer import build_spec, local_backend

    spec = build_spec(cfg)
    local = local_backend(spec, cfg.ars, table)
    rng = np.random.default_rng(0)
    weights = np.zeros((4, 13))
    offsets = table.sample_offsets(rng, n_per_shard, weights.size)
    starts = local.sample_starts(n_per_shard, rng)
    request = pickle.dumps((weights, offsets, cfg.ars.noise, np.zeros(13), np.ones(13), starts), protocol=5)
    reply = pickle.dumps((np.zeros(2 * n_per_shard), np.zeros(2 * n_per_shard, dtype=np.int64), (1, np.zeros(13), np.zeros(13)), 0.0), protocol=5)
    return len(request), len(reply)


def call_cost_s(backend, calls: int = 400) -> float:
    """The driver's time per actor call (submitted back to back, then all collected): what each
    extra shard costs an iteration."""
    ray = backend.ray
    actor = backend.actors[0]
    t0 = time.perf_counter()
    ray.get([actor.status.remote() for _ in range(calls)], timeout=120)
    return (time.perf_counter() - t0) / calls


def bench_iterations(config: str, directions: list[int], iterations: int) -> list[dict]:
    from arsquad.ars import ray_backend as rb
    from arsquad.ars.config import load_train_config
    from arsquad.ars.noise import NoiseTable
    from arsquad.ars.trainer import build_spec, local_backend

    rows = []
    rb.connect(None, 2)
    try:
        for n in directions:
            base = load_train_config(config)
            cfg = dataclasses.replace(base, ars=dataclasses.replace(base.ars, n_directions=n, top_directions=min(n, base.ars.top_directions)))
            spec, table = build_spec(cfg), NoiseTable(cfg.seed, cfg.ars.noise_table_size)
            its = max(2, iterations if n <= 64 else iterations // 4)
            local_walls, _ = iteration_times(cfg, local_backend(spec, cfg.ars, table), table, its)
            backend = rb.RayBackend(spec, cfg.ars, table, 2)
            try:
                ray_walls, shards = iteration_times(cfg, backend, table, its)
                call_ms = 1e3 * call_cost_s(backend)
            finally:
                backend.close()
            overhead = [w - max(s) for w, s in zip(ray_walls, shards)]
            per_dir = [max(s) / math.ceil(n / 2) for s in shards]  # one worker: ceil(N/2) directions
            req, rep = shard_bytes(cfg, table, math.ceil(n / 2))
            rows.append({
                "n_directions": n, "iterations": its,
                "local_ms": 1e3 * float(np.median(local_walls)), "ray_ms": 1e3 * float(np.median(ray_walls)),
                "slowest_shard_ms": 1e3 * float(np.median([max(s) for s in shards])),
                "ray_overhead_ms": 1e3 * float(np.median(overhead)),
                "compute_ms_per_direction": 1e3 * float(np.median(per_dir)),
                "request_bytes_per_shard": req, "reply_bytes_per_shard": rep, "driver_ms_per_call": call_ms,
            })  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
    finally:
        rb.disconnect()
    return rows


def bench_sweep(config: str, seeds: int) -> dict:
    from arsquad.ars import ray_sweep
    from arsquad.ars import sweep as sw
    from arsquad.ars.config import load_train_config

    base = load_train_config(config)
    chosen = sw.draw_seeds(seeds, 0, 1000, 0)
    out = {}
    with tempfile.TemporaryDirectory(prefix="bench-ray-") as tmp:
        local = sw.sweep(base, chosen, Path(tmp) / "local", workers=2)
        out["local_pool_s"] = local.wall_s
        with ray_sweep.session(None, 2) as (runner, workers):
            on_ray = sw.sweep(base, chosen, Path(tmp) / "ray", workers=workers, runner=runner)
        out["ray_s"] = on_ray.wall_s
        out["run_wall_s"] = sorted(r["wall_s"] for r in local.rows)
        out["same_rows"] = [{k: v for k, v in r.items() if k != "wall_s"} for r in sw.read_runs(Path(tmp) / "local")] == [
            {k: v for k, v in r.items() if k != "wall_s"} for r in sw.read_runs(Path(tmp) / "ray")
        ]
    print(json.dumps({k: v for k, v in out.items() if k != "run_wall_s"}), flush=True)
    return out


def lpt_makespan(times: list[float], workers: int, per_task_s: float) -> float:
    """Longest-processing-time-first schedule of `times` on `workers`: the finish of the last."""
    loads = [0.0] * workers
    for t in sorted(times, reverse=True):
        i = loads.index(min(loads))
        loads[i] += t + per_task_s
    return max(loads)


def scaling_table(rows: list[dict], sweep: dict | None, bandwidth_mbit: float, rtt_ms: float) -> str:
    """Extrapolated iteration time for N = 32, 512, 1024 directions on 8, 64, 512 workers."""
    per_dir_ms = float(np.median([r["compute_ms_per_direction"] for r in rows if r["n_directions"] >= 512] or [rows[-1]["compute_ms_per_direction"]]))
    per_shard_overhead_ms = float(np.median([r["driver_ms_per_call"] for r in rows]))  # dispatch and collection of one shard
    # the rest of the measured overhead (2 shards) is paid once per iteration, whatever the workers
    fixed_ms = max(0.0, float(min(r["ray_overhead_ms"] for r in rows)) - 2 * per_shard_overhead_ms)
    req_per_dir = rows[-1]["request_bytes_per_shard"] / math.ceil(rows[-1]["n_directions"] / 2)
    lines = [
        f"assumed network: {bandwidth_mbit:g} Mbit/s, {rtt_ms:g} ms round trip; measured: {per_dir_ms:.3f} ms compute per "
        f"direction (+ and - rollouts), {per_shard_overhead_ms:.2f} ms driver time per shard, {fixed_ms:.1f} ms fixed per "
        f"iteration, ~{req_per_dir:.0f} B per direction sent",
        "",
        "| directions N | workers | directions per shard | compute ms | overhead ms | transfer ms | iteration ms | speed-up vs 1 worker |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n in (32, 512, 1024):
        one = n * per_dir_ms
        for w in (8, 64, 512):
            shards = min(n, w)
            per_shard = math.ceil(n / shards)
            compute = per_shard * per_dir_ms
            overhead = fixed_ms + shards * per_shard_overhead_ms + rtt_ms
            transfer = 8e3 * (n * req_per_dir + shards * 400) / (bandwidth_mbit * 1e6)
            total = compute + overhead + transfer
            lines.append(f"| {n} | {w} | {per_shard} | {compute:.1f} | {overhead:.1f} | {transfer:.2f} | {total:.1f} | {one / total:.1f}x |")
    if sweep:
        times = sweep["run_wall_s"]
        lines += ["", f"100-seed sweep ({len(times)} runs measured here, single-threaded, median {np.median(times):.1f} s, max {max(times):.1f} s), longest first:", "",
                  "| workers | makespan s | speed-up vs the 2-process pool |", "|---|---|---|"]  # fmt: skip
        pool = sweep["local_pool_s"]
        for w in (8, 64, 512):
            m = lpt_makespan(times, w, per_task_s=0.5)  # a task's start on a warm cluster, assumed
            lines.append(f"| {w} | {m:.1f} | {pool / m:.1f}x |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="hover-x500-motors", help="training config of the iteration benchmark")
    p.add_argument("--iterations", type=int, default=10, help="timed iterations at N = 32 (a quarter of them at N = 512)")
    p.add_argument("--sweep", action="store_true", help="also time the 100-seed sweep, local pool vs Ray (minutes)")
    p.add_argument("--sweep-config", default="hover-udacity-motors")
    p.add_argument("--seeds", type=int, default=100)
    p.add_argument("--bandwidth-mbit", type=float, default=1000.0, help="network assumed by the scaling table")
    p.add_argument("--rtt-ms", type=float, default=0.5, help="round trip assumed by the scaling table")
    p.add_argument("--json", metavar="FILE", help="write every figure as JSON")
    args = p.parse_args(argv)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    print(f"load average at start: {os.getloadavg()} on {os.cpu_count()} cores", flush=True)
    rows = bench_iterations(args.config, [32, 512], args.iterations)
    print("\n| N | local ms/it | Ray ms/it (2 workers) | slowest shard ms | Ray overhead ms | request B/shard | reply B/shard |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['n_directions']} | {r['local_ms']:.1f} | {r['ray_ms']:.1f} | {r['slowest_shard_ms']:.1f} | "
              f"{r['ray_overhead_ms']:.1f} | {r['request_bytes_per_shard']} | {r['reply_bytes_per_shard']} |")  # fmt: skip
    sweep = bench_sweep(args.sweep_config, args.seeds) if args.sweep else None
    if sweep:
        ratio = sweep["ray_s"] / sweep["local_pool_s"]
        print(f"\nsweep of {args.seeds} seeds: local pool {sweep['local_pool_s']:.1f} s, Ray {sweep['ray_s']:.1f} s ({ratio:.2f}x), same rows: {sweep['same_rows']}")
    print()
    print(scaling_table(rows, sweep, args.bandwidth_mbit, args.rtt_ms))
    print(f"\nload average at end: {os.getloadavg()}")
    if args.json:
        Path(args.json).write_text(json.dumps({"iterations": rows, "sweep": sweep}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
