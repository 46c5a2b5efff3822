"""Simulator throughput: full env steps (dynamics, observation, reward, termination) per second.

    python tools/bench_sim.py [--vehicle x500] [--control motors] [--seconds 2] [--peer l2f]

Prints, for the native vector env at batch 1, 64, 1024 and 4096 and for the single env, env
steps per second and simulated seconds per wall second, with the physics and control rates, and
the figures measured before the fused kernels of issue 10 (BEFORE, x500 motors); for the vector
env also the Python left per step (env.step's CPU time outside its compiled call, where the
step runs on one thread). Actions are
hover plus small noise, so episodes run their full length (with autoresets).

--peer l2f (the optional extra `bench`: pip install -e ".[bench]") also times l2f's vector full
loop (step, reward, termination, observation, resets of the ended environments) with its RK4 at
dt = 10 ms, at the same batch sizes in the same run, and prints arsquad's simulated seconds per
wall second as a multiple of l2f's. Both use the same number of threads: NUMBA_NUM_THREADS if
set (also given to l2f as OMP_NUM_THREADS), else the machine's cores. --crossover times the
vector env on one and on two threads over batch sizes (where envs.vector.PARALLEL_MIN_ENVS
comes from).
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import arsquad  # noqa: F401

# env steps/s before the fused kernels (commit 3023aba, x500 motors, this 2-core machine, one
# other heavy process running): vector env at batch 1, 64, 1024, 4096, then the single env
BEFORE = {1: 13_508, 64: 359_137, 1024: 902_939, 4096: 1_035_767, "single": 19_163}
L2F_DT_S = 0.01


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
    before = BEFORE.get(batch) if (args.vehicle, args.control) == ("x500", "motors") else None
    row = _row(f"vector env, batch {batch}", n * batch / elapsed, env.spec_, before)
    from arsquad.envs.vector import PARALLEL_MIN_ENVS
    from arsquad.sim.dynamics import thread_count

    if batch < PARALLEL_MIN_ENVS or thread_count() == 1:  # one thread: the rest of the step is Python
        row["python_us_per_step"] = round(1e6 * _python_per_step_s(env, actions), 1)
    return row


def _python_per_step_s(env, actions: np.ndarray, calls: int = 300) -> float:
    """CPU seconds per env.step outside its compiled call (envs.kernels.step_block, timed inside
    the very steps): the Python left per step. CPU time, not wall time, so that a busy machine's
    waits are not counted as Python."""
    from arsquad.envs import kernels as ek

    clock = time.process_time
    kernel, inside = ek.step_block, [0.0]

    def timed(*args):
        t0 = clock()
        out = kernel(*args)
        inside[0] += clock() - t0
        return out

    ek.step_block = timed
    try:
        t0 = clock()
        for _ in range(calls):
            env.step(actions)
        total = clock() - t0
    finally:
        ek.step_block = kernel
    return (total - inside[0]) / calls


def bench_single(args) -> dict:
    env = gym.make("arsquad/Hover-v0", vehicle=args.vehicle, control=args.control, randomize_init=True)
    env.reset(seed=0)
    a = env.unwrapped.hover_action

    def step():
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()

    n, elapsed = _time_loop(step, args.seconds)
    before = BEFORE["single"] if (args.vehicle, args.control) == ("x500", "motors") else None
    return _row("single env (gym.make, wrappers included)", n / elapsed, env.unwrapped.spec_, before)


def bench_l2f(batch: int, args) -> dict:
    """l2f's vector environment, its full loop per step: step, reward, terminated, observe, and
    new initial states for the environments that ended (terminated or at the step limit)."""
    import json
    import os

    from arsquad.sim.dynamics import thread_count

    # as many OpenMP threads as arsquad uses (NUMBA_NUM_THREADS, else the cores): set before l2f
    # loads its OpenMP runtime; on a busy machine idle OpenMP threads spin and cost l2f dearly
    os.environ.setdefault("OMP_NUM_THREADS", str(thread_count()))
    import l2f

    if batch not in l2f.vector_selector:
        return {"case": f"l2f vector, batch {batch}", "env_steps_per_s": None, "sim_s_per_wall_s": None}
    vec = l2f.vector_selector[batch]
    device, rng = l2f.Device(), vec.VectorRng()
    env, params = vec.VectorEnvironment(), vec.VectorParameters()
    state, next_state = vec.VectorState(), vec.VectorState()
    vec.initialize_rng(device, rng, 0)
    vec.initialize_environment(device, env)
    vec.initial_parameters(device, env, params)
    cfg = json.loads(l2f.parameters_to_json(device, env.environments[0], params.parameters[0]))
    cfg["integration"]["dt"] = L2F_DT_S  # the same 10 ms RK4 step as arsquad's x500
    for e, prm in zip(env.environments, params.parameters):
        l2f.parameters_from_json(device, e, json.dumps(cfg), prm)
    vec.sample_initial_state(device, env, params, state, rng)
    action = np.full((batch, env.ACTION_DIM), 2 * cfg["dynamics"]["hovering_throttle_relative"] - 1, dtype=np.float32)
    obs = np.empty((batch, env.OBSERVATION_DIM), dtype=np.float32)
    reward = np.empty(batch, dtype=np.float32)
    done = np.empty(batch, dtype=bool)
    steps = np.zeros(batch, dtype=np.int64)
    limit = env.EPISODE_STEP_LIMIT
    holder = [state, next_state]

    def step():
        s, s_next = holder
        vec.step(device, env, params, s, action, s_next, rng)
        vec.reward(device, env, params, s, action, s_next, reward, rng)
        vec.terminated(device, env, params, s_next, done, rng)
        steps[:] += 1
        ended = done | (steps >= limit)
        steps[ended] = 0
        vec.sample_initial_state_if_truncated(device, env, params, s_next, ended, rng)
        vec.observe(device, env, params, s_next, obs, rng)
        holder.reverse()

    n, elapsed = _time_loop(step, args.seconds)
    rate = n * batch / elapsed
    return {"case": f"l2f vector, batch {batch}", "env_steps_per_s": round(rate), "sim_s_per_wall_s": round(rate * L2F_DT_S, 1)}


def _row(name: str, steps_per_s: float, spec, before=None) -> dict:
    return {
        "case": name,
        "env_steps_per_s": round(steps_per_s),
        "sim_s_per_wall_s": round(steps_per_s * spec.task.control_dt_s, 1),
        "physics_rate_hz": spec.params.physics_rate_hz,
        "control_rate_hz": spec.task.control_rate_hz,
        "before_env_steps_per_s": before,
    }


def crossover(args, batches=(64, 128, 256, 512, 1024, 2048, 4096)) -> None:
    """Vector env steps per second on one thread and split over two, over batch sizes (where
    envs.vector.PARALLEL_MIN_ENVS comes from)."""
    import os

    from arsquad.envs import vector

    saved, saved_env = vector.PARALLEL_MIN_ENVS, os.environ.get("NUMBA_NUM_THREADS")
    vector.PARALLEL_MIN_ENVS = 1
    try:
        print(f"{'batch':>6} {'1 thread steps/s':>17} {'2 threads steps/s':>18}")
        for batch in batches:
            rates = []
            for threads in ("1", "2"):
                os.environ["NUMBA_NUM_THREADS"] = threads
                env = gym.make_vec("arsquad/Hover-v0", num_envs=batch, vectorization_mode="vector_entry_point",
                                   vehicle=args.vehicle, control=args.control, randomize_init=True)  # fmt: skip
                env.reset(seed=0)
                actions = (env.hover_action + np.random.default_rng(0).normal(0, 0.01, (batch, 4))).astype(np.float32)
                n, elapsed = _time_loop(lambda: env.step(actions), args.seconds)
                rates.append(n * batch / elapsed)
            print(f"{batch:>6} {rates[0]:>17,.0f} {rates[1]:>18,.0f}", flush=True)
    finally:
        vector.PARALLEL_MIN_ENVS = saved
        if saved_env is None:
            os.environ.pop("NUMBA_NUM_THREADS", None)
        else:
            os.environ["NUMBA_NUM_THREADS"] = saved_env


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicle", default="x500")
    p.add_argument("--control", default="motors", choices=("motors", "ctbr"))
    p.add_argument("--seconds", type=float, default=2.0, help="wall time per measurement")
    p.add_argument("--batches", default="1,64,1024,4096")
    p.add_argument("--peer", choices=("l2f",), help="also time this peer simulator in the same run")
    p.add_argument("--crossover", action="store_true", help="only time vector env steps on 1 and 2 threads over batch sizes")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    from arsquad.warmup import warm

    warm()  # compiled before any timing (a no-op when tools/setup.sh warmed numba's cache)
    if args.crossover:
        crossover(args)
        return
    batches = [int(b) for b in args.batches.split(",")]
    rows = [bench_vector(b, args) for b in batches] + [bench_single(args)]
    peers = [bench_l2f(b, args) for b in batches] if args.peer == "l2f" else []
    if args.json:
        print(json.dumps({"arsquad": rows, "peer": peers}, indent=2))
        return
    print(f"vehicle {args.vehicle}, control {args.control}, physics {rows[0]['physics_rate_hz']:.0f} Hz, "
          f"control {rows[0]['control_rate_hz']:.0f} Hz")
    print(f"{'case':<42} {'env steps/s':>12} {'sim s / wall s':>15} {'before':>12} {'vs l2f':>8} {'Python us/step':>15}")
    for i, r in enumerate(rows):
        before = f"{r['before_env_steps_per_s']:,}" if r["before_env_steps_per_s"] else "-"
        ratio = "-"
        if i < len(peers) and peers[i]["sim_s_per_wall_s"]:
            ratio = f"{r['sim_s_per_wall_s'] / peers[i]['sim_s_per_wall_s']:.2f}x"
        py = f"{r['python_us_per_step']:.1f}" if "python_us_per_step" in r else "-"
        print(f"{r['case']:<42} {r['env_steps_per_s']:>12,} {r['sim_s_per_wall_s']:>15,.1f} {before:>12} {ratio:>8} {py:>15}")
    for r in peers:
        rate = f"{r['env_steps_per_s']:,}" if r["env_steps_per_s"] else "(no such batch)"
        sims = f"{r['sim_s_per_wall_s']:,.1f}" if r["sim_s_per_wall_s"] else "-"
        print(f"{r['case']:<42} {rate:>12} {sims:>15}")


if __name__ == "__main__":
    main()
