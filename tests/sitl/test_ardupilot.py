"""`arsquad sitl ardupilot` without ArduCopter: servo packets, ArduCopter's motor numbering on our
rotors (torque signs), the JSON reply against the truth, and lockstep with a scripted UDP client.

Expected signs come from ArduCopter's motor table (shared/autopilots/ardupilot/README.md: angle
clockwise from the nose, prop direction), written out here per motor, not computed."""

from __future__ import annotations

import dataclasses
import json
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import S
from arsquad.sim.vehicle import load_vehicle
from bridge.sitl import ardupilot as ap
from bridge.sitl import ardupilot_cli

G = 9.81
DT_1200 = 1.0 / 1200


def _packet16(frame_count, pwm=(1000,) * 4, rate=1200):
    pwm = tuple(pwm) + (0,) * (16 - len(pwm))
    return struct.pack("<HHI16H", 18458, rate, frame_count, *pwm)


def _packet32(frame_count, pwm=(1000,) * 4, rate=1200):
    pwm = tuple(pwm) + (0,) * (32 - len(pwm))
    return struct.pack("<HHI32H", 29569, rate, frame_count, *pwm)


# ---- servo packets -------------------------------------------------------------------------------
def test_parse_16_channels():
    pwm = tuple(1000 + 10 * i for i in range(16))
    p = ap.parse_servo_packet(struct.pack("<HHI16H", 18458, 1200, 77, *pwm))
    assert (p.frame_rate_hz, p.frame_count, p.pwm_us) == (1200, 77, pwm)


def test_parse_32_channels():
    pwm = tuple(1100 + i for i in range(32))
    p = ap.parse_servo_packet(struct.pack("<HHI32H", 29569, 400, 2**32 - 1, *pwm))
    assert (p.frame_rate_hz, p.frame_count, p.pwm_us) == (400, 2**32 - 1, pwm)
    assert ap.parse_servo_packet(ap.encode_servo_packet(p)) == p


@pytest.mark.parametrize(
    "data,reason",
    [
        (b"", "too short"),
        (b"\x1a", "too short"),
        (struct.pack("<HHI16H", 12345, 1200, 0, *([1000] * 16)), "magic 12345"),
        (_packet16(0)[:39], "has 39 bytes, expected 40"),
        (_packet16(0) + b"\x00", "has 41 bytes, expected 40"),
        (struct.pack("<HHI16H", 29569, 1200, 0, *([1000] * 16)), "has 40 bytes, expected 72"),
        (_packet32(0)[:60], "has 60 bytes, expected 72"),
        (_packet16(0, rate=0), "frame_rate 0"),
    ],
)
def test_bad_packets_are_clear_errors(data, reason):
    with pytest.raises(ValueError, match=reason):
        ap.parse_servo_packet(data)


# ---- motor numbering and torque signs ---------------------------------------------------------------
# ArduCopter's motors 1..4 (README): expected sign of (roll, pitch, yaw) acceleration, body FRD,
# when that motor alone speeds up. Roll: a lifted right side rolls left (-); pitch: a lifted front
# pitches up (+); yaw: a CCW prop drags the body clockwise, yaw right (+).
EXPECTED_SIGNS = {
    1: [(-1, 1, 1), (1, -1, 1), (1, 1, -1), (-1, -1, -1)],  # X: FR CCW, RL CCW, FL CW, RR CW
    0: [(-1, 0, 1), (1, 0, 1), (0, 1, -1), (0, -1, -1)],  # +: R CCW, L CCW, F CW, B CW
    6: [(-1, 0, -1), (1, 0, -1), (0, 1, 1), (0, -1, 1)],  # + reversed: R CW, L CW, F CCW, B CCW
}


def _plus_vehicle():
    """udacity's + layout with ArduCopter's + prop directions (front/back CW, left/right CCW)."""
    return dataclasses.replace(load_vehicle("udacity"), name="plus-ardupilot", rotor_spin=(-1, -1, 1, 1))


VEHICLES = {
    "x500": (lambda: load_vehicle("x500"), 1),
    "plus": (_plus_vehicle, 0),
    "ardupilot-quad": (lambda: load_vehicle("ardupilot-quad"), 0),  # ArduCopter's own SITL quad
    "udacity": (lambda: load_vehicle("udacity"), 6),
}


