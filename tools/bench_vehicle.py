"""The MAVLink vehicle's speed: lockstep round trips, real-time stream rates, CPU use.

    python tools/bench_vehicle.py [--vehicle x500] [--steps 5000] [--seconds 20] [--port 24740]

1. Lockstep (SIM_LOCKSTEP=1, control period 0.01 s = 100 Hz): a pymavlink client (the common
   dialect's codec on a UDP socket) flies the vehicle in OFFBOARD with SET_ATTITUDE_TARGET (body
   rates and thrust, the `ctbr` level) and waits, after each setpoint, for the LOCAL_POSITION_NED
   of the new simulated time. Printed: control steps per second, round trip, for the default
   streams and for a pilot that keeps only the two streams it needs (the others off).
2. Real time (speed factor 1): every message the vehicle sends for --seconds; printed: measured
   rate against the configured one (from arrival times, first to last), and the CPU the vehicle
   process used (/proc/<pid>/stat), as a share of one core.
The vehicle runs as its own process (`python -m bridge.autopilot.cli`), as a user would run it.
"""

from __future__ import annotations

import argparse
import math
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from bridge.autopilot.telemetry import DEFAULT_RATES_HZ  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


class Client:
    """A minimal pymavlink ground station on a UDP port the vehicle sends to (udpin)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", port))
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.vehicle_addr = None

    def close(self) -> None:
        self.sock.close()

    def recv(self, timeout_s: float) -> list:
        """Messages of the datagrams waiting now (or within timeout_s), with arrival time."""
        ready, _, _ = select.select([self.sock], [], [], timeout_s)
        out = []
        while ready:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            self.vehicle_addr = addr
            now = time.perf_counter()
            out.extend((m, now) for m in (self.mav.parse_buffer(data) or []))
            self.sock.setblocking(False)
        self.sock.setblocking(True)
        return out

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.vehicle_addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def wait(self, mtype: str, timeout_s: float, cond=lambda m: True):
        end = time.perf_counter() + timeout_s
        while (left := end - time.perf_counter()) > 0:
            for m, _ in self.recv(left):
                if m.get_type() == mtype and cond(m):
                    return m
        raise TimeoutError(f"no {mtype} within {timeout_s} s")

    def command(self, command: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))
        return self.wait("COMMAND_ACK", 3.0, lambda m: m.command == command).result


def start_vehicle(port: int, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "bridge.autopilot.cli", "--mavlink", f"udpout:127.0.0.1:{port}", *args]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = p.stdout.readline()
    if "arsquad sim: sysid" not in line:
        p.kill()
        raise RuntimeError(f"vehicle did not start: {line}{p.stdout.read()}")
    return p


def stop_vehicle(p: subprocess.Popen) -> None:
    p.terminate()
    try:
        p.wait(10)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(5)


def cpu_s(pid: int) -> float:
    """utime + stime of a process (s), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_lockstep(args, pilot_streams_only: bool) -> dict:
    port = args.port
    p = start_vehicle(port, "--vehicle", args.vehicle, "--lockstep", "--control-period", "0.01", "--start-task", "hover")
    c = Client(port)
    try:
        c.wait("HEARTBEAT", 10.0)
        if pilot_streams_only:
            for mid in DEFAULT_RATES:
                if mid not in (mavlink.MAVLINK_MSG_ID_HEARTBEAT,):
                    c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1)
        for mid in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 10000) == 0
        from arsquad.sim.vehicle import load_vehicle

        thrust = load_vehicle(args.vehicle).hover_collective_thrust
        sp = mavlink.MAVLink_set_attitude_target_message(
            0, 1, 1, mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, [1, 0, 0, 0], 0.0, 0.0, 0.0, thrust
        )
        for _ in range(3):
            c.send(sp)
            time.sleep(0.05)
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == 0, "OFFBOARD refused"
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0, "arming refused"
        # lockstep: time stands still until the next setpoint; the first one starts the clock
        c.send(sp)
        last = t_first = c.wait("LOCAL_POSITION_NED", 2.0).time_boot_ms
        cpu0, t0 = cpu_s(p.pid), time.perf_counter()
        for _ in range(args.steps):
            c.send(sp)
            m = c.wait("LOCAL_POSITION_NED", 2.0, lambda m: m.time_boot_ms > last)
            last = m.time_boot_ms
        wall = time.perf_counter() - t0
        cpu = cpu_s(p.pid) - cpu0
        return {
            "streams": "pilot's two only" if pilot_streams_only else "PX4 defaults + the pilot's two at 100 Hz",
            "steps_per_s": args.steps / wall,
            "round_trip_us": wall / args.steps * 1e6,
            "sim_s_per_wall_s": (last - t_first) / 1000.0 / wall,
            "sim_time_advanced_ms": last - t_first,
            "vehicle_cpu_share": cpu / wall,
            "final_z_ned_m": m.z,
        }
    finally:
        c.close()
        stop_vehicle(p)


