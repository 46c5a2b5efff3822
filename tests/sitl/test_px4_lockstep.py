"""The lockstep exchange over a real TCP socket, with a scripted client playing PX4's simulator_mavlink."""

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim.vehicle import load_vehicle
from bridge.sitl.px4_airframe import vehicle_motor_map
from bridge.sitl.px4_sensors import SensorNoise
from bridge.sitl.px4_server import GPS_EVERY, STEP_US, Px4Sim, Px4SimConfig, Px4SimServer

X500 = load_vehicle("x500")
HOLD_BACK_STEP = 50  # the client answers this step late: the server must wait
SKIP_STEP = 100  # the client never answers this one: the server times out once and goes on
STEPS = 160


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakePx4:
    """simulator_mavlink's side: connect, HEARTBEAT + SET_MESSAGE_INTERVAL, then one
    HIL_ACTUATOR_CONTROLS per HIL_SENSOR, stamped with its time."""

    def __init__(self, port: int, motor: float) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.motor = motor
        self.received = []  # (wall time, message)
        self.pending = []

    def send(self, msg) -> None:
        self.sock.sendall(msg.pack(self.mav))

    def next_message(self, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while not self.pending:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                return None
            assert data, "the simulator hung up"
            self.pending += self.parser.parse_buffer(data) or []
        m = self.pending.pop(0)
        self.received.append((time.monotonic(), m))
        return m

    def next_sensor(self, timeout_s: float):
        while True:
            m = self.next_message(timeout_s)
            if m is None or m.get_type() == "HIL_SENSOR":
                return m

    def answer(self, t_us: int) -> None:
        self.send(mavlink.MAVLink_hil_actuator_controls_message(t_us, [self.motor] * 4 + [0.0] * 12, 129, 1))


def test_lockstep_exchange_with_a_scripted_px4():
    port = _free_port()
    sim = Px4Sim(X500, vehicle_motor_map(X500), Px4SimConfig(noise=SensorNoise().scaled(0.0)))
    server = Px4SimServer(sim, port=port, speed=0, lockstep_timeout_s=0.3)
    server.listen()
    result = {}

    def serve():
        assert server.accept(5.0)
        result["stats"] = server.run(duration_s=10.0)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    px4 = FakePx4(port, motor=1.1 * X500.hover_motor_command)
    try:
        px4.send(mavlink.MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3))
        px4.send(mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, 5000, 0, 0, 0, 0, 0))
        times = []
        for step in range(STEPS):
            sensor = px4.next_sensor(2.0)
            assert sensor is not None, f"no HIL_SENSOR for step {step}"
            times.append(sensor.time_usec)
            if step == HOLD_BACK_STEP:
                # lockstep: nothing new comes while PX4 has not answered
                assert px4.next_sensor(0.15) is None
            if step != SKIP_STEP:
                px4.answer(sensor.time_usec)
            else:  # another message while the server waits: its deadline still holds (0.3 s, not 0.2 + 0.3)
                time.sleep(0.2)
                px4.send(mavlink.MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3))
    finally:
        px4.sock.close()
        thread.join(5.0)
        server.close()
    stats = result["stats"]
    assert times == [STEP_US * (k + 1) for k in range(STEPS)]  # one 4 ms step per exchange, PX4's clock
    assert stats.lockstep_timeouts == 1 and stats.ended_by == "PX4 disconnected"
    kinds = [m.get_type() for _, m in px4.received]
    ack = next(m for _, m in px4.received if m.get_type() == "COMMAND_ACK")
    assert (ack.command, ack.result) == (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED)
    assert kinds.count("HIL_GPS") == len(range(0, STEPS, GPS_EVERY))
    assert kinds.count("HIL_STATE_QUATERNION") >= STEPS // 2 - 2  # every 5 ms asked: every other 4 ms step
    hsq = [m for _, m in px4.received if m.get_type() == "HIL_STATE_QUATERNION"]
    assert hsq[-1].alt > hsq[0].alt  # 1.21x hover thrust: it climbs
    # the step after the skipped one came only after the lockstep timeout
    arrival = {m.time_usec: t for t, m in px4.received if m.get_type() == "HIL_SENSOR"}
    assert arrival[STEP_US * (SKIP_STEP + 2)] - arrival[STEP_US * (SKIP_STEP + 1)] == pytest.approx(0.3, abs=0.1)
    assert sim.armed and sim.position_enu_m[2] > 0.0


def test_the_verb_serves_a_px4_that_connects_and_paces_at_speed():
    import re
    import subprocess
    import sys

    from tests.real_autopilots import free_px4_instance

    instance = free_px4_instance()
    cmd = [sys.executable, "-m", "arsquad.cli", "sitl", "px4", "--vehicle", "x500", "--instance", str(instance),
           "--speed", "2", "--duration", "1", "--connect-timeout", "60"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        waiting = proc.stdout.readline()
        assert f"waiting for PX4 on tcp 127.0.0.1:{4560 + instance}" in waiting, waiting
        px4 = FakePx4(4560 + instance, motor=0.0)
        steps = 0
        try:
            while (sensor := px4.next_sensor(5.0)) is not None:
                px4.answer(sensor.time_usec)
                steps += 1
        except AssertionError:  # the verb hung up after --duration
            pass
        finally:
            px4.sock.close()
        out = proc.communicate(timeout=30)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "PX4 connected from 127.0.0.1" in out
    summary = re.search(r"(\d+) steps, ([\d.]+) s simulated in ([\d.]+) s wall .* ended: duration", out)
    assert summary, out
    assert int(summary[1]) == 250 and steps == 250  # 1 s of 4 ms steps, every one answered
    assert 0.4 <= float(summary[3]) <= 1.5  # --speed 2: 1 s simulated in about 0.5 s
