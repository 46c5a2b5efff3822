"""The real ArduCopter SITL flying arsquad's x500 over the JSON protocol (binary from
ARSQUAD_ARDUCOPTER or ../shared/autopilots/ardupilot; skipped with the reason elsewhere).

ArduCopter runs at a high --speedup (lockstep: as fast as the physics answers), on a free
instance (tests/real_autopilots.py) in its own temporary folder, and is stopped by its pid."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from arsquad.sim.layout import S
from arsquad.sim.vehicle import load_vehicle
from bridge.sitl import ardupilot as ap
from tests.real_autopilots import ROOT, arducopter_binary, free_ardupilot_instance
from tests.sitl.ardupilot_side import ArduCopterClient, mav

SPEEDUP = 50  # an upper bound: in lockstep ArduCopter runs as fast as the replies come
HOLD_S = 10.0  # simulated seconds of GUIDED position hold checked
HOLD_TOLERANCE_M = 0.5
G = 9.81


@pytest.fixture
def flight():
    """ArduCopter on arsquad's x500 (32-channel servo packets): the physics server (a thread), the
    first servo packet it saw, and a MAVLink client on ArduCopter's TCP port."""
    binary = arducopter_binary()
    instance = free_ardupilot_instance()
    params = load_vehicle("x500")
    physics = ap.JsonPhysics(params)
    server = ap.JsonPhysicsServer(physics, ap.json_port(instance)).open()
    first_packets = []
    copter = ap.ArduCopterProcess(binary, params, instance, SPEEDUP, extra_params={"SERVO_32_ENABLE": 1})

    def on_first(packet, peer):
        first_packets.append(packet)

    thread = threading.Thread(target=server.serve, args=(time.monotonic() + 280.0, on_first, 0.05), daemon=True)
    thread.start()
    client = None
    try:
        copter.start()
        client = ArduCopterClient(ap.mavlink_port(instance))
        yield physics, server, first_packets, client
    finally:
        if client is not None:
            client.close()
        folder = copter.folder
        code = copter.stop()
        server.stop()
        thread.join(5.0)
        server.close()
        assert code == 0, f"ArduCopter exited with {code}"
        assert folder is None or not folder.exists()


