"""The policy pilot: flies a policy file through MAVLink against any PX4-like autopilot.

Flight sequence, by PX4's rules: wait for an autopilot heartbeat (a quadrotor), ask for
AUTOPILOT_VERSION (is it arsquad's vehicle? only that one takes `motors` setpoints), check the
policy's control level can be flown, request the telemetry it needs at its control rate, arm,
take off to the task's start height, stream setpoints, switch to OFFBOARD, then run the policy:
each new pair of LOCAL_POSITION_NED + ATTITUDE_QUATERNION becomes the observation (through the
frames module), the one policy `act` gives the action, and the action goes out as
SET_ATTITUDE_TARGET (`ctbr`) or SET_ACTUATOR_CONTROL_TARGET (`motors`). At the end (duration,
Ctrl-C or a safety trip) it hands back to hold (AUTO.LOITER) or land, lands and disarms.

The pure parts (telemetry -> state, action -> setpoint message, safety checks, URL parsing) are
module functions, tested without a socket; `Pilot` is the stateful shell around a connection.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import struct
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 only; before pymavlink is imported

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from arsquad.ars.policy import Policy, act  # noqa: E402
from arsquad.sim import frames  # noqa: E402
from arsquad.sim.control import action_to_command  # noqa: E402
from arsquad.sim.dynamics import make_state  # noqa: E402
from arsquad.sim.layout import C  # noqa: E402
from arsquad.sim.vehicle import VehicleParams  # noqa: E402
from arsquad.tasks import core  # noqa: E402
from arsquad.tasks.config import TaskConfig  # noqa: E402
from arsquad.tasks.trace import Trace, TraceRecorder  # noqa: E402
from bridge.messages import FLIGHT_CUSTOM_VERSION, PRODUCT_ID, VENDOR_ID  # noqa: E402
from bridge.modes import Mode, decode_custom_mode  # noqa: E402

DEFAULT_CONNECT = "udpin:127.0.0.1:14540"  # where PX4 SITL (and `arsquad sim`) send the API stream
PILOT_SYSID = 245  # like MAVSDK: a companion/API system id, not a ground station's 255
PILOT_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
ATTITUDE_IGNORE = 0b1000_0000  # SET_ATTITUDE_TARGET type_mask: use body rates and thrust only


class PilotError(RuntimeError):
    """The flight cannot start or go on; the message is one line."""


# ---- pure parts -------------------------------------------------------------------------------
def pymavlink_url(url: str) -> str:
    """A pymavlink connection string from pymavlink's own form (`udpin:0.0.0.0:14540`) or a
    MAVSDK-style URL (`udpin://0.0.0.0:14540`, `udp://:14540` = listen, `tcp://host:port`)."""
    url = url.strip()
    m = re.match(r"^(?P<scheme>[a-z]+)://(?P<host>[^:/]*)(?::(?P<port>\d+))?/?$", url)
    if not m:
        if re.match(r"^(udpin|udpout|udp|udpbcast|tcp|tcpin):[^:]*:\d+$", url):
            return url
        raise PilotError(f"bad connection URL {url!r}: use e.g. udpin://127.0.0.1:14540 or tcp:127.0.0.1:5760")
    scheme, host, port = m["scheme"], m["host"], m["port"]
    if port is None:
        raise PilotError(f"bad connection URL {url!r}: no port")
    if scheme == "udp":  # MAVSDK's old form: udp://[bind host]:port listens
        return f"udpin:{host or '0.0.0.0'}:{port}"
    if scheme in ("udpin", "udpout", "tcp", "tcpin"):
        return f"{scheme}:{host or '127.0.0.1'}:{port}"
    raise PilotError(f"bad connection URL {url!r}: scheme {scheme!r} (udpin, udpout, udp, tcp, tcpin)")


def state_from_telemetry(lpn, aq, actuators=None, max_rotor_speed_rad_s: float = 0.0) -> np.ndarray:
    """A state row (1, S.SIZE), ENU/FLU, from LOCAL_POSITION_NED and ATTITUDE_QUATERNION, and
    the rotor speeds from arsquad's ACTUATOR_OUTPUT_STATUS (fraction of max) when given. The rate
    controller's memory is not in the telemetry: zero."""
    p_ned = np.array([lpn.x, lpn.y, lpn.z], dtype=float)
    v_ned = np.array([lpn.vx, lpn.vy, lpn.vz], dtype=float)
    q_ned_frd = np.array([aq.q1, aq.q2, aq.q3, aq.q4], dtype=float)
    w_frd = np.array([aq.rollspeed, aq.pitchspeed, aq.yawspeed], dtype=float)
    return make_state(
        1,
        position_enu_m=frames.ned_to_enu(p_ned),
        velocity_enu_m_s=frames.ned_to_enu(v_ned),
        quaternion_wxyz=frames.quat_ned_frd_to_enu_flu(q_ned_frd),
        body_rates_flu_rad_s=frames.frd_to_flu(w_frd),
        rotor_speeds_rad_s=(np.asarray(actuators.actuator[:4], dtype=float) * max_rotor_speed_rad_s
                            if actuators is not None else 0.0),
    )  # fmt: skip


