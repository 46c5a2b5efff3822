"""Commands (COMMAND_LONG, COMMAND_INT, the legacy SET_MODE): each checked, run by the unit it
belongs to, and answered with exactly one COMMAND_ACK addressed to its sender; messages it
asks for follow the ACK to the same peer. Unknown commands: UNSUPPORTED. Parameters that are
not finite or out of range: DENIED (and counted as bad input)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from bridge import messages
from bridge.modes import Mode, mode_from_set_mode_params

if TYPE_CHECKING:
    from bridge.autopilot.vehicle import Vehicle

FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 that skips the checks (arming) or landed test


def _whole(x: float) -> bool:
    return math.isfinite(x) and x == int(x)


class CommandReceiver:
    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.handlers = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mavlink.MAV_CMD_DO_SET_MODE: self._set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._land,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p: vehicle.commander.set_mode(Mode.AUTO_RTL),
            mavlink.MAV_CMD_DO_FLIGHTTERMINATION: self._terminate,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._request_capabilities,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
            mavlink.MAV_CMD_GET_HOME_POSITION: lambda p: (mavlink.MAV_RESULT_ACCEPTED, [vehicle.telemetry.home_position()]),
            mavlink.MAV_CMD_MISSION_START: self._mission_start,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_mission_current,
        }

    # ---- the three ways a command arrives --------------------------------------------------------
    def on_command_long(self, msg, peer, wall_s: float) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self.run(msg, msg.command, params, peer)

    def on_command_int(self, msg, peer, wall_s: float) -> None:
        # x, y carry latitude/longitude in degE7 (INT32_MAX: not given, like NaN)
        x = math.nan if msg.x == messages.INT32_MAX else msg.x * 1e-7
        y = math.nan if msg.y == messages.INT32_MAX else msg.y * 1e-7
        self.run(msg, msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z), peer)

    def on_set_mode(self, msg, peer, wall_s: float) -> None:
        """Legacy SET_MODE: handled as DO_SET_MODE, acknowledged as PX4 does (COMMAND_ACK 176)."""
        main = (msg.custom_mode >> 16) & 0xFF
        sub = (msg.custom_mode >> 24) & 0xFF
        self.run(msg, mavlink.MAV_CMD_DO_SET_MODE, (msg.base_mode, main, sub, 0, 0, 0, 0), peer)

    def run(self, msg, command: int, p: tuple, peer) -> None:
        """Run one command and send exactly one COMMAND_ACK, addressed to its sender."""
        v = self.v
        handler = self.handlers.get(command)
        after: list = []
        if handler is None:
            result = mavlink.MAV_RESULT_UNSUPPORTED
            v.ignored[f"command {command}"] += 1
        else:
            out = handler(p)
            result, after = (out, []) if isinstance(out, int) else out
            if result == mavlink.MAV_RESULT_DENIED:
                v.reject("bad_command_param", f"command {command} params {p}")
        v.send(messages.command_ack(command, result, msg.get_srcSystem(), msg.get_srcComponent()), peer)
        for reply in after:  # the requested messages go out after the ACK
            v.send(reply, peer)

    # ---- commander -------------------------------------------------------------------------------
    def _arm_disarm(self, p) -> int:
        if p[0] not in (0.0, 1.0):
            return mavlink.MAV_RESULT_DENIED
        force = p[1] == FORCE_MAGIC  # NaN (MAVSDK's "not set") is no force
        c = self.v.commander
        return c.arm(force) if p[0] == 1.0 else c.disarm(force, "external command")

    def _set_mode(self, p) -> int:
        mode = mode_from_set_mode_params(p[0], p[1], p[2])
        if mode is None:
            return mavlink.MAV_RESULT_DENIED
        return self.v.commander.set_mode(mode)

    def _terminate(self, p) -> int:
        if not math.isfinite(p[0]):
            return mavlink.MAV_RESULT_DENIED
        if p[0] > 0.5:
            self.v.commander.terminate("flight termination command")
        return mavlink.MAV_RESULT_ACCEPTED

    # ---- navigator -------------------------------------------------------------------------------
    def _takeoff(self, p) -> int:
        # param7 altitude AMSL (NaN: MIS_TAKEOFF_ALT above home), param4 yaw deg (NaN: keep),
        # param5/6 latitude/longitude are ignored, as PX4 does for multicopters
        v = self.v
        alt, yaw = p[6], p[3]
        lo, hi = v.origin.alt_amsl_m - 1000.0, v.origin.alt_amsl_m + 10000.0
        if (not math.isnan(alt) and not (math.isfinite(alt) and lo <= alt <= hi)) or math.isinf(yaw):
            return mavlink.MAV_RESULT_DENIED
        if v.crashed or v.terminated:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        return v.navigator.takeoff.command(alt, yaw)

    def _land(self, p) -> int:
        lat, lon = p[4], p[5]
        if math.isinf(lat) or math.isinf(lon) or math.isinf(p[3]):
            return mavlink.MAV_RESULT_DENIED
        return self.v.navigator.land.command(lat, lon)

    def _mission_start(self, p) -> int:
        first = p[0]
        mission = self.v.navigator.mission
        if not mission.plan:
            return mavlink.MAV_RESULT_DENIED  # real PX4: nothing to start
        if math.isfinite(first) and first != 0:
            if not (first == int(first) and 0 <= first < len(mission.plan)):
                return mavlink.MAV_RESULT_DENIED
            mission.set_seq(int(first))
        return self.v.commander.set_mode(Mode.AUTO_MISSION)

    def _set_mission_current(self, p) -> int:
        seq = p[0]
        mission = self.v.navigator.mission
        if not (_whole(seq) and 0 <= seq < len(mission.plan)):
            return mavlink.MAV_RESULT_DENIED
        mission.set_seq(int(seq))
        return mavlink.MAV_RESULT_ACCEPTED

    # ---- telemetry -------------------------------------------------------------------------------
    def _request_message(self, p):
        if not _whole(p[0]):
            return mavlink.MAV_RESULT_DENIED
        msg = self.v.telemetry.build(int(p[0]))
        if msg is None:
            return mavlink.MAV_RESULT_DENIED
        return mavlink.MAV_RESULT_ACCEPTED, [msg]

    def _request_capabilities(self, p):
        if not math.isfinite(p[0]):
            return mavlink.MAV_RESULT_DENIED
        replies = [messages.autopilot_version(self.v.sysid)] if p[0] >= 0.5 else []
        return mavlink.MAV_RESULT_ACCEPTED, replies

    def _set_message_interval(self, p) -> int:
        msg_id, interval = p[0], p[1]
        if not (_whole(msg_id) and math.isfinite(interval)):
            return mavlink.MAV_RESULT_DENIED
        ok = self.v.telemetry.set_interval(int(msg_id), interval)
        return mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED

    def _get_message_interval(self, p):
        if not _whole(p[0]):
            return mavlink.MAV_RESULT_DENIED
        msg_id = int(p[0])
        return mavlink.MAV_RESULT_ACCEPTED, [messages.message_interval(msg_id, self.v.telemetry.interval_us(msg_id))]
