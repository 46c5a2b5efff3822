"""ArduCopter's flight sequence: the autopilot-specific part of a flight, driven over an
`AutopilotLink` (../shared/autopilots/ardupilot/README.md, "MAVLink sequence that worked").

By ArduCopter's rules: ask for the telemetry by SET_MESSAGE_INTERVAL (it streams little by
itself), wait for pre-arm health (a 3D GPS fix, the EKF's absolute horizontal position without
constant-position mode, SYS_STATUS's PREARM_CHECK bit: about 41 s of simulated time after boot),
GUIDED, arm, NAV_TAKEOFF to the task's start height, then SET_ATTITUDE_TARGET with body rates
(type_mask 128) in GUIDED; its thrust is a climb-rate demand unless GUID_OPTIONS bit 3 ("thrust as
thrust") is set, so the bit is set before the policy flies and the old value restored after.
At the end: LOITER (hold) or LAND, wait for touchdown and the auto-disarm. ArduCopter takes no
per-motor setpoints from MAVLink: `motors` policies are refused (identify.supported_controls).
"""

from __future__ import annotations

import enum

from pymavlink.dialects.v20 import ardupilotmega as apm  # EKF_STATUS_REPORT is ArduPilot's own
from pymavlink.dialects.v20 import common as mavlink

from bridge.pilot.link import AutopilotLink, ModeRefused, PilotError
from bridge.pilot.takeoff import wait_at_start

GUID_OPTIONS_THRUST = 1 << 3  # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, 0..1
READINESS_STREAMS_US = {  # what the pre-arm wait reads, at 2 Hz
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 500_000,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 500_000,
    apm.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 500_000,
}
EKF_POS_HORIZ_ABS = apm.EKF_PRED_POS_HORIZ_ABS
EKF_CONST_POS_MODE = apm.EKF_CONST_POS_MODE


