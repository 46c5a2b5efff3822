"""The simulated PX4-like flight controller: a stateful shell around the pure parts.

A `Vehicle` wraps the one dynamics function (arsquad.sim.dynamics.step); it owns simulated time,
the flight-mode state machine, arming, failsafes, the parameters, the mission and the telemetry
schedule. It opens no sockets: `handle(msg, peer)` takes a decoded MAVLink message and the
opaque address it came from, and everything it wants to say goes into `outbox` as
(message, peer) pairs, peer None meaning every link. `server` moves bytes; this module decides.

Time (DESIGN.md "Time"): physics advances in steps of the vehicle's physics dt; the controller
(the mode logic, the built-in position controller, the offboard setpoint) acts every control
period of SIM_CTRL_DT. In real time the server calls `tick()` once per physics step, paced by the
wall clock and SIM_SPEED_FACTOR. In lockstep (SIM_LOCKSTEP=1) and OFFBOARD, every valid setpoint
received advances exactly one control period: one call of dynamics.step with that command and
n_steps = the period's physics steps, then the telemetry due at the new time goes out.
Heartbeats and streams are scheduled in simulated time.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import C, S
from arsquad.sim.vehicle import VehicleParams
from bridge import geo, messages
from bridge import mission as msn
from bridge import position_control as pc
from bridge.battery import BatterySpec, BatteryState, electrical_power_w, step_battery
from bridge.modes import Mode, mode_from_set_mode_params
from bridge.params import ParamStore, decode_value, default_specs
from bridge.setpoints import (
    BadSetpoint,
    OffboardSetpoint,
    ctbr_command,
    decode_actuator_control_target,
    decode_attitude_target,
    decode_position_target_global,
    decode_position_target_local,
    yaw_ned_to_enu,
)

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 that skips the checks (arming) or landed test
OFFBOARD_STREAM_MAX_GAP_S = 0.5  # PX4: the setpoint stream must run at >= 2 Hz
LANDED_HOLD_S = 0.5  # touched down and still for this long -> landed
GROUND_ALT_M = 0.05
GROUND_SPEED_M_S = 0.3
LIFTOFF_ALT_M = 0.1
MIN_ARM_BATTERY = 0.10
TAKEOFF_DONE_M = 0.1  # AUTO.TAKEOFF hands over to AUTO.LOITER this close to its altitude

# PX4's default rates (Hz) for the onboard link; SET_MESSAGE_INTERVAL changes them
DEFAULT_RATES_HZ = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    mavlink.MAVLINK_MSG_ID_TIMESYNC: 10.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 10.0,
}
# messages sent only on request (REQUEST_MESSAGE), besides the streamed ones
ON_REQUEST = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
ARMABLE_MODES = set(Mode) - {Mode.AUTO_LAND, Mode.AUTO_RTL}
FAILSAFE_ACTIONS = {  # COM_OBL_RC_ACT
    0: Mode.POSCTL, 1: Mode.ALTCTL, 2: Mode.STABILIZED, 3: Mode.AUTO_RTL, 4: Mode.AUTO_LAND,
    5: Mode.AUTO_LOITER, 6: "terminate", 7: "disarm",
}  # fmt: skip

Peer = Any  # where a message came from / a reply goes (opaque; the server's)


@dataclass(frozen=True)
class VehicleConfig:
    """What fixes a vehicle at start; everything that can change later is a parameter."""

    vehicle: VehicleParams
    sysid: int = 1
    origin: geo.Origin = geo.Origin(47.397742, 8.545594, 488.0)  # PX4 SITL's default home
    speed_factor: float = 1.0
    lockstep: bool = False
    control_period_s: float = 0.02
    initial_state: np.ndarray | None = None  # (S.SIZE,) ENU/FLU; None: on the ground at the origin
    hold_until_armed: bool = False  # keep initial_state frozen (physics paused) until arming
    start_mode: Mode = Mode.AUTO_LOITER
    unix_start_us: int = 0  # SYSTEM_TIME.time_unix_usec at simulated time 0

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid must be in 1..255, got {self.sysid}")
        physics_steps(self.control_period_s, self.vehicle)  # raises if not a multiple


def physics_steps(control_period_s: float, vehicle: VehicleParams) -> int:
    """Physics steps in one control period; ValueError unless the period is a whole multiple."""
    ratio = control_period_s * vehicle.physics_rate_hz
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-6:
        raise ValueError(
            f"control period {control_period_s} s is not a whole multiple of the physics step "
            f"{vehicle.physics_dt_s} s of vehicle {vehicle.name!r}"
        )
    return k


@dataclass
class _Stream:
    default_interval_us: int
    interval_us: int  # <= 0: off
    next_due_us: int = 0


class Vehicle:
    """One simulated vehicle (see the module docstring)."""

    def __init__(self, config: VehicleConfig, params: ParamStore | None = None) -> None:
        self.config = config
        self.sysid = config.sysid
        self.origin = config.origin
        self.params = params or ParamStore(
            default_specs(config.vehicle, config.speed_factor, config.lockstep, config.control_period_s)
        )
        self.log = logging.getLogger(f"bridge.vehicle.{self.sysid}")
        self.outbox: list[tuple[Any, Peer]] = []
        self.bad_input: collections.Counter[str] = collections.Counter()
        self.ignored: collections.Counter[str] = collections.Counter()
        self.load_permille = 0
        # simulated time and physics
        self.step_count = 0
        state = dynamics.make_state(1)[0] if config.initial_state is None else np.array(config.initial_state, dtype=float)
        if state.shape != (S.SIZE,):
            raise ValueError(f"initial_state must have shape ({S.SIZE},), got {state.shape}")
        self.state = state
        self.accel_enu_m_s2 = np.zeros(3)
        self.held = bool(config.hold_until_armed)
        self.level = "motors"
        self.command = np.zeros(C.SIZE)
        self.battery = BatteryState()
        # derived from parameters (refreshed when params.version changes)
        self._derived_version = -1
        self.vehicle_params = config.vehicle
        self._refresh_derived()
        # flight state
        self.armed = False
        self.terminated = False
        self.crash_reported = False
        self.landed = self._on_ground()
        self.has_taken_off = False
        self._landed_timer_s = 0.0
        self.armed_at_s = 0.0
        self.home_ned_m = np.zeros(3)
        self.mode = config.start_mode
        self.mode_since_s = 0.0
        self.pc_memory = pc.Memory()
        self.hold_ned_m = frames.enu_to_ned(self.state[S.POS])
        self.hold_yaw_enu = self._yaw_enu()
        self.target_ned_m = self.hold_ned_m.copy()  # takeoff / land / return target
        self.rtl_phase = ""
        self.land_xy_pending = False
        # offboard
        self.offboard_sp: OffboardSetpoint | None = None
        self.last_setpoint_s = -math.inf
        self.last_thrust = self.vehicle_params.hover_collective_thrust
        # mission
        self.missions = msn.MissionProtocol()
        self.mission_seq = 0
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self.mission_phase = ""
        self.mission_hold_until_s = math.nan
        self.cruise_m_s = math.nan
        self._last_mission_current = None
        # telemetry schedule
        self.streams = {
            mid: _Stream(int(round(1e6 / hz)), int(round(1e6 / hz))) for mid, hz in DEFAULT_RATES_HZ.items()
        }
        self._stream_order = sorted(self.streams.items())
        self._builders: dict[int, Callable[[], Any]] = self._message_builders()
        self._truth: messages.Truth | None = None
        self._message_handlers = self._handlers()
        self._enter_mode(self.mode)

    # ---- time ---------------------------------------------------------------------------------
    @property
    def physics_dt_s(self) -> float:
        return self.vehicle_params.physics_dt_s

    @property
    def t_s(self) -> float:
        """Simulated time since boot (s)."""
        return self.step_count * self.physics_dt_s

    @property
    def t_us(self) -> int:
        return int(round(self.step_count * self.physics_dt_s * 1e6))

    @property
    def control_period_s(self) -> float:
        return self.steps_per_control * self.physics_dt_s

    @property
    def lockstep_active(self) -> bool:
        """Time advances per setpoint (SIM_LOCKSTEP and OFFBOARD), not with the wall clock."""
        return bool(self.params["SIM_LOCKSTEP"]) and self.mode is Mode.OFFBOARD

    @property
    def speed_factor(self) -> float:
        return float(self.params["SIM_SPEED_FACTOR"])

    def tick(self) -> None:
        """Real time: one physics step; the controller acts at each control-period boundary."""
        if self.step_count % self.steps_per_control == 0:
            self._control_step()
        self._physics(1)
        self._send_due_streams()

    def step_control_period(self) -> None:
        """One whole control period as one call of the dynamics (lockstep), then telemetry."""
        self._control_step()
        self._physics(self.steps_per_control)
        self._send_due_streams()

    def _physics(self, n_steps: int) -> None:
        dt = n_steps * self.physics_dt_s
        if not self.held:
            v_before = self.state[S.VEL].copy()
            new = dynamics.step(self.state[None], self.command[None], self.vehicle_params, self.level, n_steps=n_steps)
            self.state = new[0]
            self.accel_enu_m_s2 = (self.state[S.VEL] - v_before) / dt
        self.battery = step_battery(self.battery_spec, self.battery, electrical_power_w(self.vehicle_params, self.state), dt)
        self.step_count += n_steps
        self._truth = None

    # ---- derived values -----------------------------------------------------------------------
    def _refresh_derived(self) -> None:
        p = self.params
        if self._derived_version == p.version:
            return
        v = self.config.vehicle
        rc = dataclasses.replace(
            v.rate_controller,
            p_per_s=(p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]),
            i_per_s2=(p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"]),
            d=(p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"]),
        )
        # keep the very instance (and its kernel array) while the gains are the vehicle file's
        self.vehicle_params = v if rc == v.rate_controller else dataclasses.replace(v, rate_controller=rc)
        self.gains = pc.Gains.from_params(p, v.gravity_m_s2)
        self.battery_spec = BatterySpec(
            int(p["BAT1_N_CELLS"]), p["BAT1_CAPACITY"], p["BAT1_V_CHARGED"], p["BAT1_V_EMPTY"], p["BAT1_R_INTERNAL"]
        )
        self.steps_per_control = physics_steps(p["SIM_CTRL_DT"], v)
        self._derived_version = p.version

    # ---- bad input ----------------------------------------------------------------------------
    def reject(self, kind: str, detail: str) -> None:
        """Count a dropped or refused input; log the first of each kind (the rest are counted)."""
        self.bad_input[kind] += 1
        if self.bad_input[kind] == 1:
            self.log.warning("sysid %d: dropped %s: %s (further ones are counted, not logged)", self.sysid, kind, detail)

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, self.sysid):
            self.reject("other_sysid", f"{msg.get_type()} for system {ts}")
            return False
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, COMPONENT_ID):
            self.reject("other_component", f"{msg.get_type()} for component {tc}")
            return False
        return True

    # ---- input --------------------------------------------------------------------------------
    def handle(self, msg, peer: Peer, wall_s: float = 0.0) -> None:
        """React to one decoded message from `peer` (replies go to the outbox)."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.reject(_bad_data_kind(msg), str(getattr(msg, "reason", "bad data")))
            return
        if mtype.startswith("UNKNOWN"):
            self.reject("unknown_msgid", mtype.replace("UNKNOWN_", "message id "))
            return
        if not self._for_us(msg):
            return
        handler = self._message_handlers.get(mtype)
        if handler is None:
            self.ignored[mtype] += 1
            return
        try:
            handler(msg, peer, wall_s)
        except (ValueError, OverflowError, TypeError) as exc:  # a malformed field we did not foresee
            self.reject("malformed", f"{mtype}: {exc}")

    def _handlers(self) -> dict[str, Callable]:
        return {
            "HEARTBEAT": lambda m, p, w: None,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_COUNT": lambda m, p, w: self._mission_replies(self.missions.on_count(m, p, w)),
            "MISSION_ITEM_INT": lambda m, p, w: self._mission_replies(self.missions.on_item(m, p, w)),
            "MISSION_ITEM": lambda m, p, w: self._mission_replies(self.missions.on_item(m, p, w)),
            "MISSION_REQUEST_LIST": lambda m, p, w: self._mission_replies(self.missions.on_request_list(m, p)),
            "MISSION_REQUEST_INT": lambda m, p, w: self._mission_replies(self.missions.on_request(m, p)),
            "MISSION_REQUEST": lambda m, p, w: self._mission_replies(self.missions.on_request(m, p)),
            "MISSION_CLEAR_ALL": lambda m, p, w: self._mission_replies(self.missions.on_clear_all(m, p)),
            "MISSION_ACK": lambda m, p, w: None,  # end of a download
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_setpoint,
            "SET_ATTITUDE_TARGET": self._on_setpoint,
            "SET_ACTUATOR_CONTROL_TARGET": self._on_setpoint,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
        }

    def poll(self, wall_s: float) -> None:
        """Wall-clock duties between messages: mission upload retries."""
        self._mission_replies(self.missions.poll(wall_s))

    def _send(self, msg, peer: Peer = None) -> None:
        self.outbox.append((msg, peer))

    def statustext(self, severity: int, text: str) -> None:
        self.log.info("sysid %d: %s", self.sysid, text)
        self._send(messages.statustext(severity, text))

    # ---- commands -----------------------------------------------------------------------------
    def _on_command_long(self, msg, peer: Peer, wall_s: float) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, msg.command, params, peer)

    def _on_command_int(self, msg, peer: Peer, wall_s: float) -> None:
        # x, y carry latitude/longitude in degE7 (INT32_MAX: not given, like NaN)
        x = math.nan if msg.x == messages.INT32_MAX else msg.x * 1e-7
        y = math.nan if msg.y == messages.INT32_MAX else msg.y * 1e-7
        params = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
        self._command(msg, msg.command, params, peer, frame=msg.frame)

    def _on_set_mode(self, msg, peer: Peer, wall_s: float) -> None:
        """Legacy SET_MODE: handled as DO_SET_MODE, acknowledged as PX4 does (COMMAND_ACK 176)."""
        main = (msg.custom_mode >> 16) & 0xFF
        sub = (msg.custom_mode >> 24) & 0xFF
        self._command(msg, mavlink.MAV_CMD_DO_SET_MODE, (msg.base_mode, main, sub, 0, 0, 0, 0), peer)

    def _command(self, msg, command: int, p: tuple, peer: Peer, frame: int | None = None) -> None:
        """Run one command and send exactly one COMMAND_ACK, addressed to its sender."""
        handlers = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, peer, frame: self._set_mode(Mode.AUTO_RTL),
            mavlink.MAV_CMD_DO_FLIGHTTERMINATION: self._cmd_terminate,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
            mavlink.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
        }
        handler = handlers.get(command)
        after: list = []
        if handler is None:
            result = mavlink.MAV_RESULT_UNSUPPORTED
            self.ignored[f"command {command}"] += 1
        else:
            out = handler(p, peer, frame)
            result, after = (out, []) if isinstance(out, int) else out
            if result == mavlink.MAV_RESULT_DENIED:
                self.reject("bad_command_param", f"command {command} params {p}")
        self._send(messages.command_ack(command, result, msg.get_srcSystem(), msg.get_srcComponent()), peer)
        for reply in after:  # the requested messages go out after the ACK
            self._send(reply, peer)

    def _cmd_arm_disarm(self, p, peer, frame) -> int:
        if p[0] not in (0.0, 1.0):
            return mavlink.MAV_RESULT_DENIED
        force = p[1] == FORCE_MAGIC  # NaN (MAVSDK's "not set") is no force
        return self.arm(force) if p[0] == 1.0 else self.disarm(force, "external command")

    def _cmd_set_mode(self, p, peer, frame) -> int:
        mode = mode_from_set_mode_params(p[0], p[1], p[2])
        if mode is None:
            return mavlink.MAV_RESULT_DENIED
        return self._set_mode(mode)

    def _cmd_takeoff(self, p, peer, frame) -> int:
        # param7 altitude AMSL (NaN: MIS_TAKEOFF_ALT above home), param4 yaw deg (NaN: keep),
        # param5/6 latitude/longitude are ignored, as PX4 does for multicopters
        alt, yaw = p[6], p[3]
        lo, hi = self.origin.alt_amsl_m - 1000.0, self.origin.alt_amsl_m + 10000.0
        if (not math.isnan(alt) and not (math.isfinite(alt) and lo <= alt <= hi)) or math.isinf(yaw):
            return mavlink.MAV_RESULT_DENIED
        if self.state[S.CRASHED] > 0.5 or self.terminated:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        here = frames.enu_to_ned(self.state[S.POS])
        if math.isnan(alt):
            down = self.home_ned_m[2] - self.params["MIS_TAKEOFF_ALT"]
        else:
            down = self.origin.alt_amsl_m - alt
        result = self._set_mode(Mode.AUTO_TAKEOFF)
        self.target_ned_m = np.array([here[0], here[1], down])
        self._takeoff_commanded = True
        if math.isfinite(yaw):
            self.hold_yaw_enu = yaw_ned_to_enu(math.radians(yaw))
        return result

    def _cmd_land(self, p, peer, frame) -> int:
        lat, lon = p[4], p[5]
        if math.isinf(lat) or math.isinf(lon) or math.isinf(p[3]):
            return mavlink.MAV_RESULT_DENIED
        result = self._set_mode(Mode.AUTO_LAND)
        if result == mavlink.MAV_RESULT_ACCEPTED and math.isfinite(lat) and math.isfinite(lon) and (lat, lon) != (0.0, 0.0):
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return mavlink.MAV_RESULT_DENIED
            north, east, _ = geo.to_local(self.origin, lat, lon, self.origin.alt_amsl_m)
            self.target_ned_m[:2] = (north, east)
            self.land_xy_pending = True
        return result

    def _cmd_terminate(self, p, peer, frame) -> int:
        if not math.isfinite(p[0]):
            return mavlink.MAV_RESULT_DENIED
        if p[0] > 0.5:
            self.terminate("flight termination command")
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, p, peer, frame):
        if not (math.isfinite(p[0]) and p[0] == int(p[0])):
            return mavlink.MAV_RESULT_DENIED
        msg_id = int(p[0])
        builder = self._builders.get(msg_id)
        if builder is None:
            return mavlink.MAV_RESULT_DENIED
        return mavlink.MAV_RESULT_ACCEPTED, [builder()]

    def _cmd_request_capabilities(self, p, peer, frame):
        if not math.isfinite(p[0]):
            return mavlink.MAV_RESULT_DENIED
        replies = [messages.autopilot_version(self.sysid)] if p[0] >= 0.5 else []
        return mavlink.MAV_RESULT_ACCEPTED, replies

    def _cmd_set_message_interval(self, p, peer, frame) -> int:
        msg_id, interval = p[0], p[1]
        if not (math.isfinite(msg_id) and msg_id == int(msg_id) and math.isfinite(interval)):
            return mavlink.MAV_RESULT_DENIED
        stream = self.streams.get(int(msg_id))
        if stream is None or not (interval == -1 or interval >= 0):
            return mavlink.MAV_RESULT_DENIED
        if interval == -1:
            stream.interval_us = 0
        elif interval == 0:
            stream.interval_us = stream.default_interval_us
        else:
            stream.interval_us = max(int(interval), 1)  # faster than the physics step: every step
        stream.next_due_us = self.t_us
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_get_message_interval(self, p, peer, frame):
        if not (math.isfinite(p[0]) and p[0] == int(p[0])):
            return mavlink.MAV_RESULT_DENIED
        msg_id = int(p[0])
        stream = self.streams.get(msg_id)
        interval = 0 if stream is None else (stream.interval_us if stream.interval_us > 0 else -1)
        return mavlink.MAV_RESULT_ACCEPTED, [messages.message_interval(msg_id, interval)]

    def _cmd_get_home(self, p, peer, frame):
        return mavlink.MAV_RESULT_ACCEPTED, [self._home_position()]

    def _cmd_mission_start(self, p, peer, frame) -> int:
        first = p[0]
        if math.isfinite(first) and first != 0:
            if not (first == int(first) and 0 <= first < len(self.missions.plan)):
                return mavlink.MAV_RESULT_DENIED
            self._set_mission_seq(int(first))
        return self._set_mode(Mode.AUTO_MISSION)

    def _cmd_set_mission_current(self, p, peer, frame) -> int:
        seq = p[0]
        if not (math.isfinite(seq) and seq == int(seq) and 0 <= seq < len(self.missions.plan)):
            return mavlink.MAV_RESULT_DENIED
        self._set_mission_seq(int(seq))
        return mavlink.MAV_RESULT_ACCEPTED

    # ---- arming, modes, failsafes -------------------------------------------------------------
    def prearm_failure(self) -> str | None:
        """Why arming is refused now, or None."""
        if self.terminated:
            return "flight terminated"
        if self.state[S.CRASHED] > 0.5:
            return "vehicle crashed"
        if self.battery.remaining(self.battery_spec) < MIN_ARM_BATTERY:
            return "battery low"
        if self.mode not in ARMABLE_MODES:
            return f"not possible in {self.mode.label}"
        if self.mode is Mode.OFFBOARD and not self.offboard_stream_running():
            return "no offboard setpoint stream"
        if self.mode is Mode.AUTO_MISSION and not self.missions.plan:
            return "no mission"
        return None

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        reason = None if force else self.prearm_failure()
        if reason is not None:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = True
        self.held = False
        self.armed_at_s = self.t_s
        self.has_taken_off = not self.landed
        if self.landed:
            self.home_ned_m = frames.enu_to_ned(self.state[S.POS])  # PX4 sets home where it arms
            self._send(self._home_position())
        self.pc_memory = pc.Memory()
        takeoff_down, commanded = self.target_ned_m[2], self._takeoff_commanded
        self._enter_mode(self.mode)
        if self.mode is Mode.AUTO_TAKEOFF and commanded:
            self.target_ned_m[2] = takeoff_down  # NAV_TAKEOFF's altitude, given before arming
            self._takeoff_commanded = True
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Armed by external command" if not force else "Armed (forced)")
        return mavlink.MAV_RESULT_ACCEPTED

    def disarm(self, force: bool = False, reason: str = "") -> int:
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not force and not self.landed:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = False
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
        return mavlink.MAV_RESULT_ACCEPTED

    def terminate(self, reason: str) -> None:
        """Motors off for good (PX4's flight termination): disarmed, and it cannot arm again."""
        self.terminated = True
        self.armed = False
        self.statustext(mavlink.MAV_SEVERITY_EMERGENCY, f"Flight termination: {reason}")

    def offboard_stream_running(self) -> bool:
        """PX4's rule for entering OFFBOARD: setpoints arriving at >= 2 Hz (simulated time)."""
        return self.offboard_sp is not None and self.t_s - self.last_setpoint_s <= OFFBOARD_STREAM_MAX_GAP_S

    def _set_mode(self, mode: Mode) -> int:
        """Switch mode (ACCEPTED) or refuse it now (TEMPORARILY_REJECTED), PX4's way."""
        if mode is Mode.OFFBOARD and not self.offboard_stream_running():
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if mode is Mode.AUTO_MISSION and not self.missions.plan:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Mode switch denied: no valid mission")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if mode is not self.mode:
            self.mode = mode
            self.mode_since_s = self.t_s
            self._enter_mode(mode)
            self.log.info("sysid %d: mode %s", self.sysid, mode.label)
        return mavlink.MAV_RESULT_ACCEPTED

    def _enter_mode(self, mode: Mode) -> None:
        """Capture what a mode holds on to when it starts (or when arming in it)."""
        here = frames.enu_to_ned(self.state[S.POS])
        self.hold_ned_m = here.copy()
        self.hold_yaw_enu = self._yaw_enu()
        self._takeoff_commanded = False
        if mode is Mode.AUTO_TAKEOFF:
            self.target_ned_m = np.array([here[0], here[1], self.home_ned_m[2] - self.params["MIS_TAKEOFF_ALT"]])
        elif mode is Mode.AUTO_LAND:
            self.target_ned_m = here.copy()
            self.land_xy_pending = False
        elif mode is Mode.AUTO_RTL:
            self.rtl_phase = "climb"
        elif mode is Mode.AUTO_MISSION:
            if self.mission_state in (mavlink.MISSION_STATE_COMPLETE, mavlink.MISSION_STATE_NO_MISSION):
                self._set_mission_seq(0)
            self.mission_state = mavlink.MISSION_STATE_ACTIVE if self.missions.plan else mavlink.MISSION_STATE_NO_MISSION
            self._start_mission_item()

    def _failsafe_offboard_lost(self) -> None:
        action = FAILSAFE_ACTIONS[int(self.params["COM_OBL_RC_ACT"])]
        name = action if isinstance(action, str) else action.label
        self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: offboard signal lost, {name}")
        if action == "terminate":
            self.terminate("offboard signal lost")
            self._set_mode(Mode.AUTO_LOITER)
        elif action == "disarm":
            self.disarm(force=True, reason="failsafe")
            self._set_mode(Mode.AUTO_LOITER)
        else:
            self._set_mode(action)

    # ---- parameters ---------------------------------------------------------------------------
    def _param_value(self, name: str):
        value, ptype = self.params.wire(name)
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), value, ptype, len(self.params), self.params.index(name))

    def _on_param_request_list(self, msg, peer: Peer, wall_s: float) -> None:
        for spec in self.params.specs:
            self._send(self._param_value(spec.name), peer)

    def _on_param_request_read(self, msg, peer: Peer, wall_s: float) -> None:
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params):
                self.reject("unknown_param", f"index {msg.param_index}")
                return
            name = self.params.specs[msg.param_index].name
        elif name not in self.params:
            self.reject("unknown_param", f"name {name!r}")
            return
        self._send(self._param_value(name), peer)

    def _on_param_set(self, msg, peer: Peer, wall_s: float) -> None:
        name = _param_name(msg.param_id)
        if name not in self.params:
            self.reject("unknown_param", f"name {name!r}")
            return
        spec = self.params.spec(name)
        expected = {"INT32": mavlink.MAV_PARAM_TYPE_INT32, "REAL32": mavlink.MAV_PARAM_TYPE_REAL32}[spec.type]
        if msg.param_type != expected:
            self.reject("bad_param_value", f"{name}: param_type {msg.param_type}, expected {expected}")
            self._send(self._param_value(name), peer)  # the unchanged value tells the sender
            return
        try:
            self.set_param(name, decode_value(msg.param_value, spec.type))
        except ValueError as exc:
            self.reject("bad_param_value", str(exc))
            self._send(self._param_value(name), peer)
            return
        self._send(self._param_value(name))  # PX4 announces a change on every link

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter (ValueError with the reason if it is unknown or not allowed)."""
        reason = self.params.check(name, value) or self._param_rule(name, value)
        if reason is not None:
            raise ValueError(reason)
        self.params.set(name, value)
        self._refresh_derived()

    def _param_rule(self, name: str, value: float) -> str | None:
        if name == "SIM_CTRL_DT":
            try:
                physics_steps(value, self.config.vehicle)
            except ValueError as exc:
                return str(exc)
        return None

    # ---- missions -----------------------------------------------------------------------------
    def _mission_replies(self, replies) -> None:
        for msg, peer in replies:
            self._send(msg, peer)
        if self.missions.changed:
            self.missions.changed = False
            self.mission_state = mavlink.MISSION_STATE_NOT_STARTED if self.missions.plan else mavlink.MISSION_STATE_NO_MISSION
            self._set_mission_seq(0)
            if self.mode is Mode.AUTO_MISSION:
                if self.missions.plan:
                    self.mission_state = mavlink.MISSION_STATE_ACTIVE
                    self._start_mission_item()
                else:
                    self._set_mode(Mode.AUTO_LOITER)

    def _on_mission_set_current(self, msg, peer: Peer, wall_s: float) -> None:
        if not 0 <= msg.seq < len(self.missions.plan):
            self.reject("bad_mission_seq", f"MISSION_SET_CURRENT {msg.seq} of {len(self.missions.plan)}")
            return
        self._set_mission_seq(msg.seq)

    def _set_mission_seq(self, seq: int) -> None:
        self.mission_seq = seq
        if self.mode is Mode.AUTO_MISSION:
            self._start_mission_item()
        self._send(self._mission_current())

    def _start_mission_item(self) -> None:
        self.mission_phase = "go"
        self.mission_hold_until_s = math.nan
        if self.mission_seq == 0:
            self.cruise_m_s = math.nan
        self.hold_ned_m = frames.enu_to_ned(self.state[S.POS])

    def _mission_current(self):
        plan = self.missions.plan
        total = len(plan) if plan else messages.UINT16_MAX
        mode = 1 if self.mode is Mode.AUTO_MISSION else 2
        return mavlink.MAVLink_mission_current_message(self.mission_seq, total, self.mission_state, mode)

    def _mission_item_done(self) -> None:
        self._send(mavlink.MAVLink_mission_item_reached_message(self.mission_seq))
        if self.mission_seq + 1 < len(self.missions.plan):
            self.mission_seq += 1
            self._start_mission_item()
        else:
            self.mission_state = mavlink.MISSION_STATE_COMPLETE
            self.mission_phase = "done"
            self.hold_ned_m = frames.enu_to_ned(self.state[S.POS])
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Mission finished, loitering")
        self._send(self._mission_current())

    # ---- setpoints ----------------------------------------------------------------------------
    def _on_setpoint(self, msg, peer: Peer, wall_s: float) -> None:
        mtype = msg.get_type()
        try:
            if mtype == "SET_POSITION_TARGET_LOCAL_NED":
                sp = decode_position_target_local(msg, self.state)
            elif mtype == "SET_POSITION_TARGET_GLOBAL_INT":
                sp = decode_position_target_global(msg, self.origin, self.home_ned_m)
            elif mtype == "SET_ATTITUDE_TARGET":
                sp = decode_attitude_target(msg, self.last_thrust)
            else:
                sp = decode_actuator_control_target(msg)
        except BadSetpoint as exc:
            self.reject(exc.kind, f"{mtype}: {exc}")
            return
        self.offboard_sp = sp
        self.last_setpoint_s = self.t_s
        if math.isfinite(sp.thrust):
            self.last_thrust = sp.thrust
        if self.lockstep_active:
            self.step_control_period()

    # ---- time sync, ping ----------------------------------------------------------------------
    def _on_timesync(self, msg, peer: Peer, wall_s: float) -> None:
        if msg.tc1 == 0:  # a request: answer with our clock (ns), echo theirs
            self._send(mavlink.MAVLink_timesync_message(self.t_us * 1000, msg.ts1), peer)

    def _on_ping(self, msg, peer: Peer, wall_s: float) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request, not an answer to us
            self._send(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()), peer)

    # ---- the control step -------------------------------------------------------------------------
    def _control_step(self) -> None:
        """Once per control period: failsafes, land detector, auto-disarm, mode logic, command."""
        self._refresh_derived()
        t = self.t_s
        if self.mode is Mode.OFFBOARD and t - self.last_setpoint_s > self.params["COM_OF_LOSS_T"]:
            self._failsafe_offboard_lost()
        self._update_landed()
        if self.state[S.CRASHED] > 0.5 and not self.crash_reported:
            self.crash_reported = True
            self.statustext(mavlink.MAV_SEVERITY_EMERGENCY, "Crash detected")
        if self.armed and self.landed:
            disarm_land = self.params["COM_DISARM_LAND"]
            disarm_prflt = self.params["COM_DISARM_PRFLT"]
            if self.has_taken_off and disarm_land > 0 and self._landed_timer_s >= disarm_land:
                self.disarm(reason="auto-disarm after landing")
            elif not self.has_taken_off and disarm_prflt > 0 and t - self.armed_at_s >= disarm_prflt:
                self.disarm(reason="auto-disarm: no takeoff")
        self.level, self.command = self._compute_command()
        mc = self._mission_current()
        key = (mc.seq, mc.total, mc.mission_state, mc.mission_mode)
        if key != self._last_mission_current:
            self._last_mission_current = key
            self._send(mc)

    def _on_ground(self) -> bool:
        return self.state[S.POS][2] < GROUND_ALT_M and float(np.linalg.norm(self.state[S.VEL])) < GROUND_SPEED_M_S

    def _update_landed(self) -> None:
        dt = self.control_period_s
        on_ground = self._on_ground()
        if not self.armed:
            self.landed = on_ground
            self._landed_timer_s = 0.0
            return
        if self.landed:
            if self.state[S.POS][2] > LIFTOFF_ALT_M:
                self.landed = False
                self.has_taken_off = True
                self._landed_timer_s = 0.0
            else:
                self._landed_timer_s += dt
            return
        self._landed_timer_s = self._landed_timer_s + dt if on_ground else 0.0
        if self._landed_timer_s >= LANDED_HOLD_S:
            self.landed = True
            self._landed_timer_s = 0.0
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Landing detected")

    def landed_state(self) -> int:
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self.mode is Mode.AUTO_TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        landing = (
            self.mode is Mode.AUTO_LAND
            or (self.mode is Mode.AUTO_RTL and self.rtl_phase == "land")
            or (self.mode is Mode.AUTO_MISSION and self.mission_phase == "land")
        )
        return mavlink.MAV_LANDED_STATE_LANDING if landing and self.armed else mavlink.MAV_LANDED_STATE_IN_AIR

    def _yaw_enu(self) -> float:
        return float(frames.euler_from_quat(self.state[S.QUAT])[2])

    def _compute_command(self) -> tuple[str, np.ndarray]:
        if not self.armed or self.terminated:
            return "motors", np.zeros(C.SIZE)
        g = self.gains
        if self.mode is Mode.OFFBOARD and self.offboard_sp is not None:
            sp = self.offboard_sp
            if sp.kind == "motors":
                return "motors", sp.motors.copy()
            if sp.kind == "rates":
                return "ctbr", ctbr_command(sp.thrust, sp.rates_flu_rad_s)
            if sp.kind == "attitude":
                yaw_ff = float(sp.rates_flu_rad_s[2])
                return "ctbr", pc.attitude_command(self.state, sp.q_enu_flu, sp.thrust, yaw_ff, g)
            return "ctbr", self._position_control(sp.position)
        if self.mode in (Mode.MANUAL, Mode.STABILIZED):  # centred sticks: level, hover throttle
            q_sp = pc.yaw_quaternion(self.hold_yaw_enu)
            return "ctbr", pc.attitude_command(self.state, q_sp, g.thr_hover, 0.0, g)
        if self.mode is Mode.ACRO:
            return "ctbr", ctbr_command(g.thr_hover, np.zeros(3))
        sp = self._mode_setpoint()
        if sp is None:  # on the ground with nothing to climb to: idle
            self.pc_memory = pc.Memory()
            return "ctbr", ctbr_command(g.thr_min, np.zeros(3))
        return "ctbr", self._position_control(sp)

    def _position_control(self, sp: pc.Setpoint) -> np.ndarray:
        if self.landed:  # no integrator wind-up against the ground
            m = self.pc_memory
            self.pc_memory = pc.Memory(np.zeros(3), m.previous_velocity_enu_m_s, m.previous_velocity_setpoint_enu_m_s)
        cmd, self.pc_memory = pc.control(self.state, sp, self.gains, self.pc_memory, self.control_period_s)
        return cmd

    # ---- what each mode flies -----------------------------------------------------------------
    def _hold(self, p_ned: np.ndarray, **limits) -> pc.Setpoint:
        return pc.Setpoint(position_enu_m=tuple(frames.ned_to_enu(p_ned)), yaw_rad=self.hold_yaw_enu, **limits)

    def _alt_above_home(self) -> float:
        return float(self.home_ned_m[2] - frames.enu_to_ned(self.state[S.POS])[2])

    def _descend(self, xy_ned: np.ndarray) -> pc.Setpoint:
        """Land at xy: PX4's descent, fast above MPC_LAND_ALT1, MPC_LAND_SPEED below MPC_LAND_ALT2."""
        p = self.params
        alt = max(float(self.state[S.POS][2]), 0.0)
        fast, slow = p["MPC_Z_VEL_MAX_DN"], p["MPC_LAND_SPEED"]
        a1, a2 = p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]
        if alt >= a1:
            speed = fast
        elif alt <= a2 or a1 <= a2:
            speed = slow
        else:
            speed = slow + (fast - slow) * (alt - a2) / (a1 - a2)
        xy_enu = frames.ned_to_enu(np.array([xy_ned[0], xy_ned[1], 0.0]))
        return pc.Setpoint(
            position_enu_m=(xy_enu[0], xy_enu[1], math.nan), velocity_enu_m_s=(math.nan, math.nan, -speed),
            yaw_rad=self.hold_yaw_enu, z_speed_dn_max_m_s=max(fast, slow),
        )  # fmt: skip

    def _go(self, target_ned: np.ndarray, speed: float = math.nan) -> pc.Setpoint:
        return self._hold(target_ned, xy_speed_max_m_s=speed)

    def _near(self, target_ned: np.ndarray, xy_radius: float, z_radius: float) -> bool:
        here = frames.enu_to_ned(self.state[S.POS])
        return bool(np.hypot(*(here[:2] - target_ned[:2])) <= xy_radius and abs(here[2] - target_ned[2]) <= z_radius)

    def _mode_setpoint(self) -> pc.Setpoint | None:
        """The position-controller setpoint of the current mode; None means idle on the ground."""
        p = self.params
        mode = self.mode
        here = frames.enu_to_ned(self.state[S.POS])
        if mode in (Mode.POSCTL, Mode.AUTO_LOITER):
            return None if self.landed else self._hold(self.hold_ned_m)
        if mode is Mode.ALTCTL:
            if self.landed:
                return None
            z = frames.ned_to_enu(self.hold_ned_m)[2]
            return pc.Setpoint(position_enu_m=(math.nan, math.nan, z), acceleration_enu_m_s2=(0.0, 0.0, 0.0), yaw_rad=self.hold_yaw_enu)
        if mode is Mode.AUTO_TAKEOFF:
            target = self.target_ned_m
            if abs(here[2] - target[2]) < TAKEOFF_DONE_M and abs(self.state[S.VEL][2]) < 0.3:
                self.statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")
                self._set_mode(Mode.AUTO_LOITER)
                self.hold_ned_m = target.copy()
                return self._hold(target)
            return self._hold(target, z_speed_up_max_m_s=p["MPC_TKO_SPEED"])
        if mode is Mode.AUTO_LAND:
            return self._land_at(self.target_ned_m)
        if mode is Mode.AUTO_RTL:
            return self._rtl()
        if mode is Mode.AUTO_MISSION:
            return self._mission_setpoint()
        return None

    def _land_at(self, target_ned: np.ndarray) -> pc.Setpoint | None:
        if self.landed:
            return None
        here = frames.enu_to_ned(self.state[S.POS])
        if self.land_xy_pending:
            if np.hypot(*(here[:2] - target_ned[:2])) > 1.0:
                return self._go(np.array([target_ned[0], target_ned[1], here[2]]), self.params["MPC_XY_CRUISE"])
            self.land_xy_pending = False
        return self._descend(target_ned)

    def _rtl(self) -> pc.Setpoint | None:
        if self.landed:
            return None
        p = self.params
        here = frames.enu_to_ned(self.state[S.POS])
        home = self.home_ned_m
        if self.rtl_phase == "climb":  # straight up from where the return started
            target = np.array([self.hold_ned_m[0], self.hold_ned_m[1], min(self.hold_ned_m[2], home[2] - p["RTL_RETURN_ALT"])])
            if here[2] <= target[2] + 0.5:
                self.rtl_phase = "return"
                self.hold_ned_m = np.array([home[0], home[1], target[2]])
            return self._hold(target)
        if self.rtl_phase == "return":
            target = self.hold_ned_m
            if self._near(target, 1.0, 1.0) and np.linalg.norm(self.state[S.VEL]) < 1.0:
                self.rtl_phase = "descend"
            return self._go(target, p["MPC_XY_CRUISE"])
        if self.rtl_phase == "descend":
            target = np.array([home[0], home[1], max(self.hold_ned_m[2], home[2] - p["RTL_DESCEND_ALT"])])
            if here[2] >= target[2] - 0.5:
                self.rtl_phase = "land"
            return self._hold(target)
        return self._descend(home)

    def _mission_setpoint(self) -> pc.Setpoint | None:
        plan = self.missions.plan
        p = self.params
        if not plan or self.mission_phase == "done":
            return None if self.landed else self._hold(self.hold_ned_m)
        item = plan[self.mission_seq]
        here = frames.enu_to_ned(self.state[S.POS])
        speed = self.cruise_m_s if math.isfinite(self.cruise_m_s) else p["MPC_XY_CRUISE"]
        if item.command == msn.DO_CHANGE_SPEED:
            if item.param2 > 0:
                self.cruise_m_s = float(item.param2)
            self._mission_item_done()
            return self._mission_setpoint() if self.mission_phase != "done" else self._hold(self.hold_ned_m)
        if item.command == msn.NAV_RETURN_TO_LAUNCH:
            if self.mission_phase == "go":
                self.mission_phase, self.rtl_phase = "rtl", "climb"
                self.hold_ned_m = here.copy()
            sp = self._rtl()
            if sp is None and self.landed:
                self._mission_item_done()
            return sp
        target = msn.item_target_ned(item, self.origin, self.home_ned_m, here)
        if self.landed and self.mission_phase == "go" and item.command != msn.NAV_LAND:
            # PX4 takes off first when a mission starts on the ground
            climb_to = min(target[2], self.home_ned_m[2] - p["MIS_TAKEOFF_ALT"])
            self.mission_phase = "takeoff"
            self.target_ned_m = np.array([here[0], here[1], climb_to])
        if self.mission_phase == "takeoff":
            if here[2] <= self.target_ned_m[2] + p["NAV_MC_ALT_RAD"]:
                self.mission_phase = "go"
            else:
                return self._hold(self.target_ned_m, z_speed_up_max_m_s=p["MPC_TKO_SPEED"])
        if item.command == msn.NAV_TAKEOFF:
            target = np.array([self.hold_ned_m[0], self.hold_ned_m[1], target[2]])
            if abs(here[2] - target[2]) <= p["NAV_MC_ALT_RAD"]:
                self._mission_item_done()
            return self._hold(target, z_speed_up_max_m_s=p["MPC_TKO_SPEED"])
        if item.command == msn.NAV_LAND:
            if self.mission_phase == "go":
                self.mission_phase = "land"
                self.target_ned_m = target
                self.land_xy_pending = not (item.x == 0 and item.y == 0)
            if self.landed:
                self._mission_item_done()
                return None
            return self._land_at(self.target_ned_m)
        # waypoints and loiters: fly there at cruise speed, then hold param1 seconds
        radius = item.param2 if item.command == msn.NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 > 0 else p["NAV_ACC_RAD"]
        if item.command == msn.NAV_WAYPOINT and math.isfinite(item.param4):
            self.hold_yaw_enu = yaw_ned_to_enu(math.radians(item.param4))
        if self.mission_phase == "go" and self._near(target, radius, p["NAV_MC_ALT_RAD"]):
            self.mission_phase = "hold"
            hold = item.param1 if item.command in (msn.NAV_WAYPOINT, msn.NAV_LOITER_TIME) else math.inf
            self.mission_hold_until_s = self.t_s + (hold if math.isfinite(hold) else math.inf)
        if self.mission_phase == "hold" and self.t_s >= self.mission_hold_until_s:
            self._mission_item_done()
            if self.mission_phase == "done":
                return self._hold(target)
            return self._mission_setpoint()
        return self._go(target, speed)

    # ---- telemetry ------------------------------------------------------------------------------
    def truth(self) -> messages.Truth:
        if self._truth is None:
            v = self.vehicle_params
            self._truth = messages.truth_ned_frd(self.t_us, self.state, self.accel_enu_m_s2, v.gravity_m_s2, v.max_rotor_speed_rad_s)
        return self._truth

    def _home_position(self):
        return messages.home_position(self.t_us, self.origin, self.home_ned_m)

    def _message_builders(self) -> dict[int, Callable[[], Any]]:
        m = mavlink
        healthy = lambda: not (self.terminated or self.state[S.CRASHED] > 0.5) and self.prearm_failure() is None  # noqa: E731
        return {
            m.MAVLINK_MSG_ID_HEARTBEAT: lambda: messages.heartbeat(self.mode, self.armed),
            m.MAVLINK_MSG_ID_SYS_STATUS: lambda: messages.sys_status(
                healthy(), self.battery_spec, self.battery, self.load_permille, sum(self.bad_input.values())),
            m.MAVLINK_MSG_ID_SYSTEM_TIME: lambda: messages.system_time(self.config.unix_start_us + self.t_us, self.t_us),
            m.MAVLINK_MSG_ID_GPS_RAW_INT: lambda: messages.gps_raw_int(self.truth(), self.origin),
            m.MAVLINK_MSG_ID_ATTITUDE: lambda: messages.attitude(self.truth()),
            m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: lambda: messages.attitude_quaternion(self.truth()),
            m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda: messages.local_position_ned(self.truth()),
            m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: lambda: messages.global_position_int(self.truth(), self.origin, self.home_ned_m[2]),
            m.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: lambda: messages.servo_output_raw(self.truth(), self.armed),
            m.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            m.MAVLINK_MSG_ID_VFR_HUD: lambda: messages.vfr_hud(self.truth(), self.origin, self.command[C.THRUST] if self.level == "ctbr" else 0.0),
            m.MAVLINK_MSG_ID_HIGHRES_IMU: lambda: messages.highres_imu(self.truth(), self.origin),
            m.MAVLINK_MSG_ID_TIMESYNC: lambda: messages.timesync_request(self.t_us),
            m.MAVLINK_MSG_ID_BATTERY_STATUS: lambda: messages.battery_status(self.battery_spec, self.battery),
            m.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda: messages.extended_sys_state(self.landed_state()),
            m.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: lambda: messages.actuator_output_status(self.truth()),
            m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda: messages.autopilot_version(self.sysid),
        }  # fmt: skip

    def _send_due_streams(self) -> None:
        """Every stream whose time has come, in ascending message id (a lockstep step's telemetry)."""
        t = self.t_us
        for msg_id, s in self._stream_order:
            if s.interval_us <= 0 or t < s.next_due_us:
                continue
            self._send(self._builders[msg_id]())
            s.next_due_us += s.interval_us
            if s.next_due_us <= t:  # behind (a slow stream after a pause, or faster than physics)
                s.next_due_us = t + s.interval_us if s.interval_us > self.physics_dt_s * 1e6 else t + 1

    def summary(self) -> str:
        """One line on what was dropped, for the log at exit."""
        if not self.bad_input:
            return f"sysid {self.sysid}: no bad input"
        counts = ", ".join(f"{k} {v}" for k, v in sorted(self.bad_input.items()))
        return f"sysid {self.sysid}: bad input dropped: {counts}"


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


def _bad_data_kind(msg) -> str:
    """The bad-input counter for pymavlink's MAVLink_bad_data reasons."""
    reason = str(getattr(msg, "reason", "")).lower()
    if "crc" in reason:
        return "bad_crc"
    if "prefix" in reason:
        return "bad_prefix"
    if "length" in reason:
        return "bad_length"
    if "incompat" in reason or "signature" in reason:
        return "bad_header"
    if reason == "mavlink1":
        return "mavlink1"
    if reason == "truncated":
        return "truncated"
    return "bad_payload"
