"""The ground side of an ArduCopter SITL flight, for tests and tools/bench_sitl.py: a pymavlink
client on ArduCopter's TCP port that runs the GUIDED sequence of
shared/autopilots/ardupilot/README.md (streams, pre-arm health, GUIDED, arm, NAV_TAKEOFF, LAND).
Every wait is bounded in wall time and fails saying what it waited for and what it last saw."""

from __future__ import annotations

import os
import time

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: ArduCopter speaks MAVLink 2

from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink
COPTER_MODES = {"STABILIZE": 0, "GUIDED": 4, "LAND": 9}
STREAMS_HZ = {
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20,
    mav.MAVLINK_MSG_ID_ATTITUDE: 20,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 2,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 2,
    mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 2,
}


class ArduCopterClient:
    """One MAVLink 2 link (sysid 250, compid 190) to ArduCopter's SERIAL0 on tcp:127.0.0.1:port;
    keeps the last message of each type in `last` and the STATUSTEXTs in `texts`."""

    def __init__(self, port: int, connect_timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                self.link = mavutil.mavlink_connection(
                    f"tcp:127.0.0.1:{port}", source_system=250, source_component=190, autoreconnect=False, retries=0
                )
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.last: dict = {}
        self.texts: list[str] = []
        self.acks: dict[int, int] = {}

    def close(self) -> None:
        self.link.close()

    def pump(self, wall_s: float) -> None:
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            msg = self.link.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            kind = msg.get_type()
            self.last[kind] = msg
            if kind == "STATUSTEXT":
                self.texts.append(msg.text)
            elif kind == "COMMAND_ACK":
                self.acks[msg.command] = msg.result

    def wait(self, predicate, timeout_s: float, what: str) -> float:
        """Pump until predicate() holds; the wall seconds it took. AssertionError on timeout."""
        start = time.monotonic()
        while not predicate():
            if time.monotonic() - start > timeout_s:
                seen = {k: str(v) for k, v in self.last.items() if k in ("HEARTBEAT", "LOCAL_POSITION_NED", "EKF_STATUS_REPORT")}
                raise AssertionError(f"no {what} within {timeout_s} s wall; last: {seen}; texts: {self.texts[-8:]}")
            self.pump(0.05)
        return time.monotonic() - start

    def command(self, command: int, *params: float, timeout_s: float = 10.0) -> None:
        """COMMAND_LONG to the autopilot; waits for its ACK and asserts ACCEPTED."""
        self.acks.pop(command, None)
        p = list(params) + [0.0] * (7 - len(params))
        self.link.mav.command_long_send(1, 1, command, 0, *p)
        self.wait(lambda: command in self.acks, timeout_s, f"COMMAND_ACK for command {command}")
        assert self.acks[command] == mav.MAV_RESULT_ACCEPTED, f"command {command} answered {self.acks[command]}"

    def request_streams(self) -> None:
        for msg_id, hz in STREAMS_HZ.items():
            self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def prearm_ok(self) -> bool:
        """GPS 3D fix, EKF absolute horizontal position (not constant-position mode), pre-arm healthy."""
        gps, ekf, sys = (self.last.get(k) for k in ("GPS_RAW_INT", "EKF_STATUS_REPORT", "SYS_STATUS"))
        return bool(
            gps is not None and gps.fix_type >= 3
            and ekf is not None and ekf.flags & mav.EKF_PRED_POS_HORIZ_ABS and not ekf.flags & mav.EKF_CONST_POS_MODE
            and sys is not None and sys.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
        )  # fmt: skip

    def set_mode(self, name: str) -> None:
        self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODES[name])
        self.wait(lambda: self.mode() == COPTER_MODES[name], 10.0, f"HEARTBEAT in mode {name}")

    def mode(self) -> int | None:
        hb = self.last.get("HEARTBEAT")
        return None if hb is None else hb.custom_mode

    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    def arm(self) -> None:
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.wait(self.armed, 10.0, "armed HEARTBEAT")

    def takeoff(self, altitude_m: float) -> None:
        self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m)

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET; waits for ArduCopter's PARAM_VALUE echo with the new value."""
        self.last.pop("PARAM_VALUE", None)
        self.link.mav.param_set_send(1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32)

        def echoed() -> bool:
            p = self.last.get("PARAM_VALUE")
            return p is not None and p.param_id == name and p.param_value == value

        self.wait(echoed, 10.0, f"PARAM_VALUE {name} = {value}")

    def attitude_target(self, thrust: float, rates_frd_rad_s=(0.0, 0.0, 0.0)) -> None:
        """SET_ATTITUDE_TARGET with body rates and thrust, the attitude ignored (type_mask 128)."""
        self.link.mav.set_attitude_target_send(0, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], *rates_frd_rad_s, thrust)

    def local_ned(self):
        """(time s since boot, x, y, z) of the last LOCAL_POSITION_NED, or None."""
        p = self.last.get("LOCAL_POSITION_NED")
        return None if p is None else (p.time_boot_ms / 1000.0, p.x, p.y, p.z)
