"""Pure-simulation robustness of the x500 policies: success rate and RMS position error of each
policy on randomised hover episodes, one condition changed at a time from the nominal world:
latency (a fixed action delay: the whole loop's, telemetry age + link + autopilot), mass error
(the vehicle heavier or lighter than the policy and mixer assume), constant wind (random
horizontal direction per episode, no gusts). Every condition runs the same starts (one seed).

    PYTHONPATH=. .venv/bin/python tools/robustness.py [--policies hover-x500-motors ...]
        [--episodes 100] [--seed 424242] [--json results.json]

Success is the hover task's (the whole 5 s flown, RMS over the second half <= 0.10 m); RMS is
the mean over the episodes that flew the whole 5 s (crashes and escapes end early: none, "-").
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from arsquad.ars import fused
from arsquad.ars import policy as pol
from arsquad.ars.evaluate import policy_spec
from arsquad.tasks import core, episode
from arsquad.tasks.config import load_task
from arsquad.tasks.episode import EpisodeSpec

POLICIES = ("hover-x500-motors", "hover-x500-motors-robust", "hover-x500-ctbr", "hover-x500-ctbr-robust")
LATENCY_MS = (0, 10, 20, 40)
MASS_ERROR = (-0.2, 0.0, 0.2)
WIND_M_S = (0.0, 3.0, 6.0)


def conditions() -> list[tuple[str, dict, float]]:
    """(label, task overrides, mass error) of each condition, one change at a time."""
    out = [(f"latency {ms} ms", {"action_delay_s": (ms / 1000, ms / 1000)}, 0.0) for ms in LATENCY_MS]
    out += [(f"mass {m:+.0%}", {"domain_randomization": {"mass_rel": abs(m)}}, m) for m in MASS_ERROR if m != 0]
    out += [(f"wind {w:g} m/s", {"domain_randomization": {"wind_speed_m_s": (w, w)}}, 0.0) for w in WIND_M_S if w > 0]
    return out


def run(policy: pol.Policy, overrides: dict, mass_error: float, episodes: int, seed: int) -> dict:
    """Success rate and RMS of `policy` on the nominal hover task (randomised starts) with
    `overrides`; the mass set to exactly (1 + mass_error) times nominal."""
    nominal = policy_spec(policy, task="hover", randomize=True)
    task = load_task(nominal.task, **overrides)
    spec = EpisodeSpec(nominal.params, task, policy.control)
    noise = core.sample_init_noise(task, np.random.default_rng(seed), episodes)
    if mass_error:
        noise[:, core.WN.MASS] = np.sign(mass_error)  # factor 1 + mass_rel * (+-1)
    eps, _ = episode.start_from_noise(spec, noise)
    result, _ = fused.rollout_linear(spec, eps, policy.weights, policy.action_offset, policy.obs_mean, policy.inv_std)
    full = result.steps == task.max_steps
    return {
        "success_rate": float(np.mean(result.success)),
        "rms_m": float(np.mean(result.rms_error_second_half_m[full])) if full.any() else None,
        "crashes": int(np.sum(result.crashed)),
        "full_length": int(np.sum(full)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=list(POLICIES))
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=424242, help="the episodes' starts (held out from training)")
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    policies = {name: pol.load(name) for name in args.policies}
    table: dict[str, dict[str, dict]] = {}
    for label, overrides, mass_error in conditions():
        table[label] = {name: run(p, overrides, mass_error, args.episodes, args.seed) for name, p in policies.items()}
    print(f"{args.episodes} randomised hover episodes per cell, seed {args.seed}: success % / RMS m (full-length episodes)\n")
    print("| condition | " + " | ".join(policies) + " |")
    print("| --- |" + " --- |" * len(policies))
    for label, row in table.items():
        cells = []
        for name in policies:
            r = row[name]
            rms = "-" if r["rms_m"] is None else f"{r['rms_m']:.3f}"
            cells.append(f"{100 * r['success_rate']:.0f} / {rms}")
        print(f"| {label} | " + " | ".join(cells) + " |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"episodes": args.episodes, "seed": args.seed, "table": table}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
