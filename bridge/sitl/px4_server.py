"""arsquad's physics as PX4's simulator: the lockstep session (`Px4Sim`, no sockets) and the TCP
shell PX4's simulator_mavlink connects to (`Px4SimServer`).

One step of 4 ms (PX4's 250 Hz IMU):
  1. the simulator sends the sensors of the state at time t, in one TCP segment: HIL_SENSOR id 0
     (its time_usec sets PX4's clock), every 5th step with fresh mag and baro (50 Hz); then every
     25th step a HIL_GPS (10 Hz) and HIL_STATE_QUATERNION at the interval PX4 asked for with
     SET_MESSAGE_INTERVAL;
  2. PX4 runs its modules for time t and answers one HIL_ACTUATOR_CONTROLS stamped t (lockstep:
     its clock does not move until the next HIL_SENSOR); the simulator waits for it, up to a
     timeout (counted), except before PX4's first answer, while it boots, when steps go at
     real time;
  3. the motor outputs, through PX4's motor order to the vehicle's rotors (`MotorMap`), are held
     over [t, t + 4 ms] in `arsquad.sim.dynamics.step` (`motors` level).
`--speed N` paces steps at N times real time; 0 runs as fast as the lockstep exchange allows.

The per-step path is kept cheap (bridge/sitl/README.md, "Lockstep speed"): the state in floats
(`StepTruth`), the noise drawn in blocks, the frames packed and PX4's answer decoded by
`mavlink_wire` (pymavlink's bytes), one blocking recv() per read with the lockstep timeout in
the kernel (SO_RCVTIMEO), one send per step.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import S
from arsquad.sim.vehicle import VehicleParams
from bridge import geo
from bridge.messages import truth_ned_frd
from bridge.sitl import mavlink_wire
from bridge.sitl import px4_messages as pm
from bridge.sitl.px4_airframe import IMU_PERIOD_US as STEP_US  # PX4's IMU period in SITL
from bridge.sitl.px4_airframe import MotorMap
from bridge.sitl.px4_sensors import NormalStream, SensorNoise, gps_fix, imu_baro_values
from bridge.sitl.step_truth import StepTruth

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

    Pure of I/O: `sensor_values()` and then `extra_values()` give the messages of the current
    step as (message class, field values) in the order they are sent (`sensor_message()`,
    `extra_messages()` and `outgoing()` the same as pymavlink messages), `receive(msg)` takes
    what PX4 sent (and returns replies), `advance()` integrates one step with the latest motors.
    The per-step path works in Python floats (`StepTruth`, the noise drawn in blocks from the
    seeded generator by `NormalStream`): the same values as `truth()` and one draw per call."""

    def __init__(self, params: VehicleParams, motor_map: MotorMap, config: Px4SimConfig | None = None) -> None:
        self.params = params
        self.motor_map = motor_map
        self.config = config or Px4SimConfig()
        self.rng = np.random.default_rng(self.config.seed)
        self.draws = NormalStream(self.rng)  # every sensor draw, in order
        q_ned_frd = frames.quat_from_euler(0.0, 0.0, math.radians(self.config.heading_deg))
        self._stepper = dynamics.InPlaceStepper(
            dynamics.make_state(1, quaternion_wxyz=frames.quat_ned_frd_to_enu_flu(q_ned_frd)), params, "motors"
        )  # fmt: skip
        self.state = self._stepper.state  # advanced in place by each step
        self.accel_enu_m_s2 = (0.0, 0.0, 0.0)  # over the last step, ENU m/s^2
        self.t_us = STEP_US  # PX4's clock starts at the first HIL_SENSOR's time
        self.steps = 0
        self.motor_commands = self._stepper.command[0]  # vehicle rotor order, held over a step
        self.armed = False
        self.controls_time_us = -1  # time_usec of the latest HIL_ACTUATOR_CONTROLS
        self.controls_received = 0
        self.hil_state_interval_us: float | None = None  # set by PX4's SET_MESSAGE_INTERVAL
        self._next_hil_state_us = 0
        self._step_truth: StepTruth | None = None

    # -- the current step
    def truth(self):
        """The current state through `bridge.messages.truth_ned_frd` (the reference conversion)."""
        return truth_ned_frd(self.t_us, self.state[0], self.accel_enu_m_s2, self.params.gravity_m_s2, self.params.max_rotor_speed_rad_s)

    def step_truth(self) -> StepTruth:
        """The current state as `StepTruth` (the values of `truth()`, in floats), once per step."""
        t = self._step_truth
        if t is None or t.time_us != self.t_us:
            t = self._step_truth = StepTruth(self.t_us, self.state[0], self.accel_enu_m_s2, self.params.gravity_m_s2)
        return t

    def sensor_values(self) -> tuple:
        """HIL_SENSOR's fields for the current time: it sets PX4's clock and starts its step."""
        fresh = self.steps % MAG_BARO_EVERY == 0
        self._step_truth = None  # the state as it is now, even if someone replaced it
        readings = imu_baro_values(self.step_truth(), self.config.origin, self.config.noise, self.draws.take(10))
        return pm.hil_sensor_values(readings, mag=fresh, baro=fresh)

    def sensor_message(self) -> mavlink.MAVLink_hil_sensor_message:
        return mavlink.MAVLink_hil_sensor_message(*self.sensor_values())

    def extra_values(self) -> list[tuple]:
        """(message class, fields) of HIL_GPS and HIL_STATE_QUATERNION at the current time, when
        due; after `sensor_values()` (the GPS noise follows the IMU's in the draws)."""
        t = self.step_truth()
        out = []
        if self.steps % GPS_EVERY == 0:
            fix = gps_fix(t, self.config.origin, self.config.noise, self.draws)
            out.append((mavlink.MAVLink_hil_gps_message, pm.hil_gps_values(fix, self.config.utc_start_us + self.t_us)))
        if self.hil_state_interval_us is not None and self.t_us >= self._next_hil_state_us:
            out.append((mavlink.MAVLink_hil_state_quaternion_message, pm.hil_state_quaternion_values(t, self.config.origin)))
            self._next_hil_state_us = self.t_us + self.hil_state_interval_us
        return out

    def extra_messages(self) -> list:
        return [cls(*values) for cls, values in self.extra_values()]

    def outgoing(self) -> list:
        """Every message of the current step, in the order they are sent."""
        return [self.sensor_message(), *self.extra_messages()]

    def receive(self, msg) -> list:
        """Take one message from PX4; returns the replies to send."""
        kind = msg.get_type()
        if kind == "HIL_ACTUATOR_CONTROLS":
            self.receive_controls(*pm.actuator_controls(msg))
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

    def receive_controls(self, time_us: int, controls, armed: bool) -> None:
        """PX4's HIL_ACTUATOR_CONTROLS (time_usec, controls[16], armed): the motors from now on."""
        self.controls_time_us = time_us
        self.armed = armed
        self.motor_commands[:] = self.motor_map.motor_commands(controls)
        self.controls_received += 1

    def answered(self) -> bool:
        """Has PX4 answered the current step (a HIL_ACTUATOR_CONTROLS stamped now or later)?"""
        return self.controls_time_us >= self.t_us

    def advance(self) -> None:
        """Integrate one step with the latest motor commands held."""
        v0 = self.state[0, S.VEL].tolist()
        dt = STEP_US * 1e-6
        self._stepper.advance(dt)  # dynamics.step's kernel, in place
        v1 = self.state[0, S.VEL].tolist()
        self.accel_enu_m_s2 = ((v1[0] - v0[0]) / dt, (v1[1] - v0[1]) / dt, (v1[2] - v0[2]) / dt)  # m/s^2, floats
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
        self._packer = mavlink.MAVLink(None, srcSystem=SIM_SYSID, srcComponent=SIM_COMPID)  # replies (rare)
        self._packers: dict = {}  # message class -> mavlink_wire.Packer (every step's messages)
        self._seq = 0  # MAVLink sequence number of the next frame sent, over both
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._deframer = mavlink_wire.Deframer(mavlink.MAVLink_hil_actuator_controls_message)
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
        # blocking reads, bounded by the kernel (SO_RCVTIMEO): one recv() a read, no select()
        conn.setblocking(True)
        seconds = max(self.lockstep_timeout_s, 1e-3)
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", int(seconds), int(seconds % 1 * 1e6)))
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
    def _frame(self, cls, values) -> bytes:
        """One MAVLink 2 frame of a per-step message (mavlink_wire: pymavlink's bytes)."""
        packer = self._packers.get(cls)
        if packer is None:
            packer = self._packers[cls] = mavlink_wire.Packer(cls, SIM_SYSID, SIM_COMPID)
        seq = self._seq
        self._seq = (seq + 1) & 0xFF
        return packer.pack(seq, values)

    def reply_frames(self, msgs: list) -> bytes:
        """pymavlink messages (the replies to PX4's commands) framed in the same sequence."""
        buf = bytearray()
        for m in msgs:
            self._packer.seq = self._seq
            buf += m.pack(self._packer)
            self._seq = (self._seq + 1) & 0xFF
        return bytes(buf)

    def _send(self, msgs: list) -> None:
        self._conn.sendall(self.reply_frames(msgs))

    def _read(self, wait: bool, within_s: float | None = None) -> bool | None:
        """Take what PX4 sent: wait for it (up to the socket's lockstep timeout, or `within_s`)
        or only what is there; False when PX4 hung up, None when nothing came."""
        try:
            if within_s is not None:  # rare: the rest of a step's timeout, after another message
                if not select.select([self._conn], [], [], max(within_s, 0.0))[0]:
                    return None
                wait = False
            data = self._conn.recv(65536) if wait else self._conn.recv(65536, socket.MSG_DONTWAIT)
        except (BlockingIOError, TimeoutError):  # nothing within the timeout (SO_RCVTIMEO), or now
            return None
        except (ConnectionResetError, OSError):
            return False
        if not data:
            return False
        replies = self.take(data)
        if replies:
            self._send(replies)
        return True

    def step_frames(self) -> bytes:
        """The frames of the current step, in the order they go: HIL_SENSOR, then HIL_GPS and
        HIL_STATE_QUATERNION when due (no socket: the per-step work of `run`, for a benchmark too)."""
        frame, sim = self._frame, self.sim
        out = frame(mavlink.MAVLink_hil_sensor_message, sim.sensor_values())
        for cls, values in sim.extra_values():
            out += frame(cls, values)
        return out

    def take(self, data: bytes) -> list:
        """Hand what PX4 sent to the sim (no socket); returns the replies to send."""
        replies = []
        for item in self._deframer.feed(data):
            if type(item) is tuple:  # a HIL_ACTUATOR_CONTROLS, decoded: the one message of every step
                self.sim.receive_controls(*pm.actuator_controls_values(item))
                continue
            for m in self._parser.parse_buffer(item) or []:
                if m.get_type() == "BAD_DATA":
                    self.stats.bad_frames += 1
                    continue
                replies += self.sim.receive(m)
        return replies

    def run(self, duration_s: float | None = None, should_stop=lambda: False) -> RunStats:
        """Step until `duration_s` of sim time, `should_stop()` or PX4 disconnects."""
        assert self._conn is not None, "accept() first"
        sim, stats = self.sim, self.stats
        step_frames, sendall = self.step_frames, self._conn.sendall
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
                out = step_frames()
                waited = time.monotonic()  # sendall may already hand the CPU to PX4
                try:
                    sendall(out)  # the step's messages in one segment, HIL_SENSOR first
                except OSError:
                    stats.ended_by = "PX4 disconnected"
                    break
                alive = True
                if lockstep:
                    deadline = waited + self.lockstep_timeout_s
                    within = None  # the first read blocks in recv() (SO_RCVTIMEO: the whole timeout)
                    while not sim.answered():
                        got = self._read(wait=True, within_s=within)
                        if got is False:
                            alive = False
                            break
                        within = deadline - time.monotonic()
                        if got is None or within <= 0:  # nothing came in time
                            if not sim.answered():
                                stats.lockstep_timeouts += 1
                            break
                    stats.px4_wait_s += time.monotonic() - waited
                else:
                    alive = self._read(wait=False) is not False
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
