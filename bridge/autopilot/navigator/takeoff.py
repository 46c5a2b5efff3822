"""AUTO.TAKEOFF: climb at MPC_TKO_SPEED to MIS_TAKEOFF_ALT above home (or NAV_TAKEOFF's
altitude), then hand over to AUTO.LOITER there."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim.layout import S
from bridge.autopilot import position_control as pc
from bridge.autopilot.setpoints import yaw_ned_to_enu
from bridge.modes import Mode

if TYPE_CHECKING:
    from bridge.autopilot.navigator.navigator import Navigator

TAKEOFF_DONE_M = 0.1  # AUTO.TAKEOFF hands over to AUTO.LOITER this close to its altitude


class Takeoff:
    def __init__(self, nav: Navigator) -> None:
        self.nav = nav
        self.commanded = False  # the target came from NAV_TAKEOFF (kept when arming afterwards)

    def enter(self, keep_commanded: bool = False) -> None:
        nav, v = self.nav, self.nav.v
        commanded_down = nav.target_ned_m[2]
        here = v.here_ned_m()
        nav.target_ned_m = np.array([here[0], here[1], v.home_ned_m[2] - v.params["MIS_TAKEOFF_ALT"]])
        if keep_commanded and self.commanded:
            nav.target_ned_m[2] = commanded_down  # NAV_TAKEOFF's altitude, given before arming
        else:
            self.commanded = False

    def command(self, alt_amsl_m: float, yaw_ned_deg: float) -> int:
        """NAV_TAKEOFF (checked by the command receiver): param7 altitude AMSL (NaN:
        MIS_TAKEOFF_ALT above home), param4 yaw (NaN: keep)."""
        nav, v = self.nav, self.nav.v
        here = v.here_ned_m()
        if math.isnan(alt_amsl_m):
            down = v.home_ned_m[2] - v.params["MIS_TAKEOFF_ALT"]
            v.statustext(mavlink.MAV_SEVERITY_INFO, f"Using default takeoff altitude: {v.params['MIS_TAKEOFF_ALT']:.1f} m")
        else:
            down = v.origin.alt_amsl_m - alt_amsl_m
        result = v.commander.set_mode(Mode.AUTO_TAKEOFF)
        nav.target_ned_m = np.array([here[0], here[1], down])
        self.commanded = True
        if math.isfinite(yaw_ned_deg):
            nav.hold_yaw_enu = yaw_ned_to_enu(math.radians(yaw_ned_deg))
        return result

    def setpoint(self) -> pc.Setpoint:
        nav, v = self.nav, self.nav.v
        target = nav.target_ned_m
        here = v.here_ned_m()
        if abs(here[2] - target[2]) < TAKEOFF_DONE_M and abs(v.state[S.VEL][2]) < 0.3:
            v.commander.set_mode(Mode.AUTO_LOITER)  # silently, as PX4
            nav.hold_ned_m = target.copy()
            return nav.hold(target)
        return nav.hold(target, z_speed_up_max_m_s=v.params["MPC_TKO_SPEED"])
