"""A minimal PX4 API client for checking arsquad's physics under real PX4 (the tests' and the
benchmark's flight: armable, arm, AUTO.TAKEOFF, AUTO.LOITER hold, AUTO.LAND, disarmed).

Times are PX4's (time_boot_ms: simulated time in lockstep); every wait is bounded in wall time.
Not a pilot: `arsquad fly` (bridge.pilot) flies policies; this only drives PX4's own modes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink's mavutil is imported

from pymavlink import mavutil  # noqa: E402

PREARM_CHECK = 0x10000000  # SYS_STATUS health bit: PX4's pre-arm checks pass
PX4_MAIN_AUTO = 4
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_LAND = 2, 3, 6
LANDED_ON_GROUND = 1
# ESTIMATOR_STATUS flags of a full solution: attitude, horizontal and vertical velocity,
# horizontal position (relative and absolute), vertical position (absolute)
EKF_SOLUTION = 0x1 | 0x2 | 0x4 | 0x8 | 0x10 | 0x20


class Px4Api:
    """pymavlink on PX4's API link (udpin 127.0.0.1:14540+N), as an offboard computer."""

    def __init__(self, api_port: int, sysid: int = 245, compid: int = 190) -> None:
        self.url = f"udpin:127.0.0.1:{api_port}"
        self.sysid, self.compid = sysid, compid
        self.conn = None
        self.last: dict[str, object] = {}

    def open(self, timeout_s: float) -> None:
        self.conn = mavutil.mavlink_connection(self.url, source_system=self.sysid, source_component=self.compid)
        if self.conn.wait_heartbeat(timeout=timeout_s) is None:
            raise TimeoutError(f"no PX4 heartbeat on {self.url} within {timeout_s} s")
        # the EKF's solution flags at 2 Hz (PX4 answers with an ACK, read by later waits)
        self.conn.mav.command_long_send(
            self.conn.target_system, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavutil.mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS, 500_000, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    # -- reading
    def poll(self, timeout_s: float = 0.2):
        """One message (or None), remembered by type."""
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is not None and (m.get_type() != "HEARTBEAT" or m.get_srcComponent() == 1):
            self.last[m.get_type()] = m
        return m

    def wait(self, predicate, timeout_s: float, what: str):
        """Read until predicate(message) holds; TimeoutError naming `what` after timeout_s wall."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.poll()
            if m is not None and predicate(m):
                return m
        raise TimeoutError(f"PX4: {what} not within {timeout_s} s")

    @property
    def time_s(self) -> float:
        """PX4's time of the latest LOCAL_POSITION_NED (s since boot)."""
        m = self.last.get("LOCAL_POSITION_NED")
        return m.time_boot_ms / 1000.0 if m is not None else math.nan

    def mode(self) -> tuple[int, int, bool]:
        """(main mode, sub mode, armed) of the latest HEARTBEAT."""
        hb = self.last.get("HEARTBEAT")
        if hb is None:
            return 0, 0, False
        return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF, bool(hb.base_mode & 128)

    # -- commands
    def command(self, command: int, *params: float, timeout_s: float = 10.0) -> int:
        """COMMAND_LONG, returns the COMMAND_ACK result."""
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.conn.target_system, 1, command, 0, *p)
        ack = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, timeout_s, f"ack of command {command}")
        return ack.result

    def set_mode(self, main: int, sub: int = 0) -> int:
        return self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, main, sub)

    def wait_armable(self, timeout_s: float) -> None:
        self.wait(lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & PREARM_CHECK, timeout_s, "pre-arm checks")

    def arm(self) -> int:
        return self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def takeoff(self) -> int:
        """MAV_CMD_NAV_TAKEOFF with PX4's defaults (altitude MIS_TAKEOFF_ALT)."""
        nan = math.nan
        return self.command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan)

    def position_ned_m(self) -> tuple[float, float, float]:
        m = self.last.get("LOCAL_POSITION_NED")
        return (m.x, m.y, m.z) if m is not None else (math.nan,) * 3

    def wait_disarmed(self, timeout_s: float) -> None:
        self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and not m.base_mode & 128, timeout_s, "disarmed")


@dataclasses.dataclass
class FlightReport:
    """Wall seconds since `t0_wall` of each milestone, and the hold's figures (PX4's estimate)."""

    armable_wall_s: float = math.nan
    ekf_flags: int = 0  # ESTIMATOR_STATUS flags when armable (0: none received)
    armed_wall_s: float = math.nan
    climbed_wall_s: float = math.nan  # reached `climb_to_m`
    hold_start_ned_m: tuple = ()
    hold_max_deviation_m: float = math.nan
    hold_sim_s: float = 0.0
    landed_wall_s: float = math.nan
    disarmed_wall_s: float = math.nan
    sim_time_s: float = math.nan  # PX4's clock at the end


def fly_takeoff_hold_land(
    api: Px4Api, t0_wall: float, hold_s: float = 10.0, climb_to_m: float = math.nan, settle_s: float = 5.0, timeout_s: float = 120.0
) -> FlightReport:
    """Arm, AUTO.TAKEOFF, wait for AUTO.LOITER (Hold) and `settle_s` more (PX4 enters Hold a few
    decimetres below the takeoff altitude and climbs the rest in it), record the largest
    distance from where it settled over `hold_s` of PX4 time, AUTO.LAND, wait for the disarm.
    `climb_to_m`: also note when the altitude first passed it. Bounded by `timeout_s` wall each."""
    r = FlightReport()
    wall = lambda: time.monotonic() - t0_wall  # noqa: E731
    api.wait_armable(timeout_s)
    r.armable_wall_s = wall()
    status = api.last.get("ESTIMATOR_STATUS")
    r.ekf_flags = status.flags if status is not None else 0
    if api.arm() != 0:
        raise RuntimeError("PX4 refused to arm")
    r.armed_wall_s = wall()
    if api.takeoff() != 0:
        raise RuntimeError("PX4 refused the takeoff")

    def climbed(m) -> None:
        if m.get_type() == "LOCAL_POSITION_NED" and math.isnan(r.climbed_wall_s) and -m.z >= climb_to_m:
            r.climbed_wall_s = wall()

    def in_mode(sub_mode: int):
        return lambda m: climbed(m) or api.mode()[:2] == (PX4_MAIN_AUTO, sub_mode)

    api.wait(in_mode(PX4_SUB_TAKEOFF), timeout_s, "AUTO.TAKEOFF")
    api.wait(in_mode(PX4_SUB_LOITER), timeout_s, "AUTO.LOITER after the takeoff")
    settled_at = api.time_s + settle_s
    api.wait(lambda m: climbed(m) or api.time_s >= settled_at, timeout_s, "settling in Hold")
    start = api.position_ned_m()
    r.hold_start_ned_m, r.hold_max_deviation_m, t_start = start, 0.0, api.time_s

    def holding(m) -> bool:
        climbed(m)
        if m.get_type() == "LOCAL_POSITION_NED":
            r.hold_max_deviation_m = max(r.hold_max_deviation_m, math.dist(start, (m.x, m.y, m.z)))
        return api.time_s - t_start >= hold_s

    api.wait(holding, timeout_s, f"{hold_s} s of Hold")
    r.hold_sim_s = api.time_s - t_start
    if api.set_mode(PX4_MAIN_AUTO, PX4_SUB_LAND) != 0:
        raise RuntimeError("PX4 refused AUTO.LAND")
    api.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == LANDED_ON_GROUND, timeout_s, "landed")
    r.landed_wall_s = wall()
    api.wait_disarmed(timeout_s)
    r.disarmed_wall_s = wall()
    r.sim_time_s = api.time_s
    return r