def setpoint_message(action: np.ndarray, control: str, params: VehicleParams, time_boot_ms: int,
                     target_system: int, target_component: int):  # fmt: skip
    """The MAVLink setpoint of a normalised action (the mapping of arsquad.sim.control)."""
    command = action_to_command(np.asarray(action, dtype=float)[None], params, control)[0]
    if control == "ctbr":
        rates_frd = frames.flu_to_frd(command[C.RATES])
        return mavlink.MAVLink_set_attitude_target_message(
            time_boot_ms, target_system, target_component, ATTITUDE_IGNORE, [1.0, 0.0, 0.0, 0.0],
            float(rates_frd[0]), float(rates_frd[1]), float(rates_frd[2]), float(command[C.THRUST]),
        )  # fmt: skip
    controls = [float(c) for c in command[C.MOTORS]] + [0.0] * 4
    return mavlink.MAVLink_set_actuator_control_target_message(
        time_boot_ms * 1000, 0, target_system, target_component, controls
    )


def is_autopilot_heartbeat(msg) -> bool:
    """A HEARTBEAT from an autopilot's component 1 (what MAVSDK discovers too)."""
    return (msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)  # fmt: skip


def param_value(msg) -> float:
    """A PARAM_VALUE's value; integers are encoded bytewise in the float field, as PX4 does."""
    if msg.param_type in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32,
                          mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16,
                          mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8):  # fmt: skip
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return float(msg.param_value)


def is_arsquad_autopilot(version) -> bool:
    """AUTOPILOT_VERSION of arsquad's own vehicle (bridge/README.md, "Detecting arsquad")."""
    custom = bytes(version.flight_custom_version)
    return version.vendor_id == VENDOR_ID and version.product_id == PRODUCT_ID and custom == FLIGHT_CUSTOM_VERSION


def supported_controls(version) -> tuple[str, ...]:
    """Control levels an autopilot takes: ctbr (SET_ATTITUDE_TARGET) everywhere; motors
    (SET_ACTUATOR_CONTROL_TARGET) only on arsquad's vehicle (PX4 v1.14 dropped it)."""
    if version is not None and is_arsquad_autopilot(version):
        return ("ctbr", "motors")
    return ("ctbr",)


@dataclass(frozen=True)
class SafetyLimits:
    """Any limit crossed ends the policy's control with a safe mode change."""

    geofence_min_enu_m: tuple[float, float, float] = (-50.0, -50.0, 0.5)
    geofence_max_enu_m: tuple[float, float, float] = (50.0, 50.0, 200.0)
    max_tilt_deg: float = 60.0
    max_speed_m_s: float = 15.0
    telemetry_timeout_s: float = 0.5  # no fresh position/attitude for this long: stale
    heartbeat_timeout_s: float = 3.0  # no autopilot heartbeat for this long: link lost
    on_trip: str = "hold"  # "hold" (AUTO.LOITER) or "land"


