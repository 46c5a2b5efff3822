"""`python -m arsquad.warmup`: compile every numba kernel into numba's on-disk cache, ahead of use.

Run by tools/setup.sh after installing, so that the first `arsquad train` or `arsquad eval` loads
compiled code instead of compiling it (about 30-60 s of CPU on a 2-core machine). Every kernel is
compiled through the very calls the library makes (both control levels, with and without an
action delay, training batches and evaluations with traces, the vector env's step), so the cached
signatures are the ones used later (tests/sim/test_kernel_cache.py checks that a training run
and the vector env then miss nothing in the cache).
`--check` only says whether the warm-up already ran for these sources, this numba and this CPU
(arsquad.sim.kernel_cache); a cache that does not match is rebuilt, not loaded.
"""

from __future__ import annotations

import argparse
import sys
import time


def warm() -> None:
    import numpy as np

    from arsquad.ars import fused
    from arsquad.envs.spec import observation_space, to_space
    from arsquad.envs.vector import QuadVectorEnv
    from arsquad.sim import control as ctl
    from arsquad.sim import dynamics
    from arsquad.sim.vehicle import load_vehicle
    from arsquad.tasks import core, episode
    from arsquad.tasks.config import load_task
    from arsquad.tasks.core import O
    from arsquad.tasks.episode import EpisodeSpec

    vehicle = load_vehicle("x500")
    for control in ("motors", "ctbr"):
        for delay_s in ((0.0, 0.0), (0.0, 0.04)):
            task = load_task("hover", randomize_init=True, runtime_s=0.1, action_delay_s=delay_s)
            spec = EpisodeSpec(vehicle, task, control)
            eps, obs = episode.reset(spec, np.random.default_rng(0), 4)
            r = episode.step(spec, eps, np.tile(spec.hover_action, (4, 1)))
            core.success(task, r.episodes.state, r.episodes.memory, r.terminated)
            core.step_reward(task, r.episodes.state, eps.memory, r.terminated)
            core.termination(task, r.episodes.state)
            weights = np.zeros((2, 4, O.SIZE))
            lin = (spec.hover_action, np.zeros(O.SIZE), np.ones(O.SIZE))
            for keep in (False, True):
                result, seen = fused.rollout_linear(spec, eps, weights, *lin, np.array([0, 1, 0, 1]), keep)
            fused.state_statistics(seen, result.steps)
            fused.rollout_linear(spec, eps, weights[0], *lin, record=(0, 1))  # an evaluation with traces
            venv = QuadVectorEnv(4, task=task, vehicle=vehicle, control=control)
            venv.reset(seed=0)
            for _ in range(3):
                venv.step(venv.hover_action)
            ctl.action_to_command(np.tile(spec.hover_action, (2, 1)), vehicle, control)
            dynamics.step(eps.state, ctl.action_to_command(np.tile(spec.hover_action, (4, 1)), vehicle, control), vehicle, control)
    space = observation_space(load_task("hover"))
    to_space(obs, space)
    to_space(obs[0], space)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="exit 0 if the cache matches, 1 if it would be rebuilt")
    args = p.parse_args(argv)
    from arsquad.sim import kernel_cache

    if args.check:
        ready = kernel_cache.is_warm()
        print("numba cache warm and current" if ready else "numba cache missing, incomplete or stale")
        return 0 if ready else 1
    t0 = time.perf_counter()
    kernel_cache.guard()
    warm()
    kernel_cache.mark_warm()
    print(f"arsquad: numba kernels compiled and cached in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
