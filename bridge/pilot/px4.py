"""PX4's flight sequence (also arsquad's own PX4-like vehicle): the autopilot-specific part of a
flight, driven over an `AutopilotLink`.

By PX4's rules: MIS_TAKEOFF_ALT to the task's start height, arm, NAV_TAKEOFF, wait for the
steady hold (AUTO.LOITER) there; stream setpoints before switching to OFFBOARD (PX4 refuses the
switch without a stream); hand back to AUTO.LOITER (or AUTO.LAND after a trip), NAV_LAND, wait
for touchdown and the auto-disarm (disarm ourselves if it does not come).
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink

from bridge.modes import Mode, decode_custom_mode
from bridge.pilot.link import AutopilotLink, ModeRefused, PilotError
from bridge.pilot.takeoff import wait_at_start

OFFBOARD_TRIES = 3  # OFFBOARD refused for want of a stream (a stall, a lossy link): stream and ask again
RESTREAM_S = 0.5
DISARM_WAIT_S = 5.0  # after touchdown: PX4 disarms COM_DISARM_LAND (2 s) after landing



class Px4Sequence:
    name = "PX4"
    hover_thrust_param = "MPC_THR_HOVER"  # normalised hover thrust of the airframe
    extra_streams_us = {mavlink.MAVLINK_MSG_ID_SYS_STATUS: 200_000}  # the armable bit, at 5 Hz
    stream_before_switch = True  # PX4 refuses OFFBOARD unless setpoints stream already

    def __init__(self, link: AutopilotLink) -> None:
        self.link = link
        link.decode_mode = decode_custom_mode

    @property
    def mode(self) -> Mode | None:
        return self.link.mode

    def set_mode(self, mode: Mode, keep_alive=None, lockstep: bool = False) -> None:
        """DO_SET_MODE, then the heartbeat must show the mode (keep_alive runs meanwhile). In
        lockstep OFFBOARD, time (and so the heartbeat) waits for setpoints: the ACK suffices."""
        link = self.link
        result = link.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                              mode.main, mode.sub, keep_alive=keep_alive)  # fmt: skip
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise ModeRefused(f"autopilot refused mode {mode.label} (result {result})", result)
        if lockstep and mode is Mode.OFFBOARD:
            link.mode = mode
            link.event(f"mode {mode.label} (acknowledged; lockstep)")
            return
        link.wait_mode_shown(mode, keep_alive)

    def wait_ready(self, timeout_s: float) -> None:
        """Until PX4 is armable: SYS_STATUS health has MAV_SYS_STATUS_PREARM_CHECK."""
        link = self.link

        def armable():
            status = link.latest.get("SYS_STATUS")
            return status is not None and status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK

        link.wait_for(armable, timeout_s, "PX4's pre-arm checks (SYS_STATUS PREARM_CHECK)")

    def arm_and_take_off(self, start_up_m: float, timeout_s: float) -> None:
        """Arm, take off to start_up_m (ENU up, m) and wait for the steady hold there
        (pilot.takeoff)."""
        link = self.link
        echoed = link.set_param("MIS_TAKEOFF_ALT", start_up_m)  # confirmed by its echo, or PilotError
        if abs(echoed - start_up_m) > 0.01:
            raise PilotError(f"autopilot kept MIS_TAKEOFF_ALT at {echoed:g} m (asked for {start_up_m:g} m)")
        result = link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise PilotError(f"autopilot refused to arm (result {result})")
        result = link.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise PilotError(f"autopilot refused the takeoff (result {result})")

        wait_at_start(link, start_up_m, Mode.AUTO_LOITER, timeout_s)

    def start_offboard(self, keep_alive, lockstep: bool) -> None:
        """Into OFFBOARD; in lockstep a setpoint advances time, so none is streamed meanwhile. In
        real time, TEMPORARILY_REJECTED (PX4: the stream it saw has a gap, e.g. the pilot stalled
        or the link lost a run of setpoints) streams RESTREAM_S more and asks again."""
        for attempt in range(OFFBOARD_TRIES):
            try:
                self.set_mode(Mode.OFFBOARD, keep_alive=None if lockstep else keep_alive, lockstep=lockstep)
                return
            except ModeRefused as exc:
                if lockstep or exc.result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED or attempt == OFFBOARD_TRIES - 1:
                    raise
                self.link.event(f"{exc}: streaming {RESTREAM_S:g} s more and asking again", "WARN")
                self._stream(keep_alive)

    def _stream(self, keep_alive) -> None:
        """The setpoint stream (keep_alive) for RESTREAM_S, receiving meanwhile."""
        end = time.monotonic() + RESTREAM_S
        while time.monotonic() < end:
            keep_alive()
            self.link.pump(0.01)

    def restore(self) -> None:
        """Nothing to put back: the pilot changes only MIS_TAKEOFF_ALT, which it means to."""

    def left_offboard(self) -> str | None:
        """Why the policy no longer has control (the autopilot switched away), or None."""
        if self.mode is not Mode.OFFBOARD:
            return f"autopilot left OFFBOARD (now {self.mode.label if self.mode else '?'})"
        return None

    def hand_back(self, tripped: bool, on_trip: str, land_after: bool, land_timeout_s: float) -> tuple[bool, bool]:
        """Hold (or land after a trip with on_trip "land"), then land and disarm unless not
        land_after; returns (landed, disarmed)."""
        link = self.link
        try:
            self.set_mode(Mode.AUTO_LAND if tripped and on_trip == "land" else Mode.AUTO_LOITER)
        except ModeRefused as exc:
            link.event(f"hand-back failed: {exc}", "ERROR")
            return False, not link.armed
        except PilotError as exc:  # ACKed but not yet shown (heartbeats lost): the landing goes on
            link.event(f"hand-back: {exc}; going on", "WARN")
        if not land_after:
            return False, not link.armed
        if self.mode is not Mode.AUTO_LAND:
            link.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        try:
            link.wait_for(lambda: link.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, land_timeout_s, "touchdown")
        except PilotError as exc:
            link.event(str(exc), "ERROR")
            return False, not link.armed
        if link.armed:  # shown by the 1 Hz heartbeat: DISARM_WAIT_S leaves room for a few lost ones
            try:
                link.wait_for(lambda: not link.armed, DISARM_WAIT_S, "auto-disarm")
            except PilotError:
                try:
                    link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
                    link.wait_for(lambda: not link.armed, DISARM_WAIT_S, "disarm")
                except PilotError as exc:  # landed all the same: say so, and that it is still armed
                    link.event(f"after touchdown: {exc}", "ERROR")
        return True, not link.armed