def safety_trip(state: np.ndarray, limits: SafetyLimits) -> str | None:
    """The reason the state breaks a limit, or None."""
    p = state[0, 0:3]
    lo, hi = np.asarray(limits.geofence_min_enu_m), np.asarray(limits.geofence_max_enu_m)
    if np.any(p < lo) or np.any(p > hi):
        return f"geofence: position {np.round(p, 2).tolist()} m ENU outside {list(lo)}..{list(hi)}"
    q = state[0, 6:10]
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (q[1] ** 2 + q[2] ** 2)))))
    if tilt > limits.max_tilt_deg:
        return f"tilt {tilt:.1f} deg over the {limits.max_tilt_deg:g} deg limit"
    speed = float(np.linalg.norm(state[0, 3:6]))
    if speed > limits.max_speed_m_s:
        return f"speed {speed:.1f} m/s over the {limits.max_speed_m_s:g} m/s limit"
    return None


def checked_action(action: np.ndarray) -> np.ndarray:
    """The action if it can be sent (finite, within [-1, 1]); PilotError otherwise."""
    a = np.asarray(action, dtype=float)
    if a.shape != (4,) or not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1.0):
        raise PilotError(f"policy produced an action that is not sent: {a.tolist()}")
    return a


# ---- the stateful shell -----------------------------------------------------------------------
@dataclass
class FlightResult:
    reason: str  # why the policy's control ended: "duration", "interrupted", or a safety trip
    trace: Trace  # per control step, from telemetry (ENU/FLU), with actions and task rewards
    success: bool  # the task's criterion over the flight (false unless it ran its duration)
    events: list = field(default_factory=list)  # (sim time s, text, level)
    landed: bool = False
    disarmed: bool = False
    lockstep: bool = False
    autopilot: str = ""
    latencies_s: list = field(default_factory=list)  # telemetry received -> setpoint sent

    def summary(self, target_enu_m) -> dict:
        tr = self.trace
        err = np.linalg.norm(tr.position_enu_m - np.asarray(target_enu_m), axis=1) if len(tr) else np.zeros(1)
        half = err[len(err) // 2 :]
        return {
            "autopilot": self.autopilot,
            "lockstep": self.lockstep,
            "duration_s": float(tr.time_s[-1] - tr.time_s[0]) if len(tr) > 1 else 0.0,
            "steps": max(len(tr) - 1, 0),
            "rms_position_error_m": float(np.sqrt(np.mean(half**2))),
            "max_position_error_m": float(err.max()),
            "return": tr.total_reward,
            "success": bool(self.success),
            "landed": self.landed,
            "disarmed": self.disarmed,
            "end_reason": self.reason,
        }


@dataclass(frozen=True)
class PilotConfig:
    connect: str = DEFAULT_CONNECT
    duration_s: float = 10.0
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    heartbeat_wait_s: float = 10.0  # for the first autopilot heartbeat
    takeoff_timeout_s: float = 60.0  # simulated-or-real seconds to reach the start height
    land_timeout_s: float = 60.0
    pre_offboard_setpoints_s: float = 0.5  # the stream PX4 wants before the switch
    land_after: bool = True


class Pilot:
    """One flight of one policy over one MAVLink connection. The constructor opens nothing."""

    def __init__(self, policy: Policy, params: VehicleParams, task: TaskConfig, config: PilotConfig,
                 log=print, on_step=None, on_event=None) -> None:  # fmt: skip
        """on_step(time_s, state_row, action, reward) sees every control step, on_event(time_s,
        text, level) every event, as they happen (e.g. a live Rerun stream); both must be cheap."""
        if task.control_rate_hz != policy.control_rate_hz:
            raise PilotError(f"task control rate {task.control_rate_hz} Hz != policy's {policy.control_rate_hz} Hz")
        self.policy = policy
        self.params = params
        self.config = config
        steps = max(int(round(config.duration_s * task.control_rate_hz)), 2)
        # the task judged over the flight's own length (its halves and windows scale with it)
        self.task = dataclasses.replace(task, runtime_s=steps * task.control_dt_s)
        self.log = log
        self.on_step = on_step
        self.on_event = on_event
        self.conn = None
        self.target = (1, 1)
        self.autopilot_version = None
        self.lockstep = False
        self.mode: Mode | None = None
        self.armed = False
        self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.last_heartbeat_s = 0.0
        self.latest: dict[str, object] = {}
        self.latest_at: dict[str, float] = {}
        self.arrivals: dict[str, int] = {}
        self.events: list = []
        self.latencies: list = []  # telemetry in -> setpoint handed to the OS, per step
        self.send_latencies: list = []  # the same until sendto returned
        self.success = False
        self._received_at = None

    # -- link ------------------------------------------------------------------------------------
    def open(self) -> None:
        url = pymavlink_url(self.config.connect)
        self.conn = mavutil.mavlink_connection(url, source_system=PILOT_SYSID, source_component=PILOT_COMPID,
                                               dialect="common", autoreconnect=True)  # fmt: skip
        self.conn.mav.srcSystem, self.conn.mav.srcComponent = PILOT_SYSID, PILOT_COMPID

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def _event(self, text: str, level: str = "INFO") -> None:
        t = self.latest_time_s()
        self.events.append((t, text, level))
        self.log(f"[{t:7.2f} s] {text}")
        if self.on_event is not None:
            self.on_event(t, text, level)

    def latest_time_s(self) -> float:
        """The autopilot's time (s since its boot) of the latest position telemetry."""
        m = self.latest.get("LOCAL_POSITION_NED")
        return m.time_boot_ms / 1000.0 if m is not None else 0.0

    def pump(self, timeout_s: float) -> list:
        """Receive and dispatch messages for up to timeout_s (returns early once one arrived)."""
        got = []
        end = time.monotonic() + timeout_s
        while True:
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.05, end - time.monotonic())))
            if msg is not None:
                self._dispatch(msg)
                got.append(msg)
                while (msg := self.conn.recv_match(blocking=False)) is not None:
                    self._dispatch(msg)
                    got.append(msg)
            if got or time.monotonic() >= end:
                return got

    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if msg.get_srcSystem() != self.target[0] and kind != "HEARTBEAT":
            return
        now = time.monotonic()
        self.latest[kind] = msg
        self.latest_at[kind] = now
        self.arrivals[kind] = self.arrivals.get(kind, 0) + 1
        if is_autopilot_heartbeat(msg) and msg.get_srcSystem() == self.target[0]:
            self.last_heartbeat_s = now
            mode = decode_custom_mode(msg.custom_mode)
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if mode != self.mode:
                self.mode = mode
                self._event(f"mode {mode.label if mode else msg.custom_mode}")
            if armed != self.armed:
                self.armed = armed
                self._event("armed" if armed else "disarmed")
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif kind == "STATUSTEXT":
            self._event(f"autopilot: {msg.text}", "WARN" if msg.severity <= mavlink.MAV_SEVERITY_WARNING else "INFO")

    def wait_for(self, predicate, timeout_s: float, what: str):
        """Pump until predicate() is truthy; PilotError naming `what` after timeout_s."""
        end = time.monotonic() + timeout_s
        while True:
            value = predicate()
            if value:
                return value
            if time.monotonic() >= end:
                raise PilotError(f"timed out after {timeout_s:g} s waiting for {what}")
            self.pump(min(0.1, max(0.0, end - time.monotonic())))

    # -- protocol --------------------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout_s: float = 3.0, tries: int = 3, keep_alive=None) -> int:
        """COMMAND_LONG to the autopilot; waits for its COMMAND_ACK (IN_PROGRESS keeps waiting).
        keep_alive(), if given, runs about every 20 ms meanwhile (a setpoint stream)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(tries):
            self.latest.pop("COMMAND_ACK", None)
            self.conn.mav.command_long_send(self.target[0], self.target[1], command, attempt, *p)
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                self.pump(0.02)
                if keep_alive is not None:
                    keep_alive()
                ack = self.latest.get("COMMAND_ACK")
                if ack is not None and ack.command == command and ack.result != mavlink.MAV_RESULT_IN_PROGRESS:
                    return ack.result
        raise PilotError(f"no COMMAND_ACK for command {command} after {tries} tries")

    def set_mode(self, mode: Mode, keep_alive=None) -> None:
        """DO_SET_MODE, then the heartbeat must show the mode (keep_alive runs meanwhile). In
        lockstep OFFBOARD, time (and so the heartbeat) waits for setpoints: the ACK suffices."""
        result = self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                              mode.main, mode.sub, keep_alive=keep_alive)  # fmt: skip
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise PilotError(f"autopilot refused mode {mode.label} (result {result})")
        if self.lockstep and mode is Mode.OFFBOARD:
            self.mode = mode
            self._event(f"mode {mode.label} (acknowledged; lockstep)")
            return

        def shown():
            if keep_alive is not None:
                keep_alive()
            return self.mode is mode

        self.wait_for(shown, 3.0, f"the heartbeat to show {mode.label}")

    def connect_and_check(self) -> None:
        """Heartbeat, vehicle type, AUTOPILOT_VERSION, control level, streams, fresh telemetry."""
        self.target = (0, 0)
        end = time.monotonic() + self.config.heartbeat_wait_s
        hb = None
        while hb is None:
            if time.monotonic() >= end:
                raise PilotError(f"no autopilot heartbeat on {self.config.connect} within {self.config.heartbeat_wait_s:g} s")
            hb = next((msg for msg in self.pump(0.2) if is_autopilot_heartbeat(msg)), None)
        self.target = (hb.get_srcSystem(), hb.get_srcComponent())
        self._dispatch(hb)
        if hb.type != mavlink.MAV_TYPE_QUADROTOR:
            raise PilotError(f"system {self.target[0]} is MAV_TYPE {hb.type}, not a quadrotor")
        self.conn.mav.command_long_send(self.target[0], self.target[1], mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)  # fmt: skip
        try:
            self.autopilot_version = self.wait_for(lambda: self.latest.get("AUTOPILOT_VERSION"), 3.0, "AUTOPILOT_VERSION")
        except PilotError:
            self.autopilot_version = None
        controls = supported_controls(self.autopilot_version)
        who = "arsquad sim" if "motors" in controls else ("PX4" if hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 else f"autopilot {hb.autopilot}")
        self.autopilot = who
        if self.policy.control not in controls:
            raise PilotError(
                f"the policy's control level {self.policy.control!r} cannot be flown on {who} "
                f"(it takes {', '.join(controls)}; PX4 v1.14+ has no SET_ACTUATOR_CONTROL_TARGET)"
            )
        interval_us = int(round(1e6 / self.policy.control_rate_hz))
        streams = [(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, interval_us),
                   (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, interval_us),
                   (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 200_000)]  # fmt: skip
        if who == "arsquad sim":  # its ACTUATOR_OUTPUT_STATUS carries the rotor speeds
            streams.append((mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, interval_us))
        for msg_id, us in streams:
            result = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, us)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise PilotError(f"autopilot refused the stream of message {msg_id} at {1e6 / us:g} Hz")
        self.wait_for(lambda: self._fresh(1.0), 3.0, "fresh LOCAL_POSITION_NED and ATTITUDE_QUATERNION")
        self.lockstep = self._read_param("SIM_LOCKSTEP") == 1.0
        self._event(f"connected to {who} (system {self.target[0]}), {'lockstep' if self.lockstep else 'real time'}")

    def _read_param(self, name: str, timeout_s: float = 1.0) -> float | None:
        self.latest.pop("PARAM_VALUE", None)
        self.conn.mav.param_request_read_send(self.target[0], self.target[1], name.encode(), -1)
        try:
            msg = self.wait_for(lambda: (pv := self.latest.get("PARAM_VALUE")) is not None
                                and pv.param_id == name and pv, timeout_s, f"parameter {name}")  # fmt: skip
        except PilotError:
            return None  # PX4 has no such parameter: no answer
        return param_value(msg)

    def _fresh(self, max_age_s: float) -> bool:
        now = time.monotonic()
        return all(now - self.latest_at.get(k, -1e9) <= max_age_s for k in ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"))

    def state(self) -> np.ndarray:
        actuators = self.latest.get("ACTUATOR_OUTPUT_STATUS") if self.autopilot == "arsquad sim" else None
        return state_from_telemetry(self.latest["LOCAL_POSITION_NED"], self.latest["ATTITUDE_QUATERNION"],
                                    actuators, self.params.max_rotor_speed_rad_s)  # fmt: skip

    def arm_and_take_off(self) -> None:
        start_up_m = self.task.start_position_enu_m[2]
        self.conn.mav.param_set_send(self.target[0], self.target[1], b"MIS_TAKEOFF_ALT", float(start_up_m),
                                     mavlink.MAV_PARAM_TYPE_REAL32)  # fmt: skip
        result = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise PilotError(f"autopilot refused to arm (result {result})")
        result = self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise PilotError(f"autopilot refused the takeoff (result {result})")

        def at_start():
            s = self.state()
            return abs(s[0, 2] - start_up_m) < 0.3 and np.linalg.norm(s[0, 3:6]) < 0.3 and self.mode is Mode.AUTO_LOITER

        self.wait_for(at_start, self.config.takeoff_timeout_s, f"the climb to {start_up_m:g} m and a steady hold")
        self._event(f"holding at {start_up_m:g} m, the task's start")

    def send_action(self, action: np.ndarray) -> float:
        """Send the setpoint of an action; returns the perf_counter time it was handed to the OS."""
        t_ms = int(self.latest["LOCAL_POSITION_NED"].time_boot_ms)
        msg = setpoint_message(action, self.policy.control, self.params, t_ms, *self.target)
        mav = self.conn.mav
        buf = msg.pack(mav)
        handed_s = time.perf_counter()
        # on a loaded machine, sendto on loopback can return only after the kernel has run the
        # receiving autopilot: that time is the autopilot's, not the pilot's (bench_pilot shows both)
        self.conn.write(buf)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return handed_s

    def fly_policy(self) -> tuple[str, Trace]:
        """OFFBOARD under the policy until the duration, Ctrl-C or a safety trip."""
        limits = self.config.limits
        hover = self.policy.action_offset
        period = 1.0 / self.policy.control_rate_hz
        last_sent = [0.0]

        def stream_hover():  # the setpoint stream PX4 wants before and during the switch
            if time.monotonic() - last_sent[0] >= period:
                self.send_action(hover)
                last_sent[0] = time.monotonic()

        end = time.monotonic() + self.config.pre_offboard_setpoints_s
        while time.monotonic() < end:
            stream_hover()
            self.pump(period / 2)
        # in lockstep, a setpoint in OFFBOARD advances time: none until the policy's first
        self.set_mode(Mode.OFFBOARD, keep_alive=None if self.lockstep else stream_hover)
        if self.lockstep:
            self._request_current_telemetry()
        recorder = TraceRecorder()
        state = self.state()
        memory = core.initial_memory(self.task, state)
        recorder.add(self.latest_time_s(), state[0])
        if self.on_step is not None:
            self.on_step(self.latest_time_s(), state[0], None, None)
        self.latencies, self.send_latencies = [], []
        self._received_at = None  # the first action answers no fresh telemetry: no latency
        reason = "duration"
        try:
            for _ in range(self.task.max_steps):
                trip = safety_trip(state, limits)
                if trip:
                    reason = trip
                    break
                action = checked_action(act(self.policy, core.observation(self.task, state))[0])
                handed_s = self.send_action(action)
                if self._received_at is not None:
                    self.latencies.append(handed_s - self._received_at)
                    self.send_latencies.append(time.perf_counter() - self._received_at)
                t_prev = self.latest["LOCAL_POSITION_NED"].time_boot_ms
                try:
                    self._wait_new_telemetry(t_prev)
                except PilotError as exc:
                    reason = str(exc)
                    break
                if self.mode is not Mode.OFFBOARD:
                    reason = f"autopilot left OFFBOARD (now {self.mode.label if self.mode else '?'})"
                    break
                state = self.state()
                reward, memory = core.step_reward(self.task, state, memory, np.array([False]))
                recorder.add(self.latest_time_s(), state[0], action, reward[0])
                if self.on_step is not None:
                    self.on_step(self.latest_time_s(), state[0], action, reward[0])
        except KeyboardInterrupt:
            reason = "interrupted"
        trace = recorder.trace()
        self.success = reason == "duration" and bool(core.success(self.task, state, memory, np.array([False]))[0])
        return reason, trace

    def _request_current_telemetry(self) -> None:
        """REQUEST_MESSAGE the telemetry of now: in lockstep, time stands still until the first
        setpoint, and the policy's first action must answer the state it starts from."""
        kinds = {"LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                 "ATTITUDE_QUATERNION": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION}  # fmt: skip
        if self.autopilot == "arsquad sim":
            kinds["ACTUATOR_OUTPUT_STATUS"] = mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
        before = {k: self.arrivals.get(k, 0) for k in kinds}
        for msg_id in kinds.values():
            self.conn.mav.command_long_send(self.target[0], self.target[1], mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                            msg_id, 0, 0, 0, 0, 0, 0)  # fmt: skip
        self.wait_for(lambda: all(self.arrivals.get(k, 0) > n for k, n in before.items()), 2.0,
                      "the telemetry of the OFFBOARD start")  # fmt: skip

    def _wait_new_telemetry(self, t_prev_ms: int) -> None:
        """Until both position and attitude are newer than t_prev_ms (one control period on)."""
        limits = self.config.limits
        end = time.monotonic() + limits.telemetry_timeout_s
        while True:
            lpn, aq = self.latest.get("LOCAL_POSITION_NED"), self.latest.get("ATTITUDE_QUATERNION")
            if lpn.time_boot_ms > t_prev_ms and aq.time_boot_ms >= lpn.time_boot_ms:
                self._received_at = time.perf_counter()
                return
            now = time.monotonic()
            if now - self.last_heartbeat_s > limits.heartbeat_timeout_s:
                raise PilotError(f"heartbeat lost: none for {now - self.last_heartbeat_s:.1f} s")
            if now >= end:
                raise PilotError(f"stale telemetry: nothing new for {limits.telemetry_timeout_s:g} s")
            self.pump(max(0.0, min(0.02, end - now)))

    def hand_back(self, reason: str) -> tuple[bool, bool]:
        """Hold or land after the policy, then land and disarm; returns (landed, disarmed)."""
        tripped = reason not in ("duration", "interrupted")
        if tripped:
            self._event(f"safety: {reason}", "WARN")
        try:
            self.set_mode(Mode.AUTO_LAND if tripped and self.config.limits.on_trip == "land" else Mode.AUTO_LOITER)
        except PilotError as exc:
            self._event(f"hand-back failed: {exc}", "ERROR")
            return False, not self.armed
        if not self.config.land_after:
            return False, not self.armed
        if self.mode is not Mode.AUTO_LAND:
            self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        try:
            self.wait_for(lambda: self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, self.config.land_timeout_s, "touchdown")
        except PilotError as exc:
            self._event(str(exc), "ERROR")
            return False, not self.armed
        if self.armed:
            try:
                self.wait_for(lambda: not self.armed, 3.0, "auto-disarm")
            except PilotError:
                self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
                self.wait_for(lambda: not self.armed, 3.0, "disarm")
        return True, not self.armed

    def fly(self) -> FlightResult:
        """The whole flight; opens and closes the connection."""
        self.open()
        try:
            self.connect_and_check()
            self.arm_and_take_off()
            reason, trace = self.fly_policy()
            landed, disarmed = self.hand_back(reason)
            return FlightResult(reason, trace, self.success, self.events, landed, disarmed, self.lockstep,
                                self.autopilot, list(self.latencies))  # fmt: skip
        finally:
            self.close()
