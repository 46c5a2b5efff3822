"""Commander (PX4's `commander`): arming and its checks, mode switches, failsafes, termination.

It owns the arming state and the flight mode; a mode switch it accepts is handed to the
navigator, which captures what the new mode holds on to. Refusals are PX4's: TEMPORARILY_REJECTED
with a STATUSTEXT saying why.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from bridge.modes import Mode

if TYPE_CHECKING:
    from bridge.autopilot.vehicle import Vehicle

MIN_ARM_BATTERY = 0.10
ARMABLE_MODES = set(Mode) - {Mode.AUTO_LAND, Mode.AUTO_RTL}
FAILSAFE_ACTIONS = {  # COM_OBL_RC_ACT
    0: Mode.POSCTL, 1: Mode.ALTCTL, 2: Mode.STABILIZED, 3: Mode.AUTO_RTL, 4: Mode.AUTO_LAND,
    5: Mode.AUTO_LOITER, 6: "terminate", 7: "disarm",
}  # fmt: skip


class Commander:
    """Arming state and flight mode of one vehicle."""

    def __init__(self, vehicle: Vehicle, start_mode: Mode) -> None:
        self.v = vehicle
        self.mode = start_mode
        # PX4's user mode intention: on disarm the vehicle returns to the last mode it switched
        # to (not by a failsafe) that allows arming and is no takeoff (AUTO.LAND -> Hold)
        self.mode_after_disarm = start_mode if _returns_to(start_mode) else Mode.AUTO_LOITER
        self.armed = False
        self.terminated = False
        self.crash_reported = False
        self.armed_at_s = 0.0

    # ---- arming -------------------------------------------------------------------------------
    def health_failure(self) -> str | None:
        """Why the vehicle is not fit to fly, whatever its mode, or None."""
        v = self.v
        if self.terminated:
            return "flight terminated"
        if v.crashed:
            return "vehicle crashed"
        if v.battery.remaining(v.battery_spec) < MIN_ARM_BATTERY:
            return "battery low"
        return None

    def prearm_failure(self) -> str | None:
        """Why arming is refused now, or None."""
        if (reason := self.health_failure()) is not None:
            return reason
        v = self.v
        if self.mode not in ARMABLE_MODES:
            return f"not possible in {self.mode.label}"
        if self.mode is Mode.OFFBOARD and not v.offboard.stream_running():
            return "no offboard setpoint stream"
        if self.mode is Mode.AUTO_MISSION and not v.mission_server.plan:
            return "no mission"
        return None

    def healthy(self) -> bool:
        """SYS_STATUS's PREARM_CHECK health bit. Real PX4 keeps it set while armed and in modes
        that cannot be armed (AUTO.LAND): the mode is not part of it."""
        return self.health_failure() is None

    def arm(self, force: bool = False) -> int:
        v = self.v
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        reason = None if force else self.prearm_failure()
        if reason is not None:
            v.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = True
        v.held = False
        self.armed_at_s = v.t_s
        v.land_detector.has_taken_off = not v.landed
        if v.landed:
            v.home_ned_m = v.here_ned_m()  # PX4 sets home where it arms
            v.send(v.telemetry.home_position())
        v.control.reset()
        v.navigator.enter(self.mode, arming=True)
        v.statustext(mavlink.MAV_SEVERITY_INFO, "Armed by external command" if not force else "Armed (forced)")
        return mavlink.MAV_RESULT_ACCEPTED

    def disarm(self, force: bool = False, reason: str = "") -> int:
        v = self.v
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not force and not v.landed:
            v.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = False
        v.statustext(mavlink.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
        if self.mode is not self.mode_after_disarm:
            self.set_mode(self.mode_after_disarm)
        return mavlink.MAV_RESULT_ACCEPTED

    def terminate(self, reason: str) -> None:
        """Motors off for good (PX4's flight termination): disarmed, and it cannot arm again."""
        self.terminated = True
        self.armed = False
        self.v.statustext(mavlink.MAV_SEVERITY_EMERGENCY, f"Flight termination: {reason}")

    # ---- modes --------------------------------------------------------------------------------
    def set_mode(self, mode: Mode, failsafe: bool = False) -> int:
        """Switch mode (ACCEPTED) or refuse it now (TEMPORARILY_REJECTED), PX4's way. A switch
        that is no failsafe's becomes the mode to return to after disarming, if it may be."""
        v = self.v
        # disarmed, PX4 1.16 takes OFFBOARD without a stream as the mode to fly (ACCEPTED, shown in
        # the heartbeat); arming in it needs the stream (prearm_failure)
        if mode is Mode.OFFBOARD and self.armed and not v.offboard.stream_running():
            v.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if mode is Mode.AUTO_MISSION and self.armed and not v.mission_server.plan:  # disarmed: as OFFBOARD
            v.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Mode switch denied: no valid mission")
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if not failsafe and _returns_to(mode):
            self.mode_after_disarm = mode
        if mode is not self.mode:
            self.mode = mode
            v.navigator.enter(mode)
            v.log.info("sysid %d: mode %s", v.sysid, mode.label)
        return mavlink.MAV_RESULT_ACCEPTED

    # ---- once per control period ----------------------------------------------------------------
    def check_offboard_signal(self) -> None:
        """COM_OF_LOSS_T without a setpoint in OFFBOARD: the COM_OBL_RC_ACT failsafe."""
        v = self.v
        if not self.armed or self.mode is not Mode.OFFBOARD or not v.offboard.signal_lost():
            return  # disarmed, PX4 takes no failsafe action
        action = FAILSAFE_ACTIONS[int(v.params["COM_OBL_RC_ACT"])]
        name = action if isinstance(action, str) else action.label
        v.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: offboard signal lost, {name}")
        if action == "terminate":
            self.terminate("offboard signal lost")
            self.set_mode(Mode.AUTO_LOITER, failsafe=True)
        elif action == "disarm":
            self.disarm(force=True, reason="failsafe")
            self.set_mode(Mode.AUTO_LOITER, failsafe=True)
        else:
            self.set_mode(action, failsafe=True)

    def report_crash(self) -> None:
        if self.v.crashed and not self.crash_reported:
            self.crash_reported = True
            self.v.statustext(mavlink.MAV_SEVERITY_EMERGENCY, "Crash detected")

    def auto_disarm(self) -> None:
        """COM_DISARM_LAND s after landing, COM_DISARM_PRFLT s after arming without a takeoff."""
        v = self.v
        if not (self.armed and v.landed):
            return
        ld = v.land_detector
        disarm_land, disarm_prflt = v.params["COM_DISARM_LAND"], v.params["COM_DISARM_PRFLT"]
        if ld.has_taken_off and disarm_land > 0 and ld.landed_timer_s >= disarm_land:
            self.disarm(reason="landing")  # PX4's words: "Disarmed by landing"
        elif not ld.has_taken_off and disarm_prflt > 0 and v.t_s - self.armed_at_s >= disarm_prflt:
            self.disarm(reason="auto preflight disarming")


def _returns_to(mode: Mode) -> bool:
    """May the vehicle return to `mode` when it disarms (it allows arming, and is no takeoff)?"""
    return mode in ARMABLE_MODES and mode is not Mode.AUTO_TAKEOFF