@pytest.mark.parametrize("which", list(VEHICLES))
def test_motor_map_matches_arducopter_frame(which):
    make, frame_type = VEHICLES[which]
    mapping = ap.motor_map(make())
    assert mapping.frame_type == frame_type
    assert ap.ardupilot_parameters(make())["FRAME_TYPE"] == frame_type


def test_layout_no_arducopter_frame_matches_is_a_clear_error():
    odd = dataclasses.replace(load_vehicle("x500"), rotor_spin=(-1, -1, 1, 1))  # X, props reversed (H)
    with pytest.raises(ValueError, match="match no ArduCopter quad frame"):
        ap.motor_map(odd)


def _hover_pwm(params, mapping):
    return mapping.pwm_min_us + params.hover_motor_command * (mapping.pwm_max_us - mapping.pwm_min_us)


@pytest.mark.parametrize("which", list(VEHICLES))
def test_each_motor_lands_on_its_rotor(which):
    """Raise ArduCopter's motor i alone above hover: the body accelerates about the axes its
    position and prop direction say, seen through the whole chain (PWM -> command -> dynamics ->
    JSON reply's gyro, FRD)."""
    make, frame_type = VEHICLES[which]
    params = make()
    for motor in range(4):
        physics = ap.JsonPhysics(params)
        physics.state = dynamics.hover_state(params)
        pwm = [round(_hover_pwm(params, physics.mapping))] * 4
        pwm[motor] += 150
        for frame in range(24):  # 20 ms
            reply = json.loads(physics.answer(ap.ServoPacket(1200, frame, tuple(pwm) + (0,) * 12)))
        gyro_frd = np.array(reply["imu"]["gyro"])
        small = np.abs(gyro_frd) < 0.01 * np.abs(gyro_frd).max()  # cross-coupling through w x Jw
        signs = tuple(int(s) for s in np.sign(np.where(small, 0.0, gyro_frd)))
        assert signs == EXPECTED_SIGNS[frame_type][motor], f"motor {motor + 1}: gyro FRD {gyro_frd}"


@pytest.mark.parametrize("which", list(VEHICLES))
def test_rate_effectiveness_is_diagonal_and_positive(which):
    make, _ = VEHICLES[which]
    params = make()
    e = ap.rate_effectiveness_frd(params, ap.motor_map(params))
    assert np.all(np.diag(e) > 0)
    np.testing.assert_allclose(e - np.diag(np.diag(e)), 0.0, atol=1e-9)


def test_pwm_to_command_is_linear_between_the_ends_and_clipped():
    params = load_vehicle("udacity")
    mapping = ap.motor_map(params)  # + reversed: motor 1 right, 2 left, 3 front, 4 back
    cmd = ap.pwm_to_motor_command((1250, 1500, 2100, 900, 1700), mapping)
    rotor_right, rotor_left, rotor_front, rotor_back = 3, 2, 0, 1  # udacity's rotors (FLU)
    assert cmd[rotor_right] == pytest.approx(0.25)
    assert cmd[rotor_left] == pytest.approx(0.5)
    assert cmd[rotor_front] == 1.0 and cmd[rotor_back] == 0.0


def test_hover_pwm_holds_the_vehicle():
    """MOT_THST_HOVER's thrust through ArduPilot's curve (EXPO 1, SPIN 0..1) is the PWM that
    holds our vehicle: specific force (0, 0, -g) and no vertical speed after 1 s."""
    params = load_vehicle("x500")
    p = ap.ardupilot_parameters(params)
    assert (p["MOT_THST_EXPO"], p["MOT_SPIN_MIN"], p["MOT_SPIN_MAX"]) == (1.0, 0.0, 1.0)
    actuator = np.sqrt(p["MOT_THST_HOVER"])  # thrust_to_actuator with EXPO 1 (no battery scaling)
    pwm = p["MOT_PWM_MIN"] + actuator * (p["MOT_PWM_MAX"] - p["MOT_PWM_MIN"])
    physics = ap.JsonPhysics(params)
    physics.state = dynamics.hover_state(params)
    for frame in range(1200):
        reply = json.loads(physics.answer(ap.ServoPacket(1200, frame, (round(pwm),) * 4 + (0,) * 12)))
    np.testing.assert_allclose(reply["imu"]["accel_body"], [0.0, 0.0, -G], atol=0.02)
    assert abs(reply["velocity"][2]) < 0.02


