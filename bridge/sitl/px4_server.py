"""arsquad's physics as PX4's simulator: the lockstep session (`Px4Sim`, no sockets) and the TCP
shell PX4's simulator_mavlink connects to (`Px4SimServer`).

One step of 4 ms (PX4's 250 Hz IMU):
  1. the simulator sends the sensors of the state at time t: HIL_SENSOR id 0 (its time_usec sets
     PX4's clock), every 5th step with fresh mag and baro (50 Hz); then, built while PX4 works,
     every 25th step a HIL_GPS (10 Hz) and HIL_STATE_QUATERNION at the interval PX4 asked for
     with SET_MESSAGE_INTERVAL;
  2. PX4 runs its modules for time t and answers one HIL_ACTUATOR_CONTROLS stamped t (lockstep:
     its clock does not move until the next HIL_SENSOR); the simulator waits for it, up to a
     timeout (counted), except before PX4's first answer, while it boots, when steps go at
     real time;
  3. the motor outputs, through PX4's motor order to the vehicle's rotors (`MotorMap`), are held
     over [t, t + 4 ms] in `arsquad.sim.dynamics.step` (`motors` level).
`--speed N` paces steps at N times real time; 0 runs as fast as the lockstep exchange allows.
"""

from __future__ import annotations

import math
import select
import socket
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import S
from arsquad.sim.vehicle import VehicleParams
from bridge import geo
from bridge.messages import truth_ned_frd
from bridge.sitl import px4_messages as pm
from bridge.sitl.px4_airframe import IMU_PERIOD_US as STEP_US  # PX4's IMU period in SITL
from bridge.sitl.px4_airframe import MotorMap
from bridge.sitl.px4_sensors import SensorNoise, gps_fix, imu_baro

SIMULATOR_PORT = 4560  # PX4 instance N connects to 4560 + N
MAG_BARO_EVERY = 5  # steps: 50 Hz
GPS_EVERY = 25  # steps: 10 Hz
SIM_SYSID = 1
SIM_COMPID = 1  # PX4's simulator_mavlink ignores the sender's ids


@dataclass(frozen=True)
class Px4SimConfig:
    """What the simulator needs besides the vehicle and its motor map."""

    origin: geo.Origin = geo.Origin(47.397742, 8.545594, 488.0)  # PX4's default SITL home
    heading_deg: float = 0.0  # initial heading, clockwise from north
    noise: SensorNoise = field(default_factory=SensorNoise)
    seed: int = 0
    utc_start_us: int = 1_767_225_600_000_000  # GPS time at sim time 0: 2026-01-01 00:00 UTC


