"""Simulator throughput: full env steps (dynamics, observation, reward, termination) per second.

    python tools/bench_sim.py [--vehicle x500] [--control motors] [--seconds 2]

Prints, for the native vector env at batch 1, 64, 1024 and 4096 and for the single env, env
steps per second and simulated seconds per wall second, with the physics and control rates.
Actions are hover plus small noise, so episodes run their full length (with autoresets).
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import arsquad  # noqa: F401


def _time_loop(step, seconds: float) -> tuple[int, float]:
    step()  # warm-up (numba compile on a cold cache)
    n, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        for _ in range(10):
            step()
        n += 10
    return n, elapsed


def bench_vector(batch: int, args) -> dict:
    env = gym.make_vec("arsquad/Hover-v0", num_envs=batch, vectorization_mode="vector_entry_point",
                       vehicle=args.vehicle, control=args.control, randomize_init=True)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = (env.hover_action + rng.normal(0, 0.01, (batch, 4))).astype(np.float32)
    n, elapsed = _time_loop(lambda: env.step(actions), args.seconds)
    return _row(f"vector env, batch {batch}", n * batch / elapsed, env.spec_)


def bench_single(args) -> dict:
    env = gym.make("arsquad/Hover-v0", vehicle=args.vehicle, control=args.control, randomize_init=True)
    env.reset(seed=0)
    a = env.unwrapped.hover_action

    def step():
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()

    n, elapsed = _time_loop(step, args.seconds)
    return _row("single env (gym.make, wrappers included)", n / elapsed, env.unwrapped.spec_)


def _row(name: str, steps_per_s: float, spec) -> dict:
    return {
        "case": name,
        "env_steps_per_s": round(steps_per_s),
        "sim_s_per_wall_s": round(steps_per_s * spec.task.control_dt_s, 1),
        "physics_rate_hz": spec.params.physics_rate_hz,
        "control_rate_hz": spec.task.control_rate_hz,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicle", default="x500")
    p.add_argument("--control", default="motors", choices=("motors", "ctbr"))
    p.add_argument("--seconds", type=float, default=2.0, help="wall time per measurement")
    p.add_argument("--batches", default="1,64,1024,4096")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows = [bench_vector(int(b), args) for b in args.batches.split(",")] + [bench_single(args)]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"vehicle {args.vehicle}, control {args.control}, physics {rows[0]['physics_rate_hz']:.0f} Hz, "
          f"control {rows[0]['control_rate_hz']:.0f} Hz")
    print(f"{'case':<42} {'env steps/s':>12} {'sim s / wall s':>15}")
    for r in rows:
        print(f"{r['case']:<42} {r['env_steps_per_s']:>12,} {r['sim_s_per_wall_s']:>15,.1f}")


if __name__ == "__main__":
    main()
