"""AUTO.RTL: climb straight up to RTL_RETURN_ALT above home, return at MPC_XY_CRUISE, descend to
RTL_DESCEND_ALT, then land at home."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from arsquad.sim.layout import S
from bridge.autopilot import position_control as pc

if TYPE_CHECKING:
    from bridge.autopilot.navigator.navigator import Navigator

PHASE_DONE_M = 0.5  # a climb or descent phase ends this close to its altitude
ARRIVED_M = 1.0  # the return ends within this of the point above home (and below 1 m/s)


class Rtl:
    def __init__(self, nav: Navigator) -> None:
        self.nav = nav
        self.phase = ""  # climb, return, descend, land

    def enter(self) -> None:
        self.phase = "climb"

    def setpoint(self) -> pc.Setpoint | None:
        nav, v = self.nav, self.nav.v
        if v.landed:
            return None
        p = v.params
        here = v.here_ned_m()
        home = v.home_ned_m
        hold = nav.hold_ned_m
        if self.phase == "climb":  # straight up from where the return started
            target = np.array([hold[0], hold[1], min(hold[2], home[2] - p["RTL_RETURN_ALT"])])
            if here[2] <= target[2] + PHASE_DONE_M:
                self.phase = "return"
                nav.hold_ned_m = np.array([home[0], home[1], target[2]])
            return nav.hold(target)
        if self.phase == "return":
            target = hold
            if nav.near(target, ARRIVED_M, ARRIVED_M) and np.linalg.norm(v.state[S.VEL]) < 1.0:
                self.phase = "descend"
            return nav.go(target, p["MPC_XY_CRUISE"])
        if self.phase == "descend":
            target = np.array([home[0], home[1], max(hold[2], home[2] - p["RTL_DESCEND_ALT"])])
            if here[2] >= target[2] - PHASE_DONE_M:
                self.phase = "land"
            return nav.hold(target)
        return nav.land.descend(home)
