"""A stand-in for PX4 v1.14 SITL's MAVLink side, written from PX4's specified behaviour
(REFERENCE.md section 5), since no PX4 binary can be installed here.

What it holds to, as PX4 does:
  - HEARTBEAT at 1 Hz from system 1, component 1 (AUTOPILOT1): QUADROTOR, MAV_AUTOPILOT_PX4,
    base_mode with CUSTOM_MODE_ENABLED (and SAFETY_ARMED when armed), custom_mode = main << 16 |
    sub << 24, system_status STANDBY / ACTIVE;
  - AUTOPILOT_VERSION with PX4's vendor and a git hash as flight_custom_version, on REQUEST_MESSAGE;
  - exactly one COMMAND_ACK per COMMAND_LONG, addressed to the sender; unknown: UNSUPPORTED;
  - no answer to PARAM_REQUEST_READ of a name it does not have (SIM_LOCKSTEP);
  - SET_ACTUATOR_CONTROL_TARGET is dropped (removed in v1.14);
  - OFFBOARD is refused (TEMPORARILY_REJECTED) unless setpoints arrive at >= 2 Hz already;
    losing the stream for COM_OF_LOSS_T (1 s) switches to Hold (COM_OBL_RC_ACT 5 analogue);
  - streams LOCAL_POSITION_NED / ATTITUDE_QUATERNION / EXTENDED_SYS_STATE / SYS_STATUS /
    ATTITUDE_TARGET at requested rates, SYS_STATUS with the armable bit (MAV_SYS_STATUS_PREARM_CHECK)
    in its health, ATTITUDE_TARGET with the thrust it is flying.
Its physics are arsquad's x500 (PX4 SITL would run Gazebo's), its Hold and takeoff a simple
position loop: what is under test is the pilot's conformance to PX4's rules, not the physics.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import threading
import time

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import S
from arsquad.sim.vehicle import load_vehicle

PX4_VENDOR_ID = 0x26AC
MAIN_AUTO, MAIN_OFFBOARD = 4, 6
SUB_TAKEOFF, SUB_LOITER, SUB_LAND = 2, 3, 6


class Px4Side(threading.Thread):
    def __init__(self, port: int, sends_version: bool = True) -> None:
        """sends_version False: REQUEST_MESSAGE for AUTOPILOT_VERSION is ACKed but never answered
        (an autopilot, or a link, that never delivers it)."""
        super().__init__(daemon=True)
        self.port = port
        self.sends_version = sends_version
        self.stop_event = threading.Event()
        self.params = load_vehicle("x500")
        self.state = dynamics.make_state(1)
        self.armed = False
        self.mode = (MAIN_AUTO, SUB_LOITER)
        self.log: list[tuple[str, object]] = []  # (event, detail) for the test to check
        self.acks: list[tuple[int, int, int, int]] = []  # (command, result, target sys, target comp)
        self.setpoint_times: list[float] = []
        self.rates_hz = {"LOCAL_POSITION_NED": 0.0, "ATTITUDE_QUATERNION": 0.0, "EXTENDED_SYS_STATE": 1.0, "SYS_STATUS": 5.0,
                         "ATTITUDE_TARGET": 0.0}
        self.flown_thrust = 0.0  # the collective of the latest physics step
        self.takeoff_alt_m = 2.5
        self.last_ctbr = None
        self.t_s = 0.0

    # -- helpers
    def _custom_mode(self) -> int:
        main, sub = self.mode
        return (main << 16) | (sub << 24)

    def _ack(self, msg, result: int) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self.acks.append((msg.command, result, *src))
        self.conn.mav.command_ack_send(msg.command, result, 0, 0, src[0], src[1])

    def _hold_command(self, target_enu: np.ndarray) -> np.ndarray:
        """A plain PD position hold (cascaded to body rates) for Hold, takeoff and land."""
        s = self.state[0]
        e = target_enu - s[S.POS]
        v = s[S.VEL]
        acc = 1.5 * e - 2.0 * v + np.array([0, 0, self.params.gravity_m_s2])
        acc[:2] = np.clip(acc[:2], -3, 3)
        thrust = np.linalg.norm(acc) * self.params.mass_kg / (4 * self.params.max_rotor_thrust_n)
        z_des = acc / np.linalg.norm(acc)
        z_body = frames.quat_rotate(s[S.QUAT], np.array([0.0, 0.0, 1.0]))
        err_world = np.cross(z_body, z_des)
        err_body = frames.quat_rotate(frames.quat_conjugate(s[S.QUAT]), err_world)
        rates = 6.0 * err_body
        rates[2] = -1.0 * s[S.RATES][2]
        return np.array([min(thrust, 1.0), *rates])

    # -- loop
    def run(self) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=1,
                                               source_component=1, dialect="common")  # fmt: skip
        dt = 0.01
        next_hb = 0.0
        next_stream = {k: 0.0 for k in self.rates_hz}
        wall0 = time.monotonic()
        while not self.stop_event.is_set():
            while (msg := self.conn.recv_match(blocking=False)) is not None:
                self._handle(msg)
            self._physics(dt)
            if self.t_s >= next_hb:
                status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                             self._custom_mode(), status)  # fmt: skip
                next_hb += 1.0
            for kind, hz in self.rates_hz.items():
                if hz > 0 and self.t_s >= next_stream[kind]:
                    self._send_stream(kind)
                    next_stream[kind] = self.t_s + 1.0 / hz
            self.t_s += dt
            sleep = wall0 + self.t_s - time.monotonic()
            if sleep > 0:
                time.sleep(sleep)
            elif sleep < -0.05:  # descheduled on a busy machine: give the lost time up, as PX4 SITL
                wall0 -= sleep   # does, rather than race through it (no setpoint could answer)
        self.conn.close()

    def _send_stream(self, kind: str) -> None:
        s = self.state[0]
        t_ms = int(self.t_s * 1000)
        if kind == "LOCAL_POSITION_NED":
            p, v = frames.enu_to_ned(s[S.POS]), frames.enu_to_ned(s[S.VEL])
            self.conn.mav.local_position_ned_send(t_ms, *map(float, p), *map(float, v))
        elif kind == "ATTITUDE_QUATERNION":
            q = frames.quat_enu_flu_to_ned_frd(s[S.QUAT])
            w = frames.flu_to_frd(s[S.RATES])
            self.conn.mav.attitude_quaternion_send(t_ms, *map(float, q), *map(float, w), [0.0] * 4)
        elif kind == "ATTITUDE_TARGET":
            self.conn.mav.attitude_target_send(t_ms, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, float(self.flown_thrust))
        elif kind == "SYS_STATUS":
            sensors = mavlink.MAV_SYS_STATUS_PREARM_CHECK | mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            self.conn.mav.sys_status_send(sensors, sensors, sensors, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
        else:
            landed = mavlink.MAV_LANDED_STATE_ON_GROUND if s[S.POS][2] < 0.05 and not self._climbing() else mavlink.MAV_LANDED_STATE_IN_AIR
            self.conn.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def _climbing(self) -> bool:
        return self.armed and self.mode == (MAIN_AUTO, SUB_TAKEOFF)

    def _physics(self, dt: float) -> None:
        now = self.t_s
        if self.mode == (MAIN_OFFBOARD, 0):
            if not self.setpoint_times or now - self.setpoint_times[-1] > 1.0:  # COM_OF_LOSS_T
                self.mode = (MAIN_AUTO, SUB_LOITER)
                self.hold_at = self.state[0, S.POS].copy()
                self.log.append(("failsafe", "offboard lost"))
        if not self.armed:
            return
        if self.mode == (MAIN_OFFBOARD, 0) and self.last_ctbr is not None:
            cmd = self.last_ctbr
        elif self.mode == (MAIN_AUTO, SUB_TAKEOFF):
            cmd = self._hold_command(np.array([0.0, 0.0, self.takeoff_alt_m]))
            if abs(self.state[0, 2] - self.takeoff_alt_m) < 0.1 and np.linalg.norm(self.state[0, S.VEL]) < 0.1:
                self.mode = (MAIN_AUTO, SUB_LOITER)
                self.hold_at = self.state[0, S.POS].copy()
        elif self.mode == (MAIN_AUTO, SUB_LAND):
            target = self.state[0, S.POS].copy()
            target[2] = max(target[2] - 0.7, -0.5)
            cmd = self._hold_command(target)
            if self.state[0, 2] <= 0.0:
                self.armed = False
                self.log.append(("disarmed", "landed"))
        else:
            cmd = self._hold_command(getattr(self, "hold_at", self.state[0, S.POS]))
        self.flown_thrust = cmd[0]
        self.state = dynamics.step(self.state, cmd[None], self.params, "ctbr", n_steps=int(round(dt / self.params.physics_dt_s)))

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            self.setpoint_times.append(self.t_s)
            rates_flu = frames.frd_to_flu(np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate]))
            self.last_ctbr = np.array([msg.thrust, *rates_flu])
        elif kind == "SET_ACTUATOR_CONTROL_TARGET":
            self.log.append(("dropped", kind))
        elif kind == "PARAM_SET":
            if msg.param_id == "MIS_TAKEOFF_ALT":
                self.takeoff_alt_m = msg.param_value
                self.conn.mav.param_value_send(b"MIS_TAKEOFF_ALT", msg.param_value, mavlink.MAV_PARAM_TYPE_REAL32, 1, 0)
        elif kind == "PARAM_REQUEST_READ":
            self.log.append(("param_read", msg.param_id))  # nothing answered: PX4 has no such name
        elif kind == "COMMAND_LONG" and msg.target_system == 1:
            self._command(msg)

    def _command(self, msg) -> None:
        c = msg.command
        if c == mavlink.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
            self.log.append(("version_requested", self.sends_version))
            if self.sends_version:
                self.conn.mav.autopilot_version_send(0xFFFF, 0x010E00FF, 0, 0, 0, list(b"a3c8e1f2"), [0] * 8, [0] * 8,
                                                     PX4_VENDOR_ID, 0x0011, 0, [0] * 18)  # fmt: skip
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            names = {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
                     mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "ATTITUDE_QUATERNION",
                     mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
                     mavlink.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
                     mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: "ATTITUDE_TARGET"}  # fmt: skip
            name = names.get(int(msg.param1))
            if name is None:
                self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)
            else:
                self.rates_hz[name] = 1e6 / msg.param2 if msg.param2 > 0 else 0.0
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1.0
            self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_NAV_TAKEOFF:
            self.mode = (MAIN_AUTO, SUB_TAKEOFF) if self.armed else self.mode
            self._ack(msg, mavlink.MAV_RESULT_ACCEPTED if self.armed else mavlink.MAV_RESULT_DENIED)
        elif c == mavlink.MAV_CMD_NAV_LAND:
            self.mode = (MAIN_AUTO, SUB_LAND)
            self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            main, sub = int(msg.param2), int(msg.param3)
            if main == MAIN_OFFBOARD:
                recent = [t for t in self.setpoint_times if self.t_s - t <= 1.0]
                if len(recent) < 2:  # PX4: the offboard setpoint stream (>= 2 Hz) must run already
                    self.log.append(("offboard_refused", len(recent)))
                    self._ack(msg, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
                    return
                self.mode = (MAIN_OFFBOARD, 0)
            else:
                self.mode = (main, sub if main == MAIN_AUTO else 0)
                if self.mode == (MAIN_AUTO, SUB_LOITER):
                    self.hold_at = self.state[0, S.POS].copy()
            self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        else:
            self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)

    def stop(self) -> None:
        self.stop_event.set()
        self.join(timeout=5)
