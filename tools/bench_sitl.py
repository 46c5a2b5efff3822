"""Real autopilots on arsquad's physics (`arsquad sitl ...`): lockstep speed and time to fly.

    python tools/bench_sitl.py [--only ardupilot] [--vehicle x500] [--instance 1]

ardupilot (`bench_ardupilot`): ArduCopter SITL over the JSON protocol, at its SIM_RATE_HZ of 1200
frames per simulated second.
  1. The physics alone: `JsonPhysics.answer` in a loop (parse, PWM map, dynamics step, truth,
     JSON encoding), frames per second of one core.
  2. The whole loop, ArduCopter's process included: `arsquad sitl ardupilot --arducopter` started
     as a user would (its own process), a pymavlink client on ArduCopter's TCP port running the
     GUIDED sequence (pre-arm health, GUIDED, arm, NAV_TAKEOFF 10 m), at each --speedup given.
     Printed per speedup: simulated over wall time between the client's first and last
     LOCAL_POSITION_NED (frames/s = that factor x 1200; lockstep holds: ArduCopter waits for
     every reply, so a speedup above what the loop sustains only runs it flat out), and wall time
     from start to armed and to 10 m, and the CPU each process used (share of one core) over
     that time: which side limits the loop. Target: at least 5x real time.
Figures taken while other work runs on the machine are noisy; say so when quoting them.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the repository's packages and tests/sitl/ardupilot_side.py

ARDUCOPTER = ROOT.parent / "shared" / "autopilots" / "ardupilot" / "arducopter"
ARDUPILOT_FRAME_RATE_HZ = 1200


def bench_ardupilot_physics(vehicle: str = "x500", frames: int = 20000) -> float:
    """Frames per second of the physics alone (no sockets): hover PWM, one frame after another."""
    from arsquad.sim import dynamics
    from arsquad.sim.vehicle import load_vehicle
    from bridge.sitl import ardupilot as ap

    params = load_vehicle(vehicle)
    physics = ap.JsonPhysics(params)
    physics.state = dynamics.hover_state(params)
    hover_pwm = round(1000 + 1000 * params.hover_motor_command)
    packets = [ap.encode_servo_packet(ap.ServoPacket(ARDUPILOT_FRAME_RATE_HZ, i, (hover_pwm,) * 4 + (0,) * 12)) for i in range(frames)]
    physics.answer(ap.parse_servo_packet(packets[0]))  # compile and warm up
    start = time.perf_counter()
    for data in packets[1:]:
        physics.answer(ap.parse_servo_packet(data))
    return (frames - 1) / (time.perf_counter() - start)


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) a process has used so far (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_ardupilot_flight(binary: Path, vehicle: str, instance: int, speedup: float) -> dict:
    """One run of `arsquad sitl ardupilot --arducopter` to 10 m; figures as in the module doc."""
    from bridge.sitl import ardupilot as ap
    from tests.sitl.ardupilot_side import ArduCopterClient

    cmd = [sys.executable, "-m", "bridge.sitl.ardupilot_cli", "ardupilot", "--vehicle", vehicle,
           "--arducopter", str(binary), "--instance", str(instance), "--speedup", f"{speedup:g}", "--duration", "300"]  # fmt: skip
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    client = None
    try:
        copter_pid = None
        for _ in range(2):
            line = proc.stdout.readline()
            if "ArduCopter started (pid " in line:
                copter_pid = int(line.split("(pid ")[1].split(",")[0])
                break
        client = ArduCopterClient(ap.mavlink_port(instance))
        client.wait(lambda: "HEARTBEAT" in client.last, 30.0, "HEARTBEAT")
        client.request_streams()
        client.wait(lambda: client.local_ned() is not None, 60.0, "LOCAL_POSITION_NED")
        first_sim_s, first_wall = client.local_ned()[0], time.monotonic()
        cpu_first = (_cpu_s(proc.pid), _cpu_s(copter_pid))
        client.wait(client.prearm_ok, 300.0, "pre-arm health")
        prearm_wall = time.monotonic() - start
        client.set_mode("GUIDED")
        client.arm()
        armed_wall = time.monotonic() - start
        client.takeoff(10.0)
        client.wait(lambda: client.local_ned()[3] < -9.9, 120.0, "10 m")
        at_10m_wall = time.monotonic() - start
        sim_s = client.local_ned()[0] - first_sim_s
        wall_s = time.monotonic() - first_wall
        factor = sim_s / wall_s
        physics_cpu, copter_cpu = ((_cpu_s(pid) - c0) / wall_s for pid, c0 in zip((proc.pid, copter_pid), cpu_first))
    finally:
        if client is not None:
            client.close()
        os.kill(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    return {
        "speedup": speedup,
        "real_time_factor": factor,
        "frames_per_s": factor * ARDUPILOT_FRAME_RATE_HZ,
        "physics_cpu_share": physics_cpu,
        "arducopter_cpu_share": copter_cpu,
        "prearm_wall_s": prearm_wall,
        "armed_wall_s": armed_wall,
        "at_10m_wall_s": at_10m_wall,
        "summary": out.strip().splitlines()[-1] if out.strip() else "",
    }


def bench_ardupilot(vehicle: str = "x500", instance: int = 1, speedups=(5, 10, 20, 100), binary: Path | None = None) -> list[dict]:
    """Print and return the ArduPilot figures (module doc)."""
    fps = bench_ardupilot_physics(vehicle)
    print(f"ardupilot: physics alone {fps:,.0f} frames/s = {fps / ARDUPILOT_FRAME_RATE_HZ:.1f}x real time at 1200 Hz")
    binary = Path(os.environ.get("ARSQUAD_ARDUCOPTER", binary or ARDUCOPTER))
    if not binary.is_file():
        print(f"ardupilot: {binary} not found (set ARSQUAD_ARDUCOPTER); flight figures skipped")
        return []
    rows = []
    for speedup in speedups:
        r = bench_ardupilot_flight(binary, vehicle, instance, speedup)
        rows.append(r)
        print(
            f"ardupilot --speedup {speedup:g}: {r['frames_per_s']:,.0f} frames/s = {r['real_time_factor']:.1f}x real time"
            f" (ArduCopter included; CPU: physics {r['physics_cpu_share']:.0%}, ArduCopter {r['arducopter_cpu_share']:.0%} of a core);"
            f" wall from start: pre-arm {r['prearm_wall_s']:.1f} s, armed {r['armed_wall_s']:.1f} s,"
            f" 10 m {r['at_10m_wall_s']:.1f} s",
            flush=True,
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", choices=["ardupilot"], help="run one autopilot's benchmark")
    parser.add_argument("--vehicle", default="x500")
    parser.add_argument("--instance", type=int, default=1, help="ArduCopter instance (-I N)")
    parser.add_argument("--speedup", type=float, action="append", help="ArduCopter --speedup (repeatable)")
    args = parser.parse_args(argv)
    if args.only in (None, "ardupilot"):
        bench_ardupilot(args.vehicle, args.instance, tuple(args.speedup or (5, 10, 20, 100)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
