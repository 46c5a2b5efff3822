"""`arsquad sitl ardupilot`: arsquad's physics for ArduCopter SITL over its JSON protocol.

    arsquad sitl ardupilot --vehicle x500                       # answer an ArduCopter you start
    python -m bridge.sitl.ardupilot_cli --vehicle x500          # the same
    arsquad sitl ardupilot --vehicle x500 --arducopter PATH --speedup 10 --mavlink udpout:127.0.0.1:14550

Listens on UDP 9002 + 10 * instance. With --arducopter it starts ArduCopter itself (JSON model,
ArduPilot's copter.parm and our parameter file for the vehicle, -I instance) in a temporary
folder, MAVLink on TCP 5760 + 10 * instance (SITL time starts once a client connects there) plus
each --mavlink udpout URL, --param values after the vehicle's, and stops it at exit. --print-params prints the parameter file.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

from arsquad.errors import UserError


def add_parser(subs) -> argparse.ArgumentParser:
    """Add the `ardupilot` backend to the `sitl` verb's subparsers."""
    p = subs.add_parser(
        "ardupilot",
        help="arsquad's physics for ArduCopter SITL (JSON protocol, UDP 9002 + 10 * instance)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--vehicle", default="x500", help="vehicle preset or YAML file (default x500)")
    p.add_argument("--arducopter", metavar="PATH", help="start this arducopter binary (copter.parm beside it)")
    p.add_argument("--speedup", type=float, default=1.0, help="ArduPilot's --speedup for the binary started (default 1)")
    p.add_argument("--instance", type=int, default=0, help="ArduCopter instance, -I N: ports + 10 N (default 0)")
    p.add_argument(
        "--mavlink", action="append", default=[], metavar="URL",
        help="extra MAVLink output of the started ArduCopter, udpout:HOST:PORT (repeatable, up to 2)",
    )  # fmt: skip
    p.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE",
        help="an ArduPilot parameter for the ArduCopter started, after the vehicle's file (repeatable)",
    )  # fmt: skip
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds of simulated time")
    p.add_argument("--print-params", action="store_true", help="print the ArduPilot parameter file and exit")
    p.set_defaults(func=cmd_ardupilot)
    return p


def _name_value(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name.strip():
            raise ValueError
        return name.strip().upper(), float(value)
    except ValueError:
        raise UserError(f"--param {text!r}: expected NAME=VALUE with a number, e.g. SERVO_32_ENABLE=1") from None


def _stop_on_sigterm(signum, frame) -> None:
    raise KeyboardInterrupt


def cmd_ardupilot(args: argparse.Namespace) -> int:
    from arsquad.sim.vehicle import load_vehicle
    from bridge.endpoints import parse_endpoint
    from bridge.sitl import ardupilot as ap

    params = load_vehicle(args.vehicle)
    try:
        mapping = ap.motor_map(params)
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.print_params:
        sys.stdout.write(ap.parameter_file_text(params))
        return 0
    if args.instance < 0:
        raise UserError(f"--instance must be >= 0, got {args.instance}")
    try:
        mavlink = [parse_endpoint(u) for u in args.mavlink]
        extra = dict(_name_value(text) for text in args.param)
        copter = None
        if args.arducopter:
            ap.check_arducopter(args.arducopter)
            copter = ap.ArduCopterProcess(args.arducopter, params, args.instance, args.speedup, mavlink, extra_params=extra)
            ap.arducopter_command(copter.binary, [], args.instance, args.speedup, mavlink)  # checks the options
        elif args.mavlink or args.param:
            raise UserError("--mavlink and --param need --arducopter (they set up the ArduCopter started)")
    except ValueError as e:
        raise UserError(str(e)) from None

    physics = ap.JsonPhysics(params, mapping)
    server = ap.JsonPhysicsServer(physics, ap.json_port(args.instance))
    try:
        server.open()
    except OSError as e:
        raise UserError(f"cannot listen on UDP 127.0.0.1:{server.port} ({e.strerror}): another instance runs there?") from None
    name = "frame type " + ap.QUAD_FRAMES[mapping.frame_type][0]
    print(f"arsquad sitl ardupilot: vehicle {params.name} ({name}), listening on UDP 127.0.0.1:{server.port}", flush=True)

    def first_packet(packet, peer) -> None:
        print(
            f"first servo packet from {peer[0]}:{peer[1]}: {len(packet.pwm_us)} channels at {packet.frame_rate_hz} Hz",
            flush=True,
        )

    if copter is None:
        shipped = ap.PARAMS_DIR / f"{params.name}.parm"
        parm = shipped if shipped.is_file() else f"(the output of --print-params for {args.vehicle})"
        print(
            f"start ArduCopter as: arducopter --model JSON:127.0.0.1 -I {args.instance} -w"
            f" --home {ap.home_argument()} --defaults <its folder>/copter.parm,{parm}",
            flush=True,
        )
    previous = signal.signal(signal.SIGTERM, _stop_on_sigterm)
    start = time.monotonic()
    try:
        if copter is not None:
            copter.start()
            print(
                f"ArduCopter started (pid {copter.proc.pid}, folder {copter.folder}); MAVLink on "
                f"tcp:127.0.0.1:{ap.mavlink_port(args.instance)} (SITL time starts once a client connects)"
                + "".join(f", {e.url}" for e in mavlink),
                flush=True,
            )
        while args.duration is None or physics.elapsed_s < args.duration:
            server.serve(time.monotonic() + 1.0, first_packet, until_sim_s=args.duration)  # 1 s: check on ArduCopter
            if copter is not None and not copter.running():
                print(f"ArduCopter exited (code {copter.proc.returncode}); its last output:\n{copter.log_tail()}", flush=True)
                break
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        if copter is not None:
            copter.stop()
        server.close()
    wall = time.monotonic() - start
    print(
        f"arsquad sitl ardupilot: {physics.frames} frames, {physics.elapsed_s:.1f} s simulated in {wall:.1f} s wall"
        f" ({physics.frames / wall if wall > 0 else 0.0:.0f} frames/s), {physics.restarts} restarts,"
        f" {server.bad_packets} bad packets" + (f" (last: {server.last_error})" if server.bad_packets else ""),
        flush=True,
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m bridge.sitl.ardupilot_cli ARGS` is `arsquad sitl ardupilot ARGS`."""
    from arsquad.cli import main as arsquad_main

    return arsquad_main(["sitl", "ardupilot", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
