"""`arsquad sitl px4`: arsquad's physics as PX4's simulator (simulator_mavlink, lockstep).

    arsquad sitl px4 [--vehicle x500] [--px4 PATH] [--speed N] [--instance N] [--duration S]
                     [--seed 0] [--noise 1] [--param NAME=VALUE ...] [--px4-logs DIR]
                     [--home-lat .. --home-lon .. --home-alt ..]

Listens on TCP 127.0.0.1:4560+N for PX4 (PX4 connects); with --px4 it also starts PX4 itself
(in a temporary folder, airframe generated from the vehicle, API link UDP 14540+N) and stops it
at exit. Prints one line when PX4 is connected and a summary at exit.
"""

from __future__ import annotations

import argparse
import sys

PROG = "arsquad sitl px4"


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "px4",
        help="serve PX4 SITL's simulator_mavlink (TCP 4560+N) in lockstep",
        description="arsquad's physics as PX4's simulator: HIL_SENSOR/HIL_GPS/HIL_STATE_QUATERNION out, "
        "HIL_ACTUATOR_CONTROLS in, one 4 ms step per exchange (see bridge/sitl/README.md).",
    )
    p.add_argument("--vehicle", default="x500", help="vehicle preset (x500, udacity, crazyflie, ...) or YAML path")
    p.add_argument("--px4", metavar="PATH", help="start this PX4 SITL binary (its etc/ beside its bin/) and stop it at exit")
    p.add_argument("--speed", type=float, default=1.0, help="simulated s per wall s; 0 = as fast as lockstep allows (default 1)")
    p.add_argument("--instance", type=int, default=0, help="PX4 instance N: simulator port 4560+N, API link 14540+N (default 0)")
    p.add_argument("--duration", type=float, metavar="S", help="exit after S seconds of simulated time")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    p.add_argument("--noise", type=float, default=1.0, help="scale of the stated sensor noise; 0 = noiseless (default 1)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="with --px4: a PX4 parameter set at boot (PX4_PARAM_NAME), repeatable")  # fmt: skip
    p.add_argument("--px4-logs", metavar="DIR",
                   help="with --px4: keep PX4's logs (.ulg, from boot until disarm) and console in DIR; "
                        "without it PX4's logger is off")  # fmt: skip
    p.add_argument("--home-lat", type=float, default=47.397742, help="latitude of home (deg; PX4's default SITL home)")
    p.add_argument("--home-lon", type=float, default=8.545594, help="longitude of home (deg)")
    p.add_argument("--home-alt", type=float, default=488.0, help="altitude of home above mean sea level (m)")
    p.add_argument("--heading", type=float, default=0.0, help="initial heading, degrees clockwise from north")
    p.add_argument("--connect-timeout", type=float, default=60.0, metavar="S",
                   help="give up when PX4 has not connected after S wall seconds (default 60; 0 = wait forever)")  # fmt: skip
    p.add_argument("--lockstep-timeout", type=float, default=0.5, metavar="S",
                   help="wait at most S wall seconds for PX4's answer to a step (default 0.5)")  # fmt: skip
    p.set_defaults(func=cmd_px4)
    return p


def _parse_params(items: list[str]) -> dict[str, str]:
    from arsquad.errors import UserError

    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name, value = name.strip(), value.strip()
        try:
            float(value)
        except ValueError:
            raise UserError(f"--param {item!r}: expected NAME=NUMBER") from None
        if not sep or not name.replace("_", "").isalnum():
            raise UserError(f"--param {item!r}: expected NAME=NUMBER")
        out[name.upper()] = value
    return out


def cmd_px4(args: argparse.Namespace) -> int:
    import signal

    from arsquad.errors import UserError
    from arsquad.sim.vehicle import load_vehicle
    from bridge import geo
    from bridge.sitl.px4_airframe import vehicle_motor_map
    from bridge.sitl.px4_process import Px4Process
    from bridge.sitl.px4_sensors import SensorNoise
    from bridge.sitl.px4_server import SIMULATOR_PORT, Px4Sim, Px4SimConfig, Px4SimServer

    try:
        vehicle = load_vehicle(args.vehicle)
        if not 0 <= args.instance <= 255:
            raise ValueError(f"--instance must be in 0..255, got {args.instance}")
        if args.noise < 0:
            raise ValueError(f"--noise must be >= 0, got {args.noise}")
        config = Px4SimConfig(
            origin=geo.Origin(args.home_lat, args.home_lon, args.home_alt), heading_deg=args.heading,
            noise=SensorNoise().scaled(args.noise), seed=args.seed,
        )  # fmt: skip
        server = Px4SimServer(
            Px4Sim(vehicle, vehicle_motor_map(vehicle), config), port=SIMULATOR_PORT + args.instance,
            speed=args.speed, lockstep_timeout_s=args.lockstep_timeout,
        )  # fmt: skip
        params = _parse_params(args.param)
        if (params or args.px4_logs) and not args.px4:
            raise UserError("--param and --px4-logs need --px4 (they concern the PX4 this verb starts)")
        px4 = None
        if args.px4:
            factor = args.speed if args.speed > 0 else 10.0  # lockstep at full speed runs about 10x
            px4 = Px4Process(args.px4, vehicle, args.instance, params, speed_factor=max(factor, 1.0), source=args.vehicle,
                             keep_logs=args.px4_logs)  # fmt: skip
    except ValueError as exc:
        raise UserError(str(exc)) from None
    try:
        server.listen()
    except OSError as exc:
        raise UserError(f"cannot listen on 127.0.0.1:{server.port}: {exc}") from None
    stopping = []
    previous = signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    code = 0
    try:
        if px4 is not None:
            px4.start()
            print(f"{PROG}: started PX4 (pid {px4.pid}, instance {args.instance}, airframe {px4.airframe_path.name}, "
                  f"API link udp 127.0.0.1:{px4.api_port})", flush=True)  # fmt: skip
        print(f"{PROG}: {vehicle.name} waiting for PX4 on tcp 127.0.0.1:{server.port}", flush=True)
        if not _wait_for_px4(server, px4, args.connect_timeout, stopping):
            print(f"{PROG}: PX4 did not connect", file=sys.stderr)
            if px4 is not None and px4.log_tail():
                print(px4.log_tail(), file=sys.stderr)
            return 1
        clock = "as fast as lockstep allows" if args.speed == 0 else f"{args.speed:g}x real time"
        print(f"{PROG}: PX4 connected from {server.peer[0]}:{server.peer[1]}; lockstep, {clock}", flush=True)
        stats = server.run(args.duration, should_stop=lambda: bool(stopping) or (px4 is not None and not px4.alive()))
        if px4 is not None and not px4.alive() and stats.ended_by == "stopped":
            stats.ended_by = "PX4 exited"
            code = 1
    except KeyboardInterrupt:
        stats = server.stats
        stats.ended_by = "interrupted"
    finally:
        server.close()
        if px4 is not None:
            px4.stop()
        signal.signal(signal.SIGTERM, previous)
    print(f"{PROG}: {stats.summary()}", flush=True)
    return code


def _wait_for_px4(server, px4, timeout_s: float, stopping: list) -> bool:
    import time

    deadline = time.monotonic() + timeout_s if timeout_s > 0 else float("inf")
    while not stopping and time.monotonic() < deadline:
        if px4 is not None and not px4.alive():
            return False
        if server.accept(min(0.2, max(deadline - time.monotonic(), 0.0))):
            return True
    return False