class Px4Sim:
    """The simulated vehicle PX4 flies: state, sim time, sensor RNG and the lockstep bookkeeping.

    Pure of I/O: `sensor_message()` and then `extra_messages()` give the messages of the current
    step (`outgoing()` both), `receive(msg)` takes what
    PX4 sent (and returns replies), `advance()` integrates one step with the latest motors."""

    def __init__(self, params: VehicleParams, motor_map: MotorMap, config: Px4SimConfig | None = None) -> None:
        self.params = params
        self.motor_map = motor_map
        self.config = config or Px4SimConfig()
        self.rng = np.random.default_rng(self.config.seed)
        q_ned_frd = frames.quat_from_euler(0.0, 0.0, math.radians(self.config.heading_deg))
        self.state = dynamics.make_state(1, quaternion_wxyz=frames.quat_ned_frd_to_enu_flu(q_ned_frd))
        self.accel_enu_m_s2 = np.zeros(3)
        self.t_us = STEP_US  # PX4's clock starts at the first HIL_SENSOR's time
        self.steps = 0
        self.motor_commands = np.zeros(4)  # vehicle rotor order
        self.armed = False
        self.controls_time_us = -1  # time_usec of the latest HIL_ACTUATOR_CONTROLS
        self.controls_received = 0
        self.hil_state_interval_us: float | None = None  # set by PX4's SET_MESSAGE_INTERVAL
        self._next_hil_state_us = 0
        self._truth = None

    # -- the current step
    def truth(self):
        return truth_ned_frd(self.t_us, self.state[0], self.accel_enu_m_s2, self.params.gravity_m_s2, self.params.max_rotor_speed_rad_s)

    def sensor_message(self):
        """The HIL_SENSOR of the current time: it sets PX4's clock and starts its step."""
        self._truth = t = self.truth()
        fresh = self.steps % MAG_BARO_EVERY == 0
        return pm.hil_sensor(imu_baro(t, self.config.origin, self.config.noise, self.rng), mag=fresh, baro=fresh)

    def extra_messages(self) -> list:
        """HIL_GPS and HIL_STATE_QUATERNION of the current time, when due; built after the
        HIL_SENSOR has gone, while PX4 works (PX4 stamps them with its clock, already at t)."""
        t = self._truth if self._truth is not None and self._truth.time_us == self.t_us else self.truth()
        out = []
        if self.steps % GPS_EVERY == 0:
            fix = gps_fix(t, self.config.origin, self.config.noise, self.rng)
            out.append(pm.hil_gps(fix, self.config.utc_start_us + self.t_us))
        if self.hil_state_interval_us is not None and self.t_us >= self._next_hil_state_us:
            out.append(pm.hil_state_quaternion(t, self.config.origin))
            self._next_hil_state_us = self.t_us + self.hil_state_interval_us
        return out

    def outgoing(self) -> list:
        """Every message of the current step, in the order they are sent."""
        return [self.sensor_message(), *self.extra_messages()]

    def receive(self, msg) -> list:
        """Take one message from PX4; returns the replies to send."""
        kind = msg.get_type()
        if kind == "HIL_ACTUATOR_CONTROLS":
            self.controls_time_us, controls, self.armed = pm.actuator_controls(msg)
            self.motor_commands = self.motor_map.motor_commands(controls)
            self.controls_received += 1
            return []
        request = pm.message_interval_request(msg)
        if request is None:
            return []
        message_id, interval_us = request
        if message_id != mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            return [pm.command_ack(msg.command, mavlink.MAV_RESULT_UNSUPPORTED, msg.get_srcSystem(), msg.get_srcComponent())]
        self.hil_state_interval_us = interval_us if interval_us > 0 else None
        self._next_hil_state_us = self.t_us
        return [pm.command_ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, msg.get_srcSystem(), msg.get_srcComponent())]

    def answered(self) -> bool:
        """Has PX4 answered the current step (a HIL_ACTUATOR_CONTROLS stamped now or later)?"""
        return self.controls_time_us >= self.t_us

    def advance(self) -> None:
        """Integrate one step with the latest motor commands held."""
        v_before = self.state[0, S.VEL].copy()
        dt = STEP_US * 1e-6
        self.state = dynamics.step(self.state, self.motor_commands[None, :], self.params, "motors", dt, 1)
        self.accel_enu_m_s2 = (self.state[0, S.VEL] - v_before) / dt
        self.t_us += STEP_US
        self.steps += 1

    @property
    def sim_time_s(self) -> float:
        return self.steps * STEP_US * 1e-6

    @property
    def position_enu_m(self) -> np.ndarray:
        return self.state[0, S.POS].copy()


@dataclass
class RunStats:
    steps: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    lockstep_timeouts: int = 0
    px4_wait_s: float = 0.0  # wall time spent waiting for PX4's answers
    bad_frames: int = 0
    ended_by: str = ""
    final_position_enu_m: tuple = (math.nan, math.nan, math.nan)

    def summary(self) -> str:
        ratio = self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("nan")
        return (
            f"{self.steps} steps, {self.sim_time_s:.2f} s simulated in {self.wall_time_s:.2f} s wall ({ratio:.1f}x), "
            f"{self.lockstep_timeouts} lockstep timeouts, {self.px4_wait_s:.2f} s waiting for PX4, "
            f"{self.bad_frames} bad frames; final position ENU ({', '.join(f'{v:.2f}' for v in self.final_position_enu_m)}) m; "
            f"ended: {self.ended_by}"
        )