# ---- the reply ----------------------------------------------------------------------------------
def test_reply_at_rest_on_the_ground():
    params = load_vehicle("x500")
    physics = ap.JsonPhysics(params)
    raw = physics.answer(ap.parse_servo_packet(_packet16(0)))
    text = raw.decode()
    assert text.startswith("\n{") and text.endswith("}\n") and text.count("\n") == 2
    assert " " not in text  # the strstr/sscanf parser wants no space after a colon
    reply = json.loads(text)
    assert set(reply) == {"timestamp", "imu", "position", "velocity", "quaternion"}
    assert set(reply["imu"]) == {"gyro", "accel_body"}
    assert reply["timestamp"] == pytest.approx(DT_1200, abs=1e-9)
    np.testing.assert_allclose(reply["imu"]["accel_body"], [0.0, 0.0, -G], atol=1e-9)
    np.testing.assert_allclose(reply["imu"]["gyro"], 0.0, atol=1e-12)
    np.testing.assert_allclose(reply["position"], 0.0, atol=1e-12)
    np.testing.assert_allclose(reply["velocity"], 0.0, atol=1e-12)
    # arsquad's identity attitude faces east (ENU x): heading 90 deg in NED, level
    c = np.sqrt(0.5)
    np.testing.assert_allclose(reply["quaternion"], [c, 0.0, 0.0, c], atol=1e-9)


def test_reply_in_flight_matches_the_truth():
    """A tilted, turning, moving vehicle: each field equals the state converted by hand (ENU ->
    NED: swap x/y and flip z; FLU -> FRD: flip y and z) and the specific force is R^T (a - g)."""
    params = load_vehicle("x500")
    physics = ap.JsonPhysics(params)
    q_enu_flu = frames.quat_from_euler(0.3, -0.2, 1.0)
    physics.state = dynamics.make_state(
        1, position_enu_m=(3.0, -4.0, 12.0), velocity_enu_m_s=(1.0, 2.0, -0.5), quaternion_wxyz=q_enu_flu,
        body_rates_flu_rad_s=(0.2, -0.1, 0.3), rotor_speeds_rad_s=(700.0, 720.0, 690.0, 710.0),
    )  # fmt: skip
    before = physics.state.copy()
    reply = json.loads(physics.answer(ap.ServoPacket(1200, 0, (1600, 1650, 1550, 1620) + (0,) * 12)))
    s = physics.state[0]
    assert reply["timestamp"] == pytest.approx(DT_1200, abs=1e-9)
    np.testing.assert_allclose(reply["position"], [s[1], s[0], -s[2]], atol=1e-7)
    np.testing.assert_allclose(reply["velocity"], [s[4], s[3], -s[5]], atol=1e-7)
    np.testing.assert_allclose(reply["imu"]["gyro"], [s[10], -s[11], -s[12]], atol=1e-7)
    q = np.array(reply["quaternion"])
    r_ned_frd = frames.quat_to_matrix(q)
    r_enu_flu = frames.quat_to_matrix(s[S.QUAT])
    ned_from_enu = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
    frd_from_flu = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_allclose(r_ned_frd, ned_from_enu @ r_enu_flu @ frd_from_flu.T, atol=1e-7)
    a_enu = (s[S.VEL] - before[0, S.VEL]) / DT_1200
    f_flu = r_enu_flu.T @ (a_enu - np.array([0.0, 0.0, -G]))
    np.testing.assert_allclose(reply["imu"]["accel_body"], frd_from_flu @ f_flu, atol=1e-5)


def test_free_fall_reads_no_specific_force():
    params = load_vehicle("x500")
    physics = ap.JsonPhysics(params)
    physics.state = dynamics.make_state(1, position_enu_m=(0.0, 0.0, 50.0))
    for frame in range(120):  # 0.1 s, motors off
        reply = json.loads(physics.answer(ap.ServoPacket(1200, frame, (1000,) * 16)))
    v_down = reply["velocity"][2]
    assert v_down == pytest.approx(G * 0.1, rel=1e-3)
    drag_n = 0.5 * params.air_density_kg_m3 * params.drag_coefficient * params.drag_area_flu_m2[2] * (v_down - G * DT_1200 / 2) ** 2
    # the accelerometer feels only the drag (over the last step, so at its mid-point), pushing up
    # (-z in FRD)
    np.testing.assert_allclose(reply["imu"]["accel_body"], [0.0, 0.0, -drag_n / params.mass_kg], rtol=1e-3, atol=1e-9)


