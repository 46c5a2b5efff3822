"""`arsquad fly POLICY --connect URL`: the pilot's command line (thin: parse, load, fly, report)."""

from __future__ import annotations

import argparse
import json
import sys

from arsquad.errors import UserError


class FlyError(UserError):
    pass


def add_parser(sub) -> None:
    from bridge.pilot.safety import SafetyLimits  # (its defaults are the options' defaults)

    p = sub.add_parser("fly", help="fly a policy file through MAVLink (arsquad sim or PX4 SITL)")
    p.add_argument("policy", help="a policy file (policy.yaml), or a shipped policy by name (hover-x500-ctbr)")
    p.add_argument("--connect", default=None, metavar="URL",
                   help="pymavlink string or MAVSDK-style URL (default udpin://127.0.0.1:14540, where PX4 SITL sends)")
    p.add_argument("--duration", type=float, default=10.0, help="seconds under the policy (default 10)")
    p.add_argument("--on-trip", choices=("hold", "land"), default="hold", help="mode after a safety trip")
    p.add_argument("--no-land", action="store_true", help="stay in hold after the flight instead of landing")
    p.add_argument("--max-tilt", type=float, default=SafetyLimits.max_tilt_deg, help="tilt limit in degrees (default %(default)g)")
    p.add_argument("--tilt-lookahead", type=float, default=SafetyLimits.tilt_lookahead_s, metavar="S",
                   help="trip where the tilt will cross the limit within S s at its present rate (default %(default)g; 0: where it is)")
    p.add_argument("--heartbeat-timeout", type=float, default=SafetyLimits.heartbeat_timeout_s, metavar="S",
                   help="end the policy's control after S s without an autopilot heartbeat (default %(default)g; at 1 Hz, "
                        "two heartbeats lost in a row make a 3 s gap)")
    p.add_argument("--max-speed", type=float, default=15.0, help="speed limit in m/s")
    p.add_argument("--geofence", type=float, default=50.0, help="half-width in m of the horizontal fence box")
    p.add_argument("--heartbeat-wait", type=float, default=10.0, metavar="S",
                   help="wait up to S s for the autopilot's first heartbeat (default 10)")
    p.add_argument("--yaw", choices=("auto", "policy", "hold"), default="auto",
                   help="policy: its yaw-rate action flies; hold: yaw rate 0 and the policy sees no heading error; "
                        "auto (default): hold on PX4 and ArduCopter, policy on arsquad sim (bridge/pilot/README.md)")
    p.add_argument("--velocity", choices=("estimate", "position"), default="estimate",
                   help="estimate (default): the autopilot's own velocity; position: the slope of its last 0.1 s of "
                        "positions (PX4 SIH, whose estimated velocity is biased: bridge/pilot/README.md)")
    p.add_argument("--vehicle", help="vehicle whose action mapping the policy uses (default: the policy's)")
    p.add_argument("--rrd", metavar="FILE", help="write a Rerun recording of the flight")
    p.add_argument("--plot", metavar="PNG", help="write the flight-summary figure (paper Fig. 3)")
    p.add_argument("--connect-viewer", metavar="URL", nargs="?", const="rerun+http://127.0.0.1:9876/proxy",
                   help="stream the recording to a running Rerun viewer")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: the 32-byte secret as 64 hex characters; sign all sent, accept only signed")
    p.set_defaults(func=cmd_fly)


def cmd_fly(args: argparse.Namespace) -> int:
    from arsquad.ars.evaluate import policy_spec
    from arsquad.ars.policy import load
    from bridge.pilot.link import DEFAULT_CONNECT, PilotError
    from bridge.pilot.pilot import Pilot, PilotConfig
    from bridge.pilot.safety import SafetyLimits

    policy = load(args.policy)
    key = None
    if args.signing_key:
        from bridge.signing import load_key

        try:
            key = load_key(args.signing_key)
        except ValueError as exc:
            raise FlyError(str(exc)) from None
    if args.duration <= 0:
        raise FlyError("--duration must be > 0")
    if args.tilt_lookahead < 0:
        raise FlyError("--tilt-lookahead must be >= 0 (seconds)")
    if args.heartbeat_timeout <= 0:
        raise FlyError("--heartbeat-timeout must be > 0 (seconds)")
    spec = policy_spec(policy, vehicle=args.vehicle, duration_s=args.duration)
    fence = args.geofence
    limits = SafetyLimits(
        geofence_min_enu_m=(-fence, -fence, 0.5), geofence_max_enu_m=(fence, fence, spec.task.bounds_max_enu_m[2]),
        max_tilt_deg=args.max_tilt, tilt_lookahead_s=args.tilt_lookahead, heartbeat_timeout_s=args.heartbeat_timeout,
        max_speed_m_s=args.max_speed, on_trip=args.on_trip,
    )  # fmt: skip
    config = PilotConfig(connect=args.connect or DEFAULT_CONNECT, duration_s=args.duration, limits=limits,
                         land_after=not args.no_land, yaw=args.yaw, heartbeat_wait_s=args.heartbeat_wait,
                         velocity=args.velocity)  # fmt: skip
    log = (lambda text: print(text, file=sys.stderr)) if args.json else print
    live = None
    if args.connect_viewer:  # streamed while flying, in columns from a buffer (bridge of viz)
        import rerun as rr

        from arsquad.viz.recording import LiveStream

        rec = rr.RecordingStream("arsquad")
        rec.connect_grpc(args.connect_viewer)
        live = LiveStream(rec, spec.params, policy.control, spec.task.target_position_enu_m)
    pilot = Pilot(policy, spec.params, spec.task, config, log=log,
                  on_step=live.add if live else None, on_event=live.event if live else None)  # fmt: skip
    pilot.link.signing_key = key
    try:
        result = pilot.fly()
    except PilotError as exc:
        why = pilot.link.signing_problem()
        raise FlyError(f"{exc}; {why}" if why else str(exc)) from None
    finally:
        if live is not None:
            live.close()
            live.rec.disconnect()
    summary = result.summary(spec.task.target_position_enu_m)
    if args.rrd:
        from arsquad.viz.recording import Event, save_recording

        events = [Event(t, text, level) for t, text, level in result.events]
        save_recording(args.rrd, result.trace, spec.params, policy.control, spec.task.target_position_enu_m, events)
        summary["rrd"] = args.rrd
    if args.plot:
        from arsquad.viz import figures

        figures.save(figures.flight_summary(result.trace, f"MAVLink flight · {args.policy}"), args.plot)
        summary["plot"] = args.plot
    if args.json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k:<22} {v:.4g}" if isinstance(v, float) else f"{k:<22} {v}")
    return 0 if result.reason in ("duration", "interrupted") else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bridge.pilot.cli")
    sub = parser.add_subparsers(dest="verb", required=True)
    add_parser(sub)
    args = parser.parse_args(["fly", *(argv if argv is not None else sys.argv[1:])])
    try:
        return args.func(args)
    except UserError as exc:
        print(f"arsquad fly: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