class Px4SimServer:
    """The TCP server PX4's simulator_mavlink connects to; runs a `Px4Sim` in lockstep with it.

    The constructor opens nothing; `listen()` binds, `accept()` waits for PX4, `run()` steps."""

    def __init__(
        self,
        sim: Px4Sim,
        port: int = SIMULATOR_PORT,
        host: str = "127.0.0.1",
        speed: float = 1.0,
        lockstep_timeout_s: float = 0.5,
        on_step=None,
    ) -> None:
        if not (speed == 0 or 0.01 <= speed <= 1000):
            raise ValueError(f"speed must be 0 (as fast as possible) or in [0.01, 1000], got {speed}")
        self.sim = sim
        self.host = host
        self.port = port
        self.speed = speed
        self.lockstep_timeout_s = lockstep_timeout_s
        self.on_step = on_step  # called with the sim after each step
        self.stats = RunStats()
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._packer = mavlink.MAVLink(None, srcSystem=SIM_SYSID, srcComponent=SIM_COMPID)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.peer = None

    # -- lifecycle
    def listen(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((self.host, self.port))
        s.listen(1)
        self._listener = s

    def accept(self, timeout_s: float) -> bool:
        """Wait up to timeout_s for PX4 to connect; True once it has."""
        assert self._listener is not None, "listen() first"
        ready, _, _ = select.select([self._listener], [], [], max(timeout_s, 0.0))
        if not ready:
            return False
        conn, self.peer = self._listener.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._conn = conn
        return True

    def close(self) -> None:
        for s in (self._conn, self._listener):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self._conn = self._listener = None

    # -- the lockstep loop
    def _send(self, msgs: list) -> None:
        buf = bytearray()
        for m in msgs:
            buf += m.pack(self._packer)
            self._packer.seq = (self._packer.seq + 1) % 256
        self._conn.sendall(buf)

    def _read(self, timeout_s: float) -> bool:
        """Read what PX4 sent within timeout_s (0: only what is there); False when PX4 hung up."""
        ready, _, _ = select.select([self._conn], [], [], timeout_s)
        if not ready:
            return True
        try:
            data = self._conn.recv(65536)
        except (ConnectionResetError, OSError):
            return False
        if not data:
            return False
        replies = []
        for m in self._parser.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                self.stats.bad_frames += 1
                continue
            replies += self.sim.receive(m)
        if replies:
            self._send(replies)
        return True

    def run(self, duration_s: float | None = None, should_stop=lambda: False) -> RunStats:
        """Step until `duration_s` of sim time, `should_stop()` or PX4 disconnects."""
        assert self._conn is not None, "accept() first"
        sim, stats = self.sim, self.stats
        wall0 = time.monotonic()
        try:
            pace_t0_s, pace_wall0 = sim.sim_time_s, wall0
            lockstep = False
            while True:
                if should_stop():
                    stats.ended_by = "stopped"
                    break
                if duration_s is not None and sim.sim_time_s >= duration_s:
                    stats.ended_by = "duration"
                    break
                if not lockstep and sim.controls_received > 0:
                    lockstep = True  # PX4 answers from now on: wait for it each step
                    pace_t0_s, pace_wall0 = sim.sim_time_s, time.monotonic()
                speed = self.speed if lockstep or self.speed > 0 else 1.0  # PX4 boots at real time
                if speed > 0:
                    ahead = pace_wall0 + (sim.sim_time_s - pace_t0_s) / speed - time.monotonic()
                    if ahead > 0:
                        time.sleep(ahead)
                sensor = sim.sensor_message()
                waited = time.monotonic()  # sendall may already hand the CPU to PX4
                try:
                    self._send([sensor])
                    extras = sim.extra_messages()
                    if extras:
                        self._send(extras)
                except OSError:
                    stats.ended_by = "PX4 disconnected"
                    break
                alive = True
                if lockstep:
                    deadline = time.monotonic() + self.lockstep_timeout_s
                    while alive and not sim.answered():
                        left = deadline - time.monotonic()
                        if left <= 0:
                            stats.lockstep_timeouts += 1
                            break
                        alive = self._read(left)
                    stats.px4_wait_s += time.monotonic() - waited
                else:
                    alive = self._read(0.0)
                if not alive:
                    stats.ended_by = "PX4 disconnected"
                    break
                sim.advance()
                if self.on_step is not None:
                    self.on_step(sim)
        finally:
            stats.steps = sim.steps
            stats.sim_time_s = sim.sim_time_s
            stats.wall_time_s = time.monotonic() - wall0
            stats.final_position_enu_m = tuple(float(v) for v in sim.position_enu_m)
        return stats