# ---- lockstep -----------------------------------------------------------------------------------
def test_lockstep_repeats_and_restarts():
    params = load_vehicle("x500")
    physics = ap.JsonPhysics(params)
    times = []
    for frame in (0, 1, 2, 2, 3):
        times.append(json.loads(physics.answer(ap.ServoPacket(1200, frame, (1000,) * 16)))["timestamp"])
    np.testing.assert_allclose(times, np.array([1, 2, 3, 3, 4]) * DT_1200, atol=1e-9)
    assert physics.frames == 4 and physics.restarts == 0
    physics.state[0, S.POS] = (1.0, 2.0, 3.0)  # moved, then SITL restarts
    reply = json.loads(physics.answer(ap.ServoPacket(1200, 0, (1000,) * 16)))
    assert physics.restarts == 1
    assert reply["timestamp"] == pytest.approx(DT_1200, abs=1e-9)
    np.testing.assert_allclose(reply["position"], 0.0, atol=1e-12)


@pytest.fixture
def udp_server():
    physics = ap.JsonPhysics(load_vehicle("x500"))
    server = ap.JsonPhysicsServer(physics, port=0).open()
    stop_at = time.monotonic() + 20.0
    thread = threading.Thread(target=server.serve, args=(stop_at, None, 0.05), daemon=True)
    thread.start()
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(2.0)
    try:
        yield server, client, server.sock.getsockname()
    finally:
        client.close()
        server.stop()
        thread.join(5.0)
        server.close()


def test_scripted_client_over_udp(udp_server):
    """A client playing ArduCopter: each reply comes back to its port; a repeat is the same reply;
    a bad packet gets none; 32 channels work; frame_count 0 again is a restart."""
    server, client, address = udp_server

    def exchange(data):
        client.sendto(data, address)
        reply, peer = client.recvfrom(4096)
        assert peer == address
        return reply

    r0 = exchange(_packet16(0))
    r1 = exchange(_packet16(1))
    assert exchange(_packet16(1)) == r1  # re-sent frame: answered again, time unchanged
    client.sendto(b"\x00\x01garbage", address)  # no reply; the next good one still is
    r2 = json.loads(exchange(_packet32(2)))
    assert json.loads(r0)["timestamp"] == pytest.approx(DT_1200)
    assert json.loads(r1)["timestamp"] == pytest.approx(2 * DT_1200)
    assert r2["timestamp"] == pytest.approx(3 * DT_1200)
    restart = json.loads(exchange(_packet16(0)))
    assert restart["timestamp"] == pytest.approx(DT_1200)
    assert (server.physics.frames, server.physics.restarts, server.bad_packets) == (4, 1, 1)
    assert "magic" in server.last_error


def test_server_stops_after_the_simulated_duration():
    physics = ap.JsonPhysics(load_vehicle("x500"))
    with ap.JsonPhysicsServer(physics, port=0) as server, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
        thread = threading.Thread(target=server.serve, args=(time.monotonic() + 10.0, None, 0.05, 2.5 * DT_1200))
        thread.start()
        client.settimeout(2.0)
        for frame in range(3):  # 1, 2, 3 frames: the third passes 2.5 frames of simulated time
            client.sendto(_packet16(frame), server.sock.getsockname())
            client.recvfrom(4096)
        thread.join(5.0)
        assert not thread.is_alive() and physics.frames == 3 and physics.elapsed_s == pytest.approx(3 * DT_1200)


# ---- parameter files ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted({"x500", "udacity", "crazyflie"} | {p.stem for p in ap.PARAMS_DIR.glob("*.parm")}))
def test_shipped_parameter_files_are_what_the_vehicle_gives(name):
    """The shipped .parm (for reading) is the text generated from the vehicle file at start."""
    shipped = ap.PARAMS_DIR / f"{name}.parm"
    assert shipped.read_text() == ap.parameter_file_text(load_vehicle(name))