def test_guided_takeoff_hold_thrust_and_land_on_our_x500(flight):
    physics, server, first_packets, client = flight
    params = physics.params
    client.wait(lambda: "HEARTBEAT" in client.last, 20.0, "HEARTBEAT")
    hb = client.last["HEARTBEAT"]
    assert (hb.autopilot, hb.type) == (3, 2)  # ArduPilot, quadrotor
    client.request_streams()
    client.wait(client.prearm_ok, 120.0, "pre-arm health (GPS fix, EKF position, PREARM_CHECK)")
    assert server.packets > 0 and server.bad_packets == 0
    assert len(first_packets[0].pwm_us) == 32  # SERVO_32_ENABLE=1: the 32-channel packets (the CLI test sees 16)
    assert any("EKF3 IMU0 is using GPS" in t for t in client.texts)
    # home 1 m above sea level: the field elevation is set once, not reset every second (0 m)
    assert sum("Field Elevation Set" in t for t in client.texts) <= 1, client.texts

    client.set_mode("GUIDED")
    client.arm()
    client.takeoff(10.0)
    client.wait(lambda: client.local_ned() is not None and client.local_ned()[3] < -9.5, 60.0, "climb through 9.5 m")
    client.pump(1.0)

    # ArduCopter's own GUIDED position hold at the takeoff point, 10 m up, for 10 s simulated
    t0 = client.local_ned()[0]
    target_enu = np.array([physics.state[0, S.POS][0], physics.state[0, S.POS][1], 10.0])
    worst_estimate, worst_truth, samples = 0.0, 0.0, 0
    start_ned = client.local_ned()
    while client.local_ned()[0] < t0 + HOLD_S:
        client.wait(lambda: client.local_ned()[0] > t0 + 0.05 * samples, 20.0, "LOCAL_POSITION_NED")
        _, x, y, z = client.local_ned()
        worst_estimate = max(worst_estimate, math.dist((x, y, z), (start_ned[1], start_ned[2], -10.0)))
        worst_truth = max(worst_truth, float(np.linalg.norm(physics.state[0, S.POS] - target_enu)))
        samples += 1
    print(f"GUIDED hold {HOLD_S} s: worst estimate {worst_estimate:.3f} m, truth {worst_truth:.3f} m")
    assert samples > 50
    assert worst_estimate <= HOLD_TOLERANCE_M, f"estimate strayed {worst_estimate:.3f} m"
    assert worst_truth <= HOLD_TOLERANCE_M, f"truth strayed {worst_truth:.3f} m"
    assert physics.state[0, S.CRASHED] == 0.0

    # GUID_OPTIONS bit 3, thrust as thrust: ArduCopter's thrust is our ctbr collective (fraction of
    # the rotors' max thrust); at hover_collective_thrust it holds, 0.1 more climbs at 0.1/hover g
    client.set_param("GUID_OPTIONS", 8)
    for extra, accel_up_m_s2 in ((0.0, 0.0), (0.1, 0.1 / params.hover_collective_thrust * G)):
        t_start, v_start = client.local_ned()[0], physics.state[0, S.VEL][2]
        while client.local_ned()[0] < t_start + 1.0:
            client.attitude_target(params.hover_collective_thrust + extra)
            client.pump(0.02)
        dt = client.local_ned()[0] - t_start
        assert (physics.state[0, S.VEL][2] - v_start) / dt == pytest.approx(accel_up_m_s2, abs=0.1), extra
    client.set_param("GUID_OPTIONS", 0)

    client.set_mode("LAND")
    client.wait(lambda: not client.armed(), 120.0, "disarm after LAND")
    assert physics.state[0, S.POS][2] == pytest.approx(0.0, abs=0.01)
    assert physics.state[0, S.CRASHED] == 0.0
    assert np.linalg.norm(physics.state[0, S.POS][:2] - target_enu[:2]) < 1.0  # landed below the hold


def test_cli_starts_arducopter_answers_and_stops_it():
    """`arsquad sitl ardupilot --arducopter PATH`: a line at the first servo packet (once a client
    is on ArduCopter's TCP port), a reboot seen as a restart, and at SIGTERM ArduCopter stopped
    and a summary printed."""
    binary = arducopter_binary()
    instance = free_ardupilot_instance()
    cmd = [sys.executable, "-m", "bridge.sitl.ardupilot_cli", "--vehicle", "x500",
           "--arducopter", str(binary), "--instance", str(instance), "--speedup", "20", "--duration", "60"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    client = None
    try:
        lines = [proc.stdout.readline() for _ in range(2)]
        assert "listening on UDP 127.0.0.1:%d" % ap.json_port(instance) in lines[0], lines
        assert "ArduCopter started (pid" in lines[1], lines
        copter_pid = int(lines[1].split("(pid ")[1].split(",")[0])
        client = ArduCopterClient(ap.mavlink_port(instance))
        client.wait(lambda: "HEARTBEAT" in client.last, 20.0, "HEARTBEAT")
        assert "16 channels at 1200 Hz" in proc.stdout.readline()
        client.pump(1.0)
        # a reboot restarts SITL in the same process: frame_count starts again, the physics resets
        client.link.mav.command_long_send(1, 1, mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, 0, 0, 0, 0, 0, 0)
        client.pump(1.0)
        client.close()
        client = ArduCopterClient(ap.mavlink_port(instance))
        client.wait(lambda: "HEARTBEAT" in client.last, 20.0, "HEARTBEAT after the reboot")
        client.pump(1.0)
    finally:
        if client is not None:
            client.close()
        os.kill(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
    assert "frames" in out and "1 restarts, 0 bad packets" in out, out
    with pytest.raises(ProcessLookupError):
        os.kill(copter_pid, 0)  # ArduCopter is gone
