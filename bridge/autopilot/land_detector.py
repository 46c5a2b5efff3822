"""Land detector (PX4's `land_detector`): landed or in the air, and the landed state it reports.

Disarmed, the vehicle is landed whenever it rests on the ground. Armed, it takes off once above
LIFTOFF_ALT_M and lands again after LANDED_HOLD_S on the ground and still.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim.layout import S
from bridge.modes import Mode

if TYPE_CHECKING:
    from bridge.autopilot.vehicle import Vehicle

LANDED_HOLD_S = 0.5  # touched down and still for this long -> landed
GROUND_ALT_M = 0.05
GROUND_SPEED_M_S = 0.3
LIFTOFF_ALT_M = 0.1


class LandDetector:
    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.landed = self.on_ground()
        self.has_taken_off = False
        self.landed_timer_s = 0.0  # on the ground (landed or touching down) for this long

    def on_ground(self) -> bool:
        s = self.v.state
        return s[S.POS][2] < GROUND_ALT_M and float(np.linalg.norm(s[S.VEL])) < GROUND_SPEED_M_S

    def update(self) -> None:
        """Once per control period."""
        v = self.v
        dt = v.control_period_s
        on_ground = self.on_ground()
        if not v.armed:
            self.landed = on_ground
            self.landed_timer_s = 0.0
            return
        if self.landed:
            if v.state[S.POS][2] > LIFTOFF_ALT_M:
                self.landed = False
                self.has_taken_off = True
                self.landed_timer_s = 0.0
                v.statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff detected")
            else:
                self.landed_timer_s += dt
            return
        self.landed_timer_s = self.landed_timer_s + dt if on_ground else 0.0
        if self.landed_timer_s >= LANDED_HOLD_S:
            self.landed = True
            self.landed_timer_s = 0.0
            v.statustext(mavlink.MAV_SEVERITY_INFO, "Landing detected")

    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state."""
        v = self.v
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if v.armed and v.mode is Mode.AUTO_TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if v.armed and v.navigator.landing():
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR
