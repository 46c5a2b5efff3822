"""`arsquad`: thin verbs that parse arguments, load configs and call the library.

Errors a user can fix (a bad config file, a bad argument) print one line to stderr and exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from arsquad import __version__
from arsquad.errors import UserError

Verb = Callable[[argparse.Namespace], int]


class UsageError(UserError):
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
    p.add_argument("--rrd", metavar="FILE", help="write a Rerun recording of the flight")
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
    if args.rrd:
        summary["rrd"] = _save_rrd(args.rrd, result.traces[0], spec)
    _print_summary(summary, args.json)
    return 0


def _save_rrd(path: str, trace, spec) -> str:
    """Write a pure-sim flight as a Rerun recording (the layout of arsquad.viz.recording)."""
    from arsquad.viz.recording import save_recording

    save_recording(path, trace, spec.params, spec.control, spec.task.target_position_enu_m)
    return str(path)


def _print_summary(summary: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary))
        return
    width = max(len(k) for k in summary)
    for k, v in summary.items():
        print(f"{k:<{width}}  {v:.4g}" if isinstance(v, float) else f"{k:<{width}}  {v}")


# ---- train ------------------------------------------------------------------------------------
def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train a linear policy with ARS; writes a run folder and policy.yaml")
    p.add_argument("config", nargs="?", help="a shipped training config name (see --list) or a YAML path")
    p.add_argument("--seed", type=int, help="override the config's seed")
    p.add_argument("--out", metavar="DIR", help="run folder (default: runs/<config>-seed<seed>)")
    p.add_argument("--until-success", action="store_true", help="stop once the evaluation success rate reaches the target")
    p.add_argument("--resume", metavar="DIR", help="continue an interrupted run folder")
    p.add_argument("--iterations", type=int, help="override the config's number of iterations")
    p.add_argument("--target", type=float, metavar="RATE", help="override the evaluation success target (with --until-success)")
    p.add_argument("--list", action="store_true", help="list the shipped training configs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_backend_arguments(p)
    p.set_defaults(func=cmd_train)


def _add_backend_arguments(p: argparse.ArgumentParser) -> None:
    """--backend, --address, --workers: where the rollouts run (docs/ray.md)."""
    p.add_argument("--backend", choices=("local", "ray"), default="local", help="run the rollouts on this machine (default) or on a Ray cluster (needs arsquad[ray])")
    p.add_argument("--address", metavar="ADDR", help="with --backend ray: Ray's address (auto, ray://HOST:10001, HOST:PORT); none starts a local cluster for this command")
    p.add_argument("--workers", type=int, metavar="N", help="with --backend ray: Ray workers, one CPU each (default: one per cluster CPU; sizes the local cluster)")


def backend_session(args: argparse.Namespace):
    """A with-context yielding the trainer's backend factory: local, or Ray (joined or started
    for the command, and left at its end)."""
    import contextlib

    if args.backend == "ray":
        from arsquad.ars.ray_backend import session

        return session(args.address, args.workers)
    if args.address is not None:
        raise UsageError("--address goes with --backend ray")
    from arsquad.ars.trainer import local_backend

    return contextlib.nullcontext(local_backend)


def cmd_train(args: argparse.Namespace) -> int:
    import dataclasses

    from arsquad.ars.config import load_train_config, train_config_names
    from arsquad.ars.trainer import ProgressBar, Trainer

    if args.list:
        print("\n".join(train_config_names()))
        return 0
    if args.resume:
        if args.config or args.seed is not None or args.iterations is not None or args.target is not None:
            raise UsageError("--resume takes the run folder's own config; give no CONFIG, --seed, --iterations or --target")
    else:
        if not args.config:
            raise UsageError("give a training CONFIG (or --resume DIR); --list shows the shipped ones")
        cfg = load_train_config(args.config)
        if args.seed is not None:
            cfg = dataclasses.replace(cfg, seed=args.seed)
        if args.iterations is not None:
            if args.iterations < 1:
                raise UsageError("--iterations must be >= 1")
            cfg = dataclasses.replace(cfg, ars=dataclasses.replace(cfg.ars, iterations=args.iterations))
        if args.target is not None:
            cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, success_target=args.target))
        out = Path(args.out) if args.out else Path("runs") / f"{cfg.name}-seed{cfg.seed}"
    if args.backend == "local" and args.workers is not None:
        raise UsageError("--workers goes with --backend ray (local training uses this machine's threads)")
    with backend_session(args) as backend:
        trainer = Trainer.resume(Path(args.resume), backend) if args.resume else Trainer.create(cfg, out, backend)
        bar = None if args.quiet else ProgressBar(trainer.cfg.ars.iterations)
        try:
            result = trainer.run(until_success=args.until_success, progress=bar)
        finally:
            if bar is not None:
                bar.close()
    ev = result.eval_summary
    print(
        f"{result.iterations} iterations, {result.timesteps:,} env steps, {result.wall_s:.1f} s; "
        f"evaluation: success {ev['success_rate']:.2f} over {ev['episodes']} episodes, "
        f"mean return {ev['mean_return']:.4g}"
    )
    print(f"policy: {result.run_dir / 'policy.yaml'}")
    return 0


# ---- eval -------------------------------------------------------------------------------------
def _add_eval(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a policy file on N episodes in one batch")
    p.add_argument("policy", help="a policy file (policy.yaml), or a shipped policy by name (hover-x500-ctbr)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes' starts")
    p.add_argument("--randomize", action="store_true", help="randomised initial states")
    p.add_argument("--vehicle", help="vehicle preset or YAML (default: the policy's)")
    p.add_argument("--task", help="task name or YAML (default: the policy's)")
    p.add_argument("--duration", type=float, help="episode length in seconds (default: the task's)")
    p.add_argument("--rrd", metavar="FILE", help="write a Rerun recording of the first episode")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_eval)


def cmd_eval(args: argparse.Namespace) -> int:
    from arsquad.ars import evaluate
    from arsquad.ars.policy import load

    if args.episodes < 1:
        raise UsageError("--episodes must be >= 1")
    policy = load(args.policy)
    spec = evaluate.policy_spec(policy, args.vehicle, args.task, args.randomize, args.duration)
    ev = evaluate.evaluate(spec, policy, args.episodes, args.seed, record=1 if args.rrd else 0)
    summary = {"policy": args.policy, "task": spec.task.name, "vehicle": spec.params.name,
               "control": spec.control, "randomize": bool(args.randomize), **ev.summary()}  # fmt: skip
    if args.rrd:
        summary["rrd"] = _save_rrd(args.rrd, ev.result.traces[0], spec)
    _print_summary(summary, args.json)
    return 0


# ---- plot -------------------------------------------------------------------------------------
def _add_plot(sub) -> None:
    p = sub.add_parser("plot", help="figures of a training run: rewards (Fig. 2), flight (Fig. 3), trajectory (Fig. 8)")
    p.add_argument("run_dir", help="a run folder written by `arsquad train`")
    p.add_argument("--out", metavar="DIR", help="where to write the PNG files (default: RUN_DIR/figures)")
    p.set_defaults(func=cmd_plot)


def cmd_plot(args: argparse.Namespace) -> int:
    from arsquad.ars.trainer import load_run
    from arsquad.viz import figures

    run = load_run(Path(args.run_dir))
    out = Path(args.out) if args.out else run.run_dir / "figures"
    for path in figures.run_figures(run, out):
        print(path)
    return 0


# ---- view -------------------------------------------------------------------------------------
def _add_view(sub) -> None:
    p = sub.add_parser("view", help="open a Rerun recording (.rrd) in the bundled Rerun viewer")
    p.add_argument("file", help="a recording written with --rrd")
    p.add_argument("--web", action="store_true", help="serve the web viewer instead of a native window")
    p.set_defaults(func=cmd_view)


def viewer_command(path: str, web: bool = False) -> list[str]:
    """The bundled viewer's command line; it listens on loopback only."""
    import shutil

    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    cmd = [exe, "--bind", "127.0.0.1"]
    if web:
        cmd.append("--web-viewer")
    return cmd + [path]


def cmd_view(args: argparse.Namespace) -> int:
    import subprocess

    if not Path(args.file).is_file():
        raise UsageError(f"{args.file}: no such recording")
    return subprocess.call(viewer_command(args.file, args.web))


# ---- main -------------------------------------------------------------------------------------
def build_parser(verbs=None) -> argparse.ArgumentParser:
    """The whole CLI, or (verbs: a list of VERBS' adders) only those verbs."""
    parser = argparse.ArgumentParser(
        prog="arsquad",
        description="Train linear quadcopter controllers with Augmented Random Search and fly them through MAVLink.",
    )
    parser.add_argument("--version", action="version", version=f"arsquad {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for add in VERBS if verbs is None else verbs:
        add(sub)
    return parser


def _add_sweep(sub) -> None:
    from arsquad.ars.sweep import add_parser

    add_parser(sub)


def _add_sim(sub) -> None:
    from bridge.autopilot.cli import add_parser  # MAVLink lives in bridge/; loaded when the parser is built

    add_parser(sub)


def _add_fly(sub) -> None:
    from bridge.pilot.cli import add_parser

    add_parser(sub)


def _add_sitl(sub) -> None:
    from bridge.sitl.cli import add_parser  # `sitl px4`, ...: arsquad's physics under a real autopilot

    add_parser(sub)


VERBS = [_add_vehicles, _add_rollout, _add_train, _add_eval, _add_plot, _add_sweep, _add_sim, _add_fly, _add_sitl, _add_view]


# the verbs cli.py defines itself: `arsquad train ...` builds only its own parser, so that the
# other verbs' modules (the sweep's process pool, bridge/'s MAVLink parsers) are not imported
_OWN_VERBS = {"vehicles": _add_vehicles, "rollout": _add_rollout, "train": _add_train, "eval": _add_eval,
              "plot": _add_plot, "view": _add_view}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    own = _OWN_VERBS.get(argv[0]) if argv else None
    args = build_parser(None if own is None else [own]).parse_args(argv)
    try:
        return args.func(args)
    except UserError as exc:
        print(f"arsquad {args.verb}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"arsquad {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
