"""`arsquad sim`: the built-in simulator as one or more PX4-like MAVLink vehicles.

    arsquad sim [--vehicle x500] [--mavlink URL ...] [--sysid 1] [--count N] [--speed 1.0]
                [--lockstep] [--control-period 0.02] [--home-lat .. --home-lon .. --home-alt ..]
                [--start-task hover] [--mode AUTO.LOITER] [--param NAME=VALUE ...] [--duration S]
                [--link-loss P --link-delay-ms D --link-jitter-ms J --link-seed S] [--signing-key FILE]
                [--wind-m-s V [--wind-dir-deg D]] [--mass-scale K]

Also `python -m bridge.autopilot.cli ...` (the same options). It prints one line per vehicle once its
links are open, runs until interrupted (SIGINT, SIGTERM) or for --duration seconds, then prints
what bad input each vehicle dropped.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from bridge.endpoints import DEFAULT_ENDPOINTS, vehicle_endpoints


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the `sim` verb on an argparse subparsers object."""
    p = subparsers.add_parser(
        "sim",
        help="run the simulator as a PX4-like MAVLink vehicle",
        description="Run the built-in simulator as PX4-like MAVLink vehicles (see bridge/autopilot/README.md).",
    )
    add_arguments(p)
    p.set_defaults(func=cmd_sim)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    defaults = ", ".join(e.url for e in DEFAULT_ENDPOINTS)
    p.add_argument("--vehicle", default="x500", help="vehicle preset (x500, udacity, crazyflie) or YAML path")
    p.add_argument(
        "--mavlink", action="append", metavar="URL",
        help=f"endpoint udpout:|udpin:|tcp:|tcpin:HOST:PORT, repeatable; replaces the defaults ({defaults})",
    )  # fmt: skip
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id of the first vehicle (default 1)")
    p.add_argument("--count", type=int, default=1, help="vehicles in this process: sysids sysid.., ports + index")
    p.add_argument("--speed", type=float, default=1.0, help="speed factor: simulated s per wall s (SIM_SPEED_FACTOR)")
    p.add_argument("--lockstep", action="store_true", help="in OFFBOARD, advance one control period per setpoint (SIM_LOCKSTEP)")
    p.add_argument("--control-period", type=float, default=0.02, metavar="S",
                   help="control period, a multiple of the physics step (SIM_CTRL_DT, default 0.02 = 50 Hz)")
    p.add_argument("--home-lat", type=float, default=47.397742, help="latitude of home, the local origin (deg)")
    p.add_argument("--home-lon", type=float, default=8.545594, help="longitude of home (deg)")
    p.add_argument("--home-alt", type=float, default=488.0, help="altitude of home above mean sea level (m)")
    p.add_argument("--start-task", metavar="TASK",
                   help="start at this task's start state (e.g. hover: 10 m up, rotors at hover speed), "
                        "held there (physics paused) until armed")
    p.add_argument("--mode", default="AUTO.LOITER", help="flight mode at start (default AUTO.LOITER, PX4's Hold)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="set a parameter at start, repeatable")
    p.add_argument("--duration", type=float, help="exit after this many wall-clock seconds")
    p.add_argument("--link-loss", type=float, default=0.0, metavar="P",
                   help="emulated link: each datagram lost with probability P, each way, on every link (default 0)")
    p.add_argument("--link-delay-ms", type=float, default=0.0, metavar="D", help="emulated link: one-way delay (ms, wall time)")
    p.add_argument("--link-jitter-ms", type=float, default=0.0, metavar="J",
                   help="emulated link: delay uniform in D +- J ms (reorders datagrams only as the jitter makes it)")
    p.add_argument("--link-seed", type=int, default=0, metavar="S", help="seed of the emulated link's draws (default 0)")
    p.add_argument("--wind-m-s", type=float, default=0.0, metavar="V",
                   help="the world: a constant horizontal wind of V m/s (0-30, default 0), through the dynamics' "
                        "body drag and propeller inflow, as training's domain_randomization wind")
    p.add_argument("--wind-dir-deg", type=float, default=0.0, metavar="D",
                   help="the compass direction the wind blows from (meteorological: 0 from the north, 90 from "
                        "the east; default 0)")
    p.add_argument("--mass-scale", type=float, default=1.0, metavar="K",
                   help="the world: the vehicle's true mass is K times its file's (0.5-2, default 1); its "
                        "controllers, PX4's and the policy's, still assume the file's")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: the 32-byte secret as 64 hex characters; sign everything sent, "
                        "accept only correctly signed messages (RADIO_STATUS also unsigned)")
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


class _Usage(ValueError):
    pass