def test_rate_gains_reproduce_the_vehicles_own():
    """ATC_RAT_*_P/I/D times what one unit of ArduCopter's output does = the vehicle file's gains."""
    params = load_vehicle("x500")
    p = ap.ardupilot_parameters(params)
    e = np.diag(ap.rate_effectiveness_frd(params, ap.motor_map(params)))
    rc = params.rate_controller
    for axis, name in enumerate(("RLL", "PIT", "YAW")):
        assert p[f"ATC_RAT_{name}_P"] * e[axis] == pytest.approx(rc.p_per_s[axis], rel=1e-3)
        assert p[f"ATC_RAT_{name}_I"] * e[axis] == pytest.approx(rc.i_per_s2[axis], rel=1e-3)
    assert p["MOT_THST_HOVER"] == pytest.approx(params.hover_motor_command**2, abs=1e-4)


def test_cli_prints_params_and_refuses_bad_options(capsys, tmp_path):
    assert ardupilot_cli.main(["--vehicle", "x500", "--print-params"]) == 0
    assert capsys.readouterr().out == ap.parameter_file_text(load_vehicle("x500"))
    assert ardupilot_cli.main(["--mavlink", "udpout:127.0.0.1:14550"]) == 2
    assert "--mavlink and --param need --arducopter" in capsys.readouterr().err
    assert ardupilot_cli.main(["--arducopter", "/nonexistent/arducopter", "--param", "SERVO_32_ENABLE"]) == 2
    assert "expected NAME=VALUE" in capsys.readouterr().err
    assert ardupilot_cli.main(["--arducopter", "/nonexistent/arducopter"]) == 2
    assert "/nonexistent/arducopter is not an executable file" in capsys.readouterr().err
    fake = tmp_path / "arducopter"
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    assert ardupilot_cli.main(["--arducopter", str(fake)]) == 2
    assert "copter.parm must lie beside the binary" in capsys.readouterr().err
    (tmp_path / "copter.parm").write_text("FRAME_CLASS 1\n")
    assert ardupilot_cli.main(["--arducopter", str(fake), "--mavlink", "udpin:0.0.0.0:14550"]) == 2
    assert "use udpout:HOST:PORT" in capsys.readouterr().err


def test_arducopter_command_line():
    from bridge.endpoints import parse_endpoint

    cmd = ap.arducopter_command(
        "/x/arducopter", ["/x/copter.parm", "/t/x500.parm"], 3, 20.0, [parse_endpoint("udpout:10.0.0.2:14550")]
    )
    assert cmd[:5] == ["/x/arducopter", "--model", "JSON:127.0.0.1", "--speedup", "20"]
    assert cmd[cmd.index("-I") + 1] == "3"
    assert cmd[cmd.index("--defaults") + 1] == "/x/copter.parm,/t/x500.parm"
    assert cmd[cmd.index("--serial1") + 1] == "udpclient:10.0.0.2:14550"
    assert "-w" in cmd
    assert cmd[cmd.index("--home") + 1] == "-35.363262,149.165237,1.0,0.0"
    assert ap.json_port(3) == 9032 and ap.mavlink_port(3) == 5790


def test_arsquad_cli_has_the_verb(capsys):
    from arsquad import cli

    assert cli.main(["sitl", "ardupilot", "--vehicle", "udacity", "--print-params"]) == 0
    assert "FRAME_TYPE 6\n" in capsys.readouterr().out


@pytest.mark.parametrize(
    "module,forbidden",
    [
        ("bridge.sitl.ardupilot", ["bridge.autopilot", "bridge.pilot", "arsquad.envs", "arsquad.ars", "arsquad.viz"]),
        ("bridge.sitl.ardupilot_cli", ["numba", "pymavlink", "bridge.sitl.ardupilot", "arsquad.sim"]),  # a light CLI
    ],
)
def test_layers(module, forbidden):
    """sitl imports the shared top level of bridge and arsquad.sim, never autopilot or pilot."""
    code = f"import json, sys; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    loaded = set(json.loads(out.stdout))
    assert not [m for m in loaded for f in forbidden if m == f or m.startswith(f + ".")]
