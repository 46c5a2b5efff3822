"""`arsquad`: thin verbs that parse arguments, load configs and call the library.

Errors a user can fix (a bad config file, a bad argument) print one line to stderr and exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Callable

import numpy as np

from arsquad import __version__
from arsquad.config import ConfigError

Verb = Callable[[argparse.Namespace], int]


class UsageError(ValueError):
    """A bad command-line argument; printed as one line."""


# ---- vehicles ---------------------------------------------------------------------------------
def _add_vehicles(sub) -> None:
    p = sub.add_parser("vehicles", help="list the vehicle presets with their key figures")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=cmd_vehicles)


def cmd_vehicles(args: argparse.Namespace) -> int:
    from arsquad.sim.vehicle import load_vehicle, vehicle_names

    rows = []
    for name in vehicle_names():
        v = load_vehicle(name)
        rows.append(
            {
                "name": name,
                "mass_kg": v.mass_kg,
                "hover_motor_command": round(v.hover_motor_command, 4),
                "hover_rotor_speed_rad_s": round(v.hover_rotor_speed_rad_s, 2),
                "thrust_to_weight": round(v.thrust_to_weight, 3),
                "physics_rate_hz": v.physics_rate_hz,
                "thrust_model": v.thrust_model,
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'vehicle':<10} {'mass kg':>8} {'hover cmd':>9} {'hover rad/s':>11} {'T/W':>6} {'physics Hz':>10}  thrust model")
    for r in rows:
        print(
            f"{r['name']:<10} {r['mass_kg']:>8.3f} {r['hover_motor_command']:>9.3f} "
            f"{r['hover_rotor_speed_rad_s']:>11.1f} {r['thrust_to_weight']:>6.2f} "
            f"{r['physics_rate_hz']:>10.0f}  {r['thrust_model']}"
        )
    return 0


# ---- rollout ----------------------------------------------------------------------------------
def _add_rollout(sub) -> None:
    p = sub.add_parser("rollout", help="simulate one episode with a fixed action and summarise it")
    p.add_argument("--task", default="hover", help="task name (hover, takeoff) or YAML path")
    p.add_argument("--vehicle", default="udacity", help="vehicle preset or YAML path")
    p.add_argument("--control", default="motors", choices=("motors", "ctbr"))
    p.add_argument(
        "--action",
        default="hover",
        help="'hover' (holds a level vehicle at rest), 'zero', or four comma-separated numbers in [-1, 1]",
    )
    p.add_argument("--duration", type=float, help="episode length in seconds (default: the task's)")
    p.add_argument("--randomize", action="store_true", help="randomise the initial state")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial-state randomisation")
    p.add_argument("--plot", metavar="PNG", help="write the flight-summary figure (paper Fig. 3)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_rollout)


def _parse_action(text: str, hover: np.ndarray) -> np.ndarray:
    if text == "hover":
        return hover
    if text == "zero":
        return np.zeros(4)
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise UsageError(f"--action: not numbers: {text!r}") from None
    if values.shape != (4,) or not np.all(np.isfinite(values)):
        raise UsageError(f"--action: needs four finite numbers, got {text!r}")
    return values


def episode_summary(spec, result, index: int = 0) -> dict:
    """The JSON summary of one episode of a RolloutResult."""
    trace = result.traces.get(index)
    summary = {
        "task": spec.task.name,
        "vehicle": spec.params.name,
        "control": spec.control,
        "duration_s": float(result.steps[index] * spec.task.control_dt_s),
        "steps": int(result.steps[index]),
        "return": float(result.returns[index]),
        "success": bool(result.success[index]),
        "crashed": bool(result.crashed[index]),
        "out_of_bounds": bool(result.out_of_bounds[index]),
        "rms_position_error_m": float(result.rms_error_second_half_m[index]),
        "final_position_error_m": float(result.final_position_error_m[index]),
        "physics_rate_hz": spec.params.physics_rate_hz,
        "control_rate_hz": spec.task.control_rate_hz,
    }
    if trace is not None:
        err = np.linalg.norm(trace.position_enu_m - np.asarray(spec.task.target_position_enu_m), axis=1)
        summary["max_position_error_m"] = float(err.max())
        summary["final_position_enu_m"] = [float(v) for v in trace.position_enu_m[-1]]
    return summary


def cmd_rollout(args: argparse.Namespace) -> int:
    from arsquad.envs.spec import make_spec
    from arsquad.tasks import episode, rollout

    overrides = {} if args.duration is None else {"runtime_s": args.duration}
    spec = make_spec(args.task, args.vehicle, args.control, args.randomize, **overrides)
    action = _parse_action(args.action, spec.hover_action)
    episodes, obs = episode.reset(spec, np.random.default_rng(args.seed), 1)
    result = rollout.rollout(spec, rollout.constant_policy(action), episodes, obs, record=(0,))
    summary = episode_summary(spec, result)
    if args.plot:
        from arsquad.viz import figures

        figures.save(
            figures.flight_summary(result.traces[0], f"{spec.task.name} · {spec.params.name} · {spec.control}"),
            args.plot,
        )
        summary["plot"] = args.plot
    _print_summary(summary, args.json)
    return 0


def _print_summary(summary: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary))
        return
    width = max(len(k) for k in summary)
    for k, v in summary.items():
        print(f"{k:<{width}}  {v:.4g}" if isinstance(v, float) else f"{k:<{width}}  {v}")


# ---- main -------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="arsquad",
        description="Train linear quadcopter controllers with Augmented Random Search and fly them through MAVLink.",
    )
    parser.add_argument("--version", action="version", version=f"arsquad {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for add in VERBS:
        add(sub)
    return parser


VERBS = [_add_vehicles, _add_rollout]


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, UsageError) as exc:
        print(f"arsquad {args.verb}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"arsquad {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
