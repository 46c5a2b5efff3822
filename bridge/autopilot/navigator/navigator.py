"""The navigator: the current mode's setpoint, and the setpoint shapes the modes share."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from arsquad.sim import frames
from bridge.autopilot import position_control as pc
from bridge.autopilot.navigator.hold import altitude_hold, position_hold
from bridge.autopilot.navigator.land import Land
from bridge.autopilot.navigator.mission import Mission
from bridge.autopilot.navigator.rtl import Rtl
from bridge.autopilot.navigator.takeoff import Takeoff
from bridge.modes import Mode

if TYPE_CHECKING:
    from bridge.autopilot.vehicle import Vehicle


class Navigator:
    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.hold_ned_m = vehicle.here_ned_m()  # where the current mode holds
        self.hold_yaw_enu = vehicle.yaw_enu()
        self.target_ned_m = self.hold_ned_m.copy()  # takeoff / land target
        self.takeoff = Takeoff(self)
        self.land = Land(self)
        self.rtl = Rtl(self)
        self.mission = Mission(self)

    def enter(self, mode: Mode, arming: bool = False) -> None:
        """Capture what a mode holds on to when it starts (or when arming in it)."""
        self.hold_ned_m = self.v.here_ned_m()
        self.hold_yaw_enu = self.v.yaw_enu()
        if mode is Mode.AUTO_TAKEOFF:
            self.takeoff.enter(keep_commanded=arming)
            return
        self.takeoff.commanded = False
        if mode is Mode.AUTO_LAND:
            self.land.enter()
        elif mode is Mode.AUTO_RTL:
            self.rtl.enter()
        elif mode is Mode.AUTO_MISSION:
            self.mission.enter()

    def setpoint(self) -> pc.Setpoint | None:
        """The position-controller setpoint of the current mode; None means idle on the ground."""
        mode = self.v.mode
        if mode in (Mode.POSCTL, Mode.AUTO_LOITER):
            return position_hold(self)
        if mode is Mode.ALTCTL:
            return altitude_hold(self)
        if mode is Mode.AUTO_TAKEOFF:
            return self.takeoff.setpoint()
        if mode is Mode.AUTO_LAND:
            return self.land.land_at(self.target_ned_m)
        if mode is Mode.AUTO_RTL:
            return self.rtl.setpoint()
        if mode is Mode.AUTO_MISSION:
            return self.mission.setpoint()
        return None

    def landing(self) -> bool:
        """Descending to land (EXTENDED_SYS_STATE's LANDING) in whichever mode does it."""
        mode = self.v.mode
        return (
            mode is Mode.AUTO_LAND
            or (mode is Mode.AUTO_RTL and self.rtl.phase == "land")
            or (mode is Mode.AUTO_MISSION and self.mission.phase == "land")
        )

    # ---- setpoint shapes ------------------------------------------------------------------------
    def hold(self, p_ned: np.ndarray, **limits) -> pc.Setpoint:
        return pc.Setpoint(position_enu_m=tuple(frames.ned_to_enu(p_ned)), yaw_rad=self.hold_yaw_enu, **limits)

    def go(self, target_ned: np.ndarray, speed: float = math.nan) -> pc.Setpoint:
        return self.hold(target_ned, xy_speed_max_m_s=speed)

    def near(self, target_ned: np.ndarray, xy_radius: float, z_radius: float) -> bool:
        here = self.v.here_ned_m()
        return bool(np.hypot(*(here[:2] - target_ned[:2])) <= xy_radius and abs(here[2] - target_ned[2]) <= z_radius)