class CopterMode(enum.IntEnum):
    """ArduCopter's flight modes (HEARTBEAT.custom_mode; DO_SET_MODE param2)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17

    @property
    def label(self) -> str:
        return self.name


def decode_copter_mode(custom_mode: int) -> CopterMode | None:
    try:
        return CopterMode(custom_mode)
    except ValueError:
        return None


def not_ready_reason(gps, ekf, sys_status) -> str | None:
    """Why ArduCopter cannot arm yet (from GPS_RAW_INT, EKF_STATUS_REPORT, SYS_STATUS; None
    where a message has not come), or None when it can (its README, step 3)."""
    if gps is None or gps.fix_type < 3:
        return "no 3D GPS fix"
    if ekf is None or not ekf.flags & EKF_POS_HORIZ_ABS or ekf.flags & EKF_CONST_POS_MODE:
        return "EKF has no absolute horizontal position"
    if sys_status is None or not sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK:
        return "pre-arm checks not passed"
    return None


def with_thrust_as_thrust(guid_options: int) -> int:
    """GUID_OPTIONS with bit 3 set, the other bits kept."""
    return int(guid_options) | GUID_OPTIONS_THRUST


class ArduCopterSequence:
    name = "ArduCopter"
    hover_thrust_param = "MOT_THST_HOVER"  # normalised hover thrust, learned in flight
    extra_streams_us = READINESS_STREAMS_US
    stream_before_switch = False  # no mode switch; setpoints before bit 3 would be climb rates

    def __init__(self, link: AutopilotLink) -> None:
        self.link = link
        link.decode_mode = decode_copter_mode
        link.param_bytewise = False  # ArduPilot sends integer parameters as plain float values
        self.saved_guid_options: float | None = None

    @property
    def mode(self) -> CopterMode | None:
        return self.link.mode

    def set_mode(self, mode: CopterMode, keep_alive=None, lockstep: bool = False) -> None:
        """DO_SET_MODE (custom), then the heartbeat must show the mode."""
        link = self.link
        result = link.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode),
                              keep_alive=keep_alive)  # fmt: skip
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise ModeRefused(f"ArduCopter refused mode {mode.label} (result {result})", result)
        link.wait_mode_shown(mode, keep_alive)

    def wait_ready(self, timeout_s: float) -> None:
        link = self.link
        why = [None]

        def ready():
            why[0] = not_ready_reason(link.latest.get("GPS_RAW_INT"), link.latest.get("EKF_STATUS_REPORT"),
                                      link.latest.get("SYS_STATUS"))  # fmt: skip
            return why[0] is None

        try:
            link.wait_for(ready, timeout_s, "pre-arm health")
        except PilotError:
            raise PilotError(f"ArduCopter not ready to arm after {timeout_s:g} s: {why[0]}") from None

    def arm_and_take_off(self, start_up_m: float, timeout_s: float) -> None:
        """GUIDED, arm, NAV_TAKEOFF to start_up_m (m above home) and a steady
        hold there; state() gives the latest state row from telemetry."""
        link = self.link
        self.set_mode(CopterMode.GUIDED)
        result = link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise PilotError(f"ArduCopter refused to arm (result {result})")
        # take off at once: ArduCopter disarms on the ground after DISARM_DELAY (10 s)
        result = link.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float(start_up_m))
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise PilotError(f"ArduCopter refused the takeoff (result {result})")

        wait_at_start(link, start_up_m, CopterMode.GUIDED, timeout_s)

    def start_offboard(self, keep_alive, lockstep: bool) -> None:
        """Thrust as thrust (GUID_OPTIONS bit 3; the old value kept to restore), still GUIDED:
        the setpoint stream itself switches GUIDED to attitude control."""
        link = self.link
        old = link.read_param("GUID_OPTIONS")
        if old is None:
            raise PilotError("ArduCopter did not answer for GUID_OPTIONS")
        self.saved_guid_options = old
        wanted = with_thrust_as_thrust(int(old))
        if wanted != int(old):
            if link.set_param("GUID_OPTIONS", wanted, mavlink.MAV_PARAM_TYPE_INT32) != wanted:  # its echo
                raise PilotError(f"ArduCopter did not take GUID_OPTIONS {wanted} (bit 3, thrust as thrust)")
        link.event(f"GUID_OPTIONS {int(old)} -> {wanted} (thrust as thrust)")
        if self.mode is not CopterMode.GUIDED:
            raise PilotError(f"ArduCopter left GUIDED before the policy (now {self.mode.label if self.mode else '?'})")

    def restore(self) -> None:
        """Put GUID_OPTIONS back as it was (once)."""
        if self.saved_guid_options is None:
            return
        old, self.saved_guid_options = int(self.saved_guid_options), None
        try:
            echoed = self.link.set_param("GUID_OPTIONS", old, mavlink.MAV_PARAM_TYPE_INT32)
        except PilotError:
            echoed = None
        if echoed == old:
            self.link.event(f"GUID_OPTIONS restored to {old}")
        else:
            self.link.event(f"GUID_OPTIONS not confirmed restored to {old}", "WARN")

    def left_offboard(self) -> str | None:
        if self.mode is not CopterMode.GUIDED:
            return f"ArduCopter left GUIDED (now {self.mode.label if self.mode else '?'})"
        return None

    def hand_back(self, tripped: bool, on_trip: str, land_after: bool, land_timeout_s: float) -> tuple[bool, bool]:
        """LOITER (or LAND after a trip with on_trip "land"), GUID_OPTIONS restored, then LAND
        and the auto-disarm unless not land_after; returns (landed, disarmed)."""
        link = self.link
        try:
            self.set_mode(CopterMode.LAND if (tripped and on_trip == "land") or land_after else CopterMode.LOITER)
        except ModeRefused as exc:
            link.event(f"hand-back failed: {exc}", "ERROR")
            return False, not link.armed
        except PilotError as exc:  # ACKed but not yet shown (heartbeats lost), or no ACK: go on
            link.event(f"hand-back: {exc}; going on", "WARN")
        finally:
            self.restore()
        if not land_after:
            return False, not link.armed
        try:
            link.wait_for(lambda: link.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, land_timeout_s, "touchdown")
            link.wait_for(lambda: not link.armed, 10.0, "auto-disarm")
        except PilotError as exc:
            link.event(str(exc), "ERROR")
            return link.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, not link.armed
        return True, True
