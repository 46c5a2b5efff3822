"""Fingerprint the numerical results, to check a change of the kernels left them bit for bit.

    python tools/fingerprint.py OUT.npz                 # write this tree's fingerprint
    python tools/fingerprint.py --compare A.npz B.npz   # arrays that differ (exit 1 if any)

Run it in two trees (e.g. a `git worktree` of the old commit, with PYTHONPATH pointing at it) and
compare. The fingerprint holds:
- `dynamics.step` over 60 x 3 physics steps for three vehicles and both control levels, from
  random states near and below the ground (landings and crashes), and with per-row parameters
  (mass, wind);
- 50-episode evaluations with traces of the shipped policies, the robust ones in their training
  world;
- 16-episode training batches with perturbed weights and their observation records;
- 30 steps of `tasks.episode.step`;
- 400 steps of two vector envs (x500 motors with the action delay, udacity ctbr).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

POLICIES = Path(__file__).resolve().parents[1] / "policies"
SHIPPED = ["hover-x500-motors", "hover-x500-ctbr", "hover-udacity-motors", "takeoff-udacity-motors",
           "hover-x500-motors-robust", "hover-x500-ctbr-robust"]  # fmt: skip


def _steps(res: dict, rng: np.random.Generator) -> None:
    from arsquad.sim import dynamics
    from arsquad.sim.vehicle import load_vehicle

    for name in ("x500", "udacity", "crazyflie"):
        v = load_vehicle(name)
        for control in ("motors", "ctbr"):
            n = 37
            st = dynamics.hover_state(v, n)
            st[:, 0:2] += rng.normal(0, 1, (n, 2))
            st[:, 2] = rng.uniform(0.01, 3, n)
            st[:, 3:6] += rng.normal(0, 2, (n, 3))
            st[:, 5] -= 3  # falling: some land, some crash
            st[:, 6:10] += rng.normal(0, 0.3, (n, 4))
            st[:, 6:10] /= np.linalg.norm(st[:, 6:10], axis=1, keepdims=True)
            st[:, 10:13] += rng.normal(0, 1, (n, 3))
            if control == "motors":
                cmd = rng.uniform(0, 1, (n, 4))
            else:
                cmd = np.column_stack([rng.uniform(0, 1, n), rng.normal(0, 2, (n, 3))])
            s = st
            for _ in range(60):
                s = dynamics.step(s, cmd, v, control, n_steps=3)
            res[f"step-{name}-{control}"] = s
            rows = np.tile(v.kernel_array, (n, 1))
            rows[:, 0] *= rng.uniform(0.8, 1.2, n)
            rows[:, 62:65] = rng.normal(0, 3, (n, 3))
            res[f"rows-{name}-{control}"] = dynamics.step(st, cmd, v, control, n_steps=50, param_rows=rows)


def _policies(res: dict, rng: np.random.Generator) -> None:
    from arsquad.ars import evaluate, fused
    from arsquad.ars.config import load_train_config
    from arsquad.ars.policy import load
    from arsquad.ars.trainer import build_spec
    from arsquad.tasks import episode

    for name in SHIPPED:
        policy = load(POLICIES / f"{name}.yaml")
        spec = build_spec(load_train_config(name)) if name.endswith("robust") else evaluate.policy_spec(policy, randomize=True)
        result = evaluate.evaluate(spec, policy, 50, seed=5, record=3).result
        for field in ("returns", "steps", "success", "crashed", "out_of_bounds", "rms_error_second_half_m",
                      "final_position_error_m"):  # fmt: skip
            res[f"eval-{name}-{field}"] = np.asarray(getattr(result, field))
        for i, trace in result.traces.items():
            res[f"trace-{name}-{i}"] = trace.position_enu_m
        weights = policy.weights[None] + rng.normal(0, 0.05, (16, *policy.weights.shape))
        eps, _ = episode.reset(spec, np.random.default_rng(3), 16)
        lin = (policy.action_offset, policy.obs_mean, policy.inv_std)
        batch, seen = fused.rollout_linear(spec, eps, weights, *lin, np.arange(16), keep_observations=True)
        res[f"batch-{name}-returns"] = batch.returns
        ran = np.arange(seen.shape[1])[None, :, None] < batch.steps[:, None, None]
        res[f"batch-{name}-seen"] = np.where(ran, seen, 0.0)  # rows past an episode's end are unused
        eps, obs = episode.reset(spec, np.random.default_rng(3), 16)
        total = np.zeros(16)
        for _ in range(30):
            action = np.clip(policy.action_offset + ((obs - policy.obs_mean) * policy.inv_std) @ weights[0].T, -1, 1)
            r = episode.step(spec, eps, action)
            eps, obs, total = r.episodes, r.obs, total + r.reward
        res[f"stepwise-{name}"] = np.concatenate([total, eps.state.ravel()])


def _vector_envs(res: dict) -> None:
    from arsquad.envs.vector import QuadVectorEnv

    for control, vehicle, overrides in (("motors", "x500", {"action_delay_s": [0.0, 0.04]}), ("ctbr", "udacity", {})):
        env = QuadVectorEnv(21, "hover", vehicle, control, True, **overrides)
        env.reset(seed=4)
        rows = []
        for t in range(400):
            action = (np.random.default_rng(t).uniform(-1, 1, (21, 4)) * 0.3).astype(np.float32)
            obs, reward, terminated, truncated, _ = env.step(action)
            rows.append(np.concatenate([obs.ravel(), reward, terminated, truncated]))
        res[f"venv-{control}-{vehicle}"] = np.array(rows)


def fingerprint() -> dict[str, np.ndarray]:
    res: dict[str, np.ndarray] = {}
    rng = np.random.default_rng(0)
    _steps(res, rng)
    _policies(res, rng)
    _vector_envs(res)
    return res


def differing(a: dict, b: dict) -> list[str]:
    """Names whose arrays are not equal bit for bit (NaN equal to NaN), or are in one only."""
    names = sorted(set(a) | set(b))
    return [k for k in names if k not in a or k not in b or not np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", help="write this tree's fingerprint here (.npz)")
    ap.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two fingerprints")
    args = ap.parse_args()
    if args.compare:
        with np.load(args.compare[0]) as fa, np.load(args.compare[1]) as fb:
            a, b = dict(fa), dict(fb)
        bad = differing(a, b)
        print(f"{len(set(a) | set(b))} arrays, {len(bad)} differ" + "".join(f"\n  {k}" for k in bad))
        return 1 if bad else 0
    if not args.out:
        ap.error("give OUT.npz or --compare A B")
    res = fingerprint()
    np.savez(args.out, **res)
    print(f"{len(res)} arrays in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