DEFAULT_RATES = DEFAULT_RATES_HZ  # the vehicle's own table (message id -> Hz)


def bench_realtime(args) -> tuple[list[dict], float]:
    port = args.port + 1
    p = start_vehicle(port, "--vehicle", args.vehicle)
    c = Client(port)
    try:
        c.wait("HEARTBEAT", 10.0)
        c.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # let it know us (no effect)
        settle = time.perf_counter() + 2.0  # what queued up before we listened arrives in a burst
        while time.perf_counter() < settle:
            c.recv(0.1)
        arrivals: dict[str, list[float]] = {}
        cpu0, t0 = cpu_s(p.pid), time.perf_counter()
        while time.perf_counter() - t0 < args.seconds:
            for m, t in c.recv(0.1):
                arrivals.setdefault(m.get_type(), []).append(t)
        wall = time.perf_counter() - t0
        cpu_share = (cpu_s(p.pid) - cpu0) / wall
    finally:
        c.close()
        stop_vehicle(p)
    rows = []
    for mid, hz in sorted(DEFAULT_RATES.items(), key=lambda kv: -kv[1]):
        name = mavlink.mavlink_map[mid].msgname
        ts = arrivals.get(name, [])
        measured = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) >= 3 else math.nan
        rows.append({"message": name, "configured_hz": hz, "measured_hz": measured,
                     "error_pct": 100.0 * (measured - hz) / hz, "count": len(ts)})  # fmt: skip
    return rows, cpu_share


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicle", default="x500")
    ap.add_argument("--steps", type=int, default=5000, help="lockstep control steps per run")
    ap.add_argument("--seconds", type=float, default=20.0, help="real-time measurement window")
    ap.add_argument("--port", type=int, default=24740, help="UDP port of the client (and port + 1)")
    args = ap.parse_args(argv)

    print(f"lockstep, vehicle {args.vehicle}, control period 0.01 s (100 Hz), {args.steps} steps, pymavlink client")
    for pilot_only in (False, True):
        r = bench_lockstep(args, pilot_only)
        print(f"  streams: {r['streams']}")
        print(f"    {r['steps_per_s']:8.0f} control steps/s round trip ({r['round_trip_us']:.0f} us each), "
              f"{r['sim_s_per_wall_s']:.1f}x real time, vehicle process {100 * r['vehicle_cpu_share']:.0f}% of a core; "
              f"simulated {r['sim_time_advanced_ms']} ms, final z {r['final_z_ned_m']:.3f} m NED")  # fmt: skip
    print(f"\nreal time (speed factor 1), vehicle {args.vehicle}, {args.seconds:g} s window")
    rows, cpu_share = bench_realtime(args)
    print(f"  {'message':<24} {'configured Hz':>13} {'measured Hz':>12} {'error %':>8} {'count':>6}")
    worst = 0.0
    for r in rows:
        worst = max(worst, abs(r["error_pct"])) if math.isfinite(r["error_pct"]) else math.inf
        print(f"  {r['message']:<24} {r['configured_hz']:>13g} {r['measured_hz']:>12.3f} {r['error_pct']:>8.2f} {r['count']:>6}")
    print(f"  worst rate error {worst:.2f}% (target within 5%); vehicle CPU {100 * cpu_share:.1f}% of one core")
    return 0


if __name__ == "__main__":
    sys.exit(main())