def build_vehicles(args: argparse.Namespace):
    """The VehicleRunners the arguments describe (no sockets opened yet)."""
    import numpy as np

    from arsquad.sim.vehicle import load_vehicle
    from bridge import geo
    from bridge.modes import parse_mode_name
    from bridge.autopilot.server import VehicleRunner
    from bridge.autopilot.vehicle import Vehicle, VehicleConfig, wind_from

    if args.count < 1:
        raise _Usage(f"--count must be >= 1, got {args.count}")
    if not 1 <= args.sysid or args.sysid + args.count - 1 > 255:
        raise _Usage(f"sysids {args.sysid}..{args.sysid + args.count - 1} must lie in 1..255")
    if not 0.01 <= args.speed <= 1000:
        raise _Usage(f"--speed must be in [0.01, 1000], got {args.speed}")
    try:
        vehicle = load_vehicle(args.vehicle)
        origin = geo.Origin(args.home_lat, args.home_lon, args.home_alt)
        mode = parse_mode_name(args.mode)
    except ValueError as exc:
        raise _Usage(str(exc)) from None
    try:
        wind = wind_from(args.wind_m_s, args.wind_dir_deg)
    except ValueError as exc:
        raise _Usage(f"--wind-m-s/--wind-dir-deg: {exc}") from None
    initial = None
    if args.start_task:
        from arsquad.tasks.config import load_task
        from arsquad.tasks.core import initial_state

        task = load_task(args.start_task, randomize_init=False)
        initial = np.asarray(initial_state(task, vehicle, None, 1)[0])
    overrides = []
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            overrides.append((name.strip(), float(value)))
        except ValueError:
            raise _Usage(f"--param {item!r}: expected NAME=NUMBER") from None
        if not sep:
            raise _Usage(f"--param {item!r}: expected NAME=NUMBER")
    from bridge.link_emulation import LinkSettings

    try:
        link = LinkSettings(args.link_loss, args.link_delay_ms / 1e3, args.link_jitter_ms / 1e3, args.link_seed)
    except ValueError as exc:
        raise _Usage(str(exc)) from None
    key = None
    if args.signing_key:
        from bridge.signing import load_key

        try:
            key = load_key(args.signing_key)
        except ValueError as exc:
            raise _Usage(str(exc)) from None
    runners = []
    for i in range(args.count):
        try:
            config = VehicleConfig(
                vehicle=vehicle, sysid=args.sysid + i, origin=origin, speed_factor=args.speed,
                lockstep=args.lockstep, control_period_s=args.control_period, initial_state=initial,
                hold_until_armed=initial is not None, start_mode=mode, wind_enu_m_s=wind, mass_scale=args.mass_scale,
            )  # fmt: skip
            v = Vehicle(config)
            for name, value in overrides:
                try:
                    v.set_param(name, value)
                except ValueError as exc:
                    raise _Usage(f"--param: {exc}") from None
            endpoints = vehicle_endpoints(args.mavlink, i)
        except ValueError as exc:
            raise _Usage(str(exc)) from None
        runners.append(VehicleRunner(v, endpoints, link, key))
    return runners


def cmd_sim(args: argparse.Namespace) -> int:
    """Run the vehicles; exit code 0 when stopped, 2 on a usage error."""
    from arsquad.config import ConfigError
    from bridge.autopilot.server import Server

    logging.basicConfig(level=getattr(logging, args.log_level), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        runners = build_vehicles(args)
    except (_Usage, ConfigError) as exc:
        print(f"arsquad sim: {exc}", file=sys.stderr)
        return 2
    server = Server(runners)
    try:
        server.open()
    except OSError as exc:
        print(f"arsquad sim: cannot open the links: {exc}", file=sys.stderr)
        return 2
    previous = signal.signal(signal.SIGTERM, lambda *_: server.stop())
    try:
        for r in runners:
            v = r.vehicle
            clock = "lockstep" if v.params["SIM_LOCKSTEP"] else f"real time x{v.speed_factor:g}"
            links = ", ".join(link.endpoint.url for link in r.links)
            emulated = f", {v.link_settings.describe()}" if v.link_settings is not None else ""
            emulated += ", MAVLink 2 signing" if r.signature_check is not None else ""
            emulated += "" if v.config.nominal_world else f", world: {v.config.describe_world()}"
            print(f"arsquad sim: sysid {v.sysid} {v.config.vehicle.name} on {links} ({clock}, "
                  f"control period {v.control_period_s:g} s{emulated})", flush=True)  # fmt: skip
        server.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        signal.signal(signal.SIGTERM, previous)
    for r in runners:
        print(f"arsquad sim: {r.vehicle.summary()}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bridge.autopilot.cli")
    sub = parser.add_subparsers(dest="verb")
    add_parser(sub)
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] != "sim":
        argv = ["sim", *argv]  # `python -m bridge.autopilot.cli --count 2` works as well as `... sim --count 2`
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
