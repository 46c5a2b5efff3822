"""Shared helpers for the bridge tests: free ports, vehicles in-process or as subprocesses, and a
pymavlink ground station. Every wait is bounded; every process and thread started is stopped."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported anywhere (MAVLink 2 only)

import contextlib
import math
import random
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim.vehicle import load_vehicle
from bridge.links import Endpoint, decode_datagram
from bridge.autopilot.server import Server, VehicleRunner
from bridge.autopilot.vehicle import Vehicle, VehicleConfig

ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
NAN = float("nan")


# ---- ports ------------------------------------------------------------------------------------
def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_ports(n: int = 1) -> int:
    """The first of n consecutive free ports on 127.0.0.1 (never 14540/14550)."""
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 60000)
        if all(_udp_free(base + i) for i in range(n)):
            return base
    raise RuntimeError("no free ports")


# ---- messages through the wire, without sockets -----------------------------------------------
def wire(msg, src_system: int = 255, src_component: int = 190):
    """`msg` packed as a ground station would send it and decoded as the vehicle's link does."""
    mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    (decoded,) = decode_datagram(msg.pack(mav))
    return decoded


def make_vehicle(name: str = "x500", **config) -> Vehicle:
    return Vehicle(VehicleConfig(vehicle=load_vehicle(name), **config))


def run_sim(veh: Vehicle, seconds: float, until=None) -> bool:
    """Tick a vehicle for `seconds` of simulated time (no wall clock), or until until(veh)."""
    for _ in range(int(round(seconds / veh.physics_dt_s))):
        veh.tick()
        veh.outbox.clear()
        if until is not None and until(veh):
            return True
    return until is None


def send(veh: Vehicle, msg, src_system: int = 255, src_component: int = 190) -> list:
    """Hand `msg` to the vehicle; returns (and clears) what it put in its outbox."""
    veh.outbox.clear()
    veh.handle(wire(msg, src_system, src_component), ("test", 0))
    out = [m for m, _ in veh.outbox]
    veh.outbox.clear()
    return out


def command(veh: Vehicle, cmd: int, *params: float, src=(255, 190)) -> tuple[int, list]:
    """COMMAND_LONG to an in-memory vehicle: (the one ACK's result, the other replies)."""
    p = list(params) + [0.0] * (7 - len(params))
    out = send(veh, mavlink.MAVLink_command_long_message(veh.sysid, 1, cmd, 0, *p), *src)
    acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1, f"expected exactly one COMMAND_ACK, got {acks}"
    assert acks[0].command == cmd and (acks[0].target_system, acks[0].target_component) == src
    return acks[0].result, [m for m in out if m.get_type() != "COMMAND_ACK"]


def set_mode_params(mode) -> tuple[float, float, float]:
    return (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode.main), float(mode.sub))


