"""Real autopilots on arsquad's physics (`arsquad sitl ...`): lockstep speed and time to fly.

    python tools/bench_sitl.py [--only ardupilot|px4|policies] [--vehicle x500] [--instance 1] [--px4-instance 1]

px4 (`bench_px4`): PX4 SITL over simulator_mavlink, lockstep at 250 Hz (4 ms steps).
  1. The simulator alone: the server's per-step work in a loop without sockets
     (`Px4SimServer.step_frames`: sensor model, HIL_SENSOR/HIL_GPS/HIL_STATE_QUATERNION frames;
     `take`: HIL_ACTUATOR_CONTROLS decoding; `Px4Sim.advance`: dynamics step), steps per second.
  2. Lockstep with PX4's own process: PX4 started by `Px4Process`, the server in this process (no
     MAVLink client here, nothing else competing for this interpreter), --speed 0: steps per
     second once PX4 answers every step (after its boot), and the CPU each process used. Target:
     at least 10x real time (2500 steps/s).
  3. Time to fly: `arsquad sitl px4 --px4 ... --speed 0` started as a user would, a pymavlink client
     on PX4's API link (udp 14540+N): wall time from the start to armable, armed and 10 m (AUTO.TAKEOFF
     with MIS_TAKEOFF_ALT 11: the altitude PX4 estimates passes 10 m), and to landed and disarmed
     after 5 s of Hold.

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
  3. What the machine allows, for comparison (`bench_ardupilot_limits`, --speedup 100, 8 s wall
     each): ArduCopter on its built-in physics (`--model quad`, copter.parm), and ArduCopter on
     a JSON responder that does no physics (`--serve-null-json`, its own process: every packet
     answered at once with the state at rest): the loop's floor with a Python responder.
policies (`bench_policies`): the hover RMS of each shipped ctbr policy on each autopilot: the four
flights of tests/pilot/real_flights.py (PX4 on arsquad's x500, PX4 SIH, ArduCopter on arsquad's
x500, ArduCopter's quad), each `arsquad fly` for 10 s at its case's speed-up; printed per flight:
RMS and largest position error (m), the end of the flight, thrust scale and steps.
Figures taken while other work runs on the machine are noisy; say so when quoting them.

Before the cheap per-step path (bridge/sitl/README.md, "Lockstep speed"), on an idle machine
(2026-12-15): PX4 lockstep 2,133 steps/s = 8.5x real time (server 62 %, PX4 64 % of a core);
ArduCopter whole loop 3,886 frames/s = 3.2x (physics alone 16,145 frames/s = 13.5x). The
output repeats these as "before" beside each figure taken now.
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
PX4 = ROOT.parent / "shared" / "autopilots" / "px4" / "bin" / "px4"
PX4_STEP_RATE_HZ = 250
BEFORE = {  # idle-machine figures before the per-step path was made cheap (module doc)
    "px4_lockstep": "2,133 steps/s = 8.5x",
    "ardupilot_loop": "3,886 frames/s = 3.2x at --speedup 5",
    "ardupilot_physics": "16,145 frames/s = 13.5x",
}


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

    cmd = [sys.executable, "-m", "bridge.sitl.ardupilot_cli", "--vehicle", vehicle,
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
    print(f"ardupilot: physics alone {fps:,.0f} frames/s = {fps / ARDUPILOT_FRAME_RATE_HZ:.1f}x real time at 1200 Hz"
          f" (before, idle: {BEFORE['ardupilot_physics']})")  # fmt: skip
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
            f" 10 m {r['at_10m_wall_s']:.1f} s (before, idle: {BEFORE['ardupilot_loop']})",
            flush=True,
        )
    lim = bench_ardupilot_limits(binary, instance)
    for name, what in (("builtin", "its built-in physics (--model quad)"), ("null_json", "a JSON responder that does no physics")):
        r = lim[name]
        print(
            f"ardupilot limits, --speedup 100, ArduCopter on {what}: {r['frames_per_s']:,.0f} frames/s ="
            f" {r['real_time_factor']:.1f}x real time (CPU: ArduCopter {r['arducopter_cpu_share']:.0%}"
            + (f", responder {r['physics_cpu_share']:.0%}" if name == "null_json" else "") + " of a core)",
            flush=True,
        )
    return rows


def serve_null_json(port: int, duration_s: float) -> None:
    """A JSON "physics" that does no physics: every servo packet answered at once with the state
    at rest on the ground (the time advancing one frame per new frame_count), for the loop's
    floor: ArduCopter and a Python UDP responder with nothing to compute. Runs in its own process
    (`--serve-null-json PORT`): a client in the same interpreter would share its GIL."""
    import socket
    import struct

    line = '\n{{"timestamp":{:.9f},"imu":{{"gyro":[0,0,0],"accel_body":[0,0,-9.80665]}},' \
           '"position":[0,0,0],"velocity":[0,0,0],"quaternion":[1,0,0,0]}}\n'  # fmt: skip
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 0, 200_000))
    end = time.monotonic() + duration_s
    last, t, reply = None, 0.0, b""
    while time.monotonic() < end:
        try:
            data, peer = sock.recvfrom(512)
        except (BlockingIOError, TimeoutError):
            continue
        rate, count = struct.unpack_from("<HI", data, 2)
        if count != last:
            last, t = count, t + 1.0 / rate
            reply = line.format(t).encode()
        sock.sendto(reply, peer)


def _arducopter_rate(cmd: list[str], folder: Path, instance: int, wall_s: float, other_pid: int | None) -> dict:
    """Start ArduCopter (`cmd`, in `folder`), connect a client (SITL time starts then), and measure
    simulated over wall time from ATTITUDE's time_boot_ms over `wall_s` after the first one;
    CPU shares of ArduCopter and of `other_pid` (its physics) over that time."""
    from bridge.sitl import ardupilot as ap
    from tests.sitl.ardupilot_side import ArduCopterClient

    log = open(folder / "arducopter.log", "wb")
    copter = subprocess.Popen(cmd, cwd=folder, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    client = None
    try:
        client = ArduCopterClient(ap.mavlink_port(instance))
        client.wait(lambda: "HEARTBEAT" in client.last, 30.0, "HEARTBEAT")
        client.request_streams()
        client.wait(lambda: "ATTITUDE" in client.last, 30.0, "ATTITUDE")
        client.pump(1.0)  # past the start
        t0, w0 = client.last["ATTITUDE"].time_boot_ms / 1000.0, time.monotonic()
        c0 = (_cpu_s(copter.pid), _cpu_s(other_pid) if other_pid else 0.0)
        client.pump(wall_s)
        sim_s, wall = client.last["ATTITUDE"].time_boot_ms / 1000.0 - t0, time.monotonic() - w0
        cpu = (_cpu_s(copter.pid) - c0[0], (_cpu_s(other_pid) - c0[1]) if other_pid else 0.0)
    finally:
        if client is not None:
            client.close()
        os.kill(copter.pid, signal.SIGTERM)
        try:
            copter.wait(10)
        except subprocess.TimeoutExpired:
            os.kill(copter.pid, signal.SIGKILL)
            copter.wait(10)
        log.close()
    return {"real_time_factor": sim_s / wall, "frames_per_s": sim_s / wall * ARDUPILOT_FRAME_RATE_HZ,
            "arducopter_cpu_share": cpu[0] / wall, "physics_cpu_share": cpu[1] / wall}  # fmt: skip


def bench_ardupilot_limits(binary: Path, instance: int, speedup: float = 100.0, wall_s: float = 8.0) -> dict:
    """What this machine allows, for comparison (module doc): ArduCopter with its built-in physics
    (`--model quad`, copter.parm) and ArduCopter on the null JSON responder, at `speedup`."""
    import shutil
    import tempfile

    from bridge.sitl import ardupilot as ap

    out = {}
    folder = Path(tempfile.mkdtemp(prefix=f"arsquad-bench-arducopter-{instance}-"))
    try:
        common = ["--speedup", f"{speedup:g}", "-I", str(instance), "-w", "--home", ap.home_argument()]
        out["builtin"] = _arducopter_rate(
            [str(binary), "--model", "quad", "--defaults", str(binary.parent / "copter.parm"), *common], folder, instance, wall_s, None
        )
        null = subprocess.Popen([sys.executable, __file__, "--serve-null-json", str(ap.json_port(instance)), "--duration", str(wall_s + 40)],
                                cwd=ROOT, stdin=subprocess.DEVNULL)  # fmt: skip
        try:
            time.sleep(1.0)  # bound before ArduCopter sends
            x_frame = [str(binary.parent / "copter.parm"), str(binary.parent / "copter-X.parm")]
            out["null_json"] = _arducopter_rate(
                [str(binary), "--model", "JSON:127.0.0.1", "--defaults", ",".join(x_frame), *common], folder, instance, wall_s, null.pid
            )
        finally:
            os.kill(null.pid, signal.SIGTERM)
            null.wait(10)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return out


# ---- PX4 ----------------------------------------------------------------------------------------
def bench_px4_simulator(vehicle: str = "x500", steps: int = 20000) -> float:
    """Steps per second of the server's per-step work alone (no sockets): `Px4SimServer.step_frames`
    (sensors, HIL_SENSOR/HIL_GPS/HIL_STATE_QUATERNION frames), `take` of PX4's answer (packed
    beforehand), `Px4Sim.advance` (the dynamics step)."""
    from pymavlink.dialects.v20 import common as mavlink

    from arsquad.sim.vehicle import load_vehicle
    from bridge.sitl.mavlink_wire import Packer
    from bridge.sitl.px4_airframe import vehicle_motor_map
    from bridge.sitl.px4_server import STEP_US, Px4Sim, Px4SimServer

    params = load_vehicle(vehicle)
    sim = Px4Sim(params, vehicle_motor_map(params))
    sim.hil_state_interval_us = 5000  # as PX4 asks
    server = Px4SimServer(sim)  # opens nothing
    px4 = Packer(mavlink.MAVLink_hil_actuator_controls_message, 1, 1)
    hover = [params.hover_motor_command] * 4 + [0.0] * 12
    warm = 200
    answers = [px4.pack(k & 0xFF, (STEP_US * (k + 1), hover, 129, 1)) for k in range(warm + steps)]

    def one_step(k: int) -> None:
        server.step_frames()
        server.take(answers[k])
        sim.advance()

    for k in range(warm):  # compile and warm up
        one_step(k)
    start = time.perf_counter()
    for k in range(warm, warm + steps):
        one_step(k)
    return steps / (time.perf_counter() - start)


def bench_px4_lockstep(binary: Path, vehicle: str, instance: int, duration_s: float = 30.0) -> dict:
    """PX4 and the server in lockstep at --speed 0 for `duration_s` of sim time (module doc, 2)."""
    from arsquad.sim.vehicle import load_vehicle
    from bridge.sitl.px4_airframe import vehicle_motor_map
    from bridge.sitl.px4_process import Px4Process
    from bridge.sitl.px4_server import SIMULATOR_PORT, Px4Sim, Px4SimServer

    params = load_vehicle(vehicle)
    sim = Px4Sim(params, vehicle_motor_map(params))
    marks = {}

    def on_step(s) -> None:
        if s.controls_received and "wall" not in marks:
            marks.update(wall=time.monotonic(), steps=s.steps, cpu=(time.process_time(), _cpu_s(px4.pid)))

    server = Px4SimServer(sim, port=SIMULATOR_PORT + instance, speed=0, on_step=on_step)
    px4 = Px4Process(binary, params, instance, speed_factor=10.0)
    server.listen()
    try:
        px4.start()
        if not server.accept(30.0):
            raise RuntimeError("PX4 did not connect:\n" + px4.log_tail())
        stats = server.run(duration_s)
        wall = time.monotonic() - marks["wall"]
        cpu_self, cpu_px4 = time.process_time() - marks["cpu"][0], _cpu_s(px4.pid) - marks["cpu"][1]
    finally:
        server.close()
        px4.stop()
    steps = stats.steps - marks["steps"]
    return {
        "steps_per_s": steps / wall,
        "real_time_factor": steps / wall / PX4_STEP_RATE_HZ,
        "server_cpu_share": cpu_self / wall,
        "px4_cpu_share": cpu_px4 / wall,
        "timeouts": stats.lockstep_timeouts,
        "summary": stats.summary(),
    }


def bench_px4_flight(binary: Path, vehicle: str, instance: int) -> dict:
    """`arsquad sitl px4 --px4 --speed 0` past 10 m, 5 s of Hold, land (module doc, 3)."""
    from bridge.sitl.px4_client import Px4Api, fly_takeoff_hold_land

    cmd = [sys.executable, "-m", "arsquad.cli", "sitl", "px4", "--vehicle", vehicle, "--px4", str(binary),
           "--instance", str(instance), "--speed", "0", "--param", "MIS_TAKEOFF_ALT=11"]  # fmt: skip
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    api = Px4Api(14540 + instance)
    try:
        api.open(60.0)
        r = fly_takeoff_hold_land(api, start, hold_s=5.0, climb_to_m=10.0, timeout_s=120.0)
    finally:
        api.close()
        os.kill(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    return {"report": r, "summary": out.strip().splitlines()[-1] if out.strip() else ""}


def bench_px4(vehicle: str = "x500", instance: int = 1, binary: Path | None = None) -> dict:
    """Print and return the PX4 figures (module doc)."""
    sps = bench_px4_simulator(vehicle)
    print(f"px4: simulator alone {sps:,.0f} steps/s = {sps / PX4_STEP_RATE_HZ:.1f}x real time at 250 Hz", flush=True)
    binary = Path(os.environ.get("ARSQUAD_PX4", binary or PX4))
    if not binary.is_file():
        print(f"px4: {binary} not found (set ARSQUAD_PX4); lockstep and flight figures skipped")
        return {"simulator_steps_per_s": sps}
    lock = bench_px4_lockstep(binary, vehicle, instance)
    print(
        f"px4 lockstep --speed 0: {lock['steps_per_s']:,.0f} steps/s = {lock['real_time_factor']:.1f}x real time"
        f" (PX4 included; CPU: server {lock['server_cpu_share']:.0%}, PX4 {lock['px4_cpu_share']:.0%} of a core;"
        f" {lock['timeouts']} lockstep timeouts; before, idle: {BEFORE['px4_lockstep']})",
        flush=True,
    )
    flight = bench_px4_flight(binary, vehicle, instance)
    r = flight["report"]
    print(
        f"px4 flight --speed 0: wall from start: armable {r.armable_wall_s:.1f} s, armed {r.armed_wall_s:.1f} s,"
        f" 10 m {r.climbed_wall_s:.1f} s, landed {r.landed_wall_s:.1f} s, disarmed {r.disarmed_wall_s:.1f} s"
        f" ({r.sim_time_s:.1f} s simulated); Hold max deviation {r.hold_max_deviation_m:.2f} m",
        flush=True,
    )
    print(f"px4: {flight['summary']}")
    return {"simulator_steps_per_s": sps, "lockstep": lock, "flight": flight}


def bench_policies(cases: list[str] | None = None) -> list[dict]:
    """Hover RMS of each shipped ctbr policy on each autopilot (tests/pilot/real_flights.py)."""
    import tempfile

    from tests.pilot.real_flights import CASES, fly_case

    rows = []
    print(f"{'autopilot':<16} {'policy':<28} {'speed':>5} {'RMS m':>7} {'max m':>7} {'steps':>5}  end")
    for name in cases or list(CASES):
        case = CASES[name]
        with tempfile.TemporaryDirectory(prefix=f"arsquad-bench-{name}-") as folder:
            try:
                s = fly_case(case, Path(folder))
            except KeyboardInterrupt:
                raise
            except BaseException as exc:  # a missing binary skips (pytest's Skipped), a failed flight says why
                print(f"{name:<16} {case.policy:<28} {case.speed:>5g}  not flown: {str(exc).splitlines()[0][:80]}")
                continue
        rows.append(dict(case=name, **{k: v for k, v in s.items() if k != "log"}))
        print(f"{name:<16} {case.policy:<28} {case.speed:>5g} {s['rms_position_error_m']:>7.3f} "
              f"{s['max_position_error_m']:>7.3f} {s['steps']:>5}  {s['end_reason']} (thrust x{s['thrust_scale']:.3f})", flush=True)  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", choices=["ardupilot", "px4", "policies"], help="run one part of the benchmark")
    parser.add_argument("--vehicle", default="x500")
    parser.add_argument("--instance", type=int, default=1, help="ArduCopter instance (-I N)")
    parser.add_argument("--speedup", type=float, action="append", help="ArduCopter --speedup (repeatable)")
    parser.add_argument("--px4-instance", type=int, default=1, help="PX4 instance (-i N)")
    parser.add_argument("--serve-null-json", type=int, metavar="PORT", help=argparse.SUPPRESS)  # bench_ardupilot_limits
    parser.add_argument("--duration", type=float, default=60.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve_null_json:
        serve_null_json(args.serve_null_json, args.duration)
        return 0
    if args.only in (None, "px4"):
        bench_px4(args.vehicle, args.px4_instance)
    if args.only in (None, "ardupilot"):
        bench_ardupilot(args.vehicle, args.instance, tuple(args.speedup or (5, 10, 20, 100)))
    if args.only in (None, "policies"):
        bench_policies()
    return 0


if __name__ == "__main__":
    sys.exit(main())