# ---- a pymavlink ground station ---------------------------------------------------------------
class GroundStation:
    """pymavlink mavutil on udpin:127.0.0.1:port (the vehicle's udpout sends there)."""

    def __init__(self, port: int, source_system: int = 255, source_component: int = 190) -> None:
        self.port = port
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=source_system, source_component=source_component
        )
        self.source_system = source_system
        self.source_component = source_component

    def close(self) -> None:
        self.conn.close()

    @property
    def mav(self):
        return self.conn.mav

    def wait(self, mtype, timeout: float = 5.0, cond=None):
        """The next message of type(s) `mtype` satisfying cond; AssertionError after timeout."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=min(left, 0.5))
            if m is not None and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {mtype} within {timeout} s")

    def collect(self, seconds: float, mtype=None) -> list:
        """Every message (of type mtype) arriving during `seconds`."""
        out, end = [], time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=min(left, 0.2))
            if m is not None:
                out.append(m)
        return out

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def command(self, cmd: int, *params: float, target_system: int = 1, target_component: int = 1,
                window_s: float = 0.3, timeout: float = 3.0) -> int:
        """COMMAND_LONG; asserts exactly one COMMAND_ACK for it, addressed to us; returns its result."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(target_system, target_component, cmd, 0, *p)
        return self._one_ack(cmd, window_s, timeout)

    def command_int(self, cmd: int, frame: int, params4=(0, 0, 0, 0), x: int = 0, y: int = 0, z: float = 0.0,
                    target_system: int = 1, window_s: float = 0.3) -> int:
        self.mav.command_int_send(target_system, 1, frame, cmd, 0, 0, *params4, x, y, z)
        return self._one_ack(cmd, window_s, 3.0)

    def _one_ack(self, cmd: int, window_s: float, timeout: float) -> int:
        ack = self.wait("COMMAND_ACK", timeout, lambda m: m.command == cmd)
        assert (ack.target_system, ack.target_component) == (self.source_system, self.source_component), ack
        more = [m for m in self.collect(window_s, "COMMAND_ACK") if m.command == cmd]
        assert not more, f"more than one COMMAND_ACK for command {cmd}: {more}"
        return ack.result

    def set_mode(self, mode, **kw) -> int:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, *set_mode_params(mode), **kw)

    def heartbeat_mode(self, timeout: float = 3.0):
        return self.wait("HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1)


class SetpointStream:
    """Sends a setpoint message at a fixed wall-clock rate from a thread until stopped."""

    def __init__(self, gcs: GroundStation, make_msg, rate_hz: float = 50.0) -> None:
        self.gcs, self.make_msg, self.period = gcs, make_msg, 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.gcs.mav.send(self.make_msg())
            self._stop.wait(self.period)

    def __enter__(self):
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def __exit__(self, *exc):
        self.stop()


# ---- vehicles on sockets ----------------------------------------------------------------------
class InProcessVehicle:
    """A vehicle served by a Server thread in this process, linked to one ground station."""

    def __init__(self, name: str = "x500", source_system: int = 255, **config) -> None:
        self.port = free_ports(1)
        self.vehicle = make_vehicle(name, **config)
        self.server = Server([VehicleRunner(self.vehicle, [Endpoint("udpout", "127.0.0.1", self.port)])])
        self.gcs = GroundStation(self.port, source_system=source_system)
        self.server.open()
        self.thread = self.server.run_in_thread()
        self.gcs.wait("HEARTBEAT", 5.0)

    def close(self) -> None:
        self.server.stop()
        self.thread.join(10)
        self.server.close()
        self.gcs.close()
        assert not self.thread.is_alive()


@contextlib.contextmanager
def inprocess_vehicle(name: str = "x500", **config):
    v = InProcessVehicle(name, **config)
    try:
        yield v
    finally:
        v.close()


class LineReader:
    """Reads a subprocess's stdout lines in a thread (a pipe read never blocks the test)."""

    def __init__(self, p: subprocess.Popen) -> None:
        import queue

        self.lines: list[str] = []
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, args=(p.stdout,), daemon=True)
        self._thread.start()

    def _run(self, stream) -> None:
        for line in iter(stream.readline, ""):
            self._queue.put(line)
        self._queue.put(None)

    def next_line(self, timeout: float) -> str | None:
        """The next line, "" on timeout, None at end of output."""
        import queue

        try:
            line = self._queue.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return ""
        if line is not None:
            self.lines.append(line)
        return line

    def rest(self, timeout: float = 10.0) -> str:
        """Everything up to the end of the output (the process has ended)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and self.next_line(end - time.monotonic()) is not None:
            pass
        return "".join(self.lines)


def stop_process(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


def run_mavproxy(port: int, basedir: Path, modules: str, *commands: str, timeout_s: float = 30.0) -> str:
    """MAVProxy as a ground station listening on udp 127.0.0.1:port (state and saved parameters in
    basedir), with `--default-modules=modules` and `--cmd` commands, until it says it saved the
    parameters or timeout_s; stopped by its pid. Returns what it printed."""
    env = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1", "HOME": str(basedir)}
    cmd = [sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--non-interactive",
           f"--state-basedir={basedir}", f"--default-modules={modules}"]  # fmt: skip
    if commands:
        cmd += ["--cmd", "; ".join(commands)]
    mp = subprocess.Popen(cmd, cwd=basedir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    reader = LineReader(mp)
    try:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            line = reader.next_line(end - time.monotonic())
            if line is None or ("Saved" in line and "parameters" in line):
                break
    finally:
        stop_process(mp)
        mp.stdout.close()
    return "".join(reader.lines)


@contextlib.contextmanager
def subprocess_vehicle(*args: str, ready_timeout: float = 30.0, count: int = 1):
    """`python -m bridge.autopilot.cli ARGS` as a subprocess; yields the Popen once `count` vehicles
    said they are ready (.ready_lines). Stopped with SIGTERM (then killed) on exit; all its
    output is then in .output."""
    p = subprocess.Popen(
        [PYTHON, "-m", "bridge.autopilot.cli", *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, env={**os.environ, "MAVLINK20": "1"},
    )  # fmt: skip
    reader = LineReader(p)
    p.ready_lines, p.output = [], ""
    try:
        end = time.monotonic() + ready_timeout
        while len(p.ready_lines) < count:
            line = reader.next_line(end - time.monotonic())
            if line is None or time.monotonic() > end:
                raise AssertionError(f"vehicle did not start: {''.join(reader.lines)}")
            if "arsquad sim: sysid" in line:
                p.ready_lines.append(line)
        yield p
    finally:
        stop_process(p)
        p.output = reader.rest()
        p.stdout.close()


def angle_diff(a: float, b: float) -> float:
    return (a - b + math.pi) % (2 * math.pi) - math.pi


@pytest.fixture
def rng():
    return np.random.default_rng(0)
