"""AUTO.LAND: descend where the mode started (or fly to NAV_LAND's position first), PX4's
descent speeds: MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1, MPC_LAND_SPEED below MPC_LAND_ALT2."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import frames
from arsquad.sim.layout import S
from bridge import geo
from bridge.autopilot import position_control as pc
from bridge.modes import Mode

if TYPE_CHECKING:
    from bridge.autopilot.navigator.navigator import Navigator

XY_FIRST_M = 1.0  # farther than this from the landing point: fly there before descending


class Land:
    def __init__(self, nav: Navigator) -> None:
        self.nav = nav
        self.xy_pending = False  # a landing position to reach before the descent

    def enter(self) -> None:
        self.nav.target_ned_m = self.nav.v.here_ned_m()
        self.xy_pending = False
        if not self.nav.v.landed:
            self.nav.v.statustext(mavlink.MAV_SEVERITY_INFO, "Landing at current position")

    def command(self, lat_deg: float, lon_deg: float) -> int:
        """NAV_LAND (checked by the command receiver): AUTO.LAND, at lat/lon when both are given
        and not (0, 0); DENIED (in AUTO.LAND all the same) when they are out of range."""
        nav, v = self.nav, self.nav.v
        result = v.commander.set_mode(Mode.AUTO_LAND)
        given = math.isfinite(lat_deg) and math.isfinite(lon_deg) and (lat_deg, lon_deg) != (0.0, 0.0)
        if result == mavlink.MAV_RESULT_ACCEPTED and given:
            if not (-90 <= lat_deg <= 90 and -180 <= lon_deg <= 180):
                return mavlink.MAV_RESULT_DENIED
            north, east, _ = geo.to_local(v.origin, lat_deg, lon_deg, v.origin.alt_amsl_m)
            nav.target_ned_m[:2] = (north, east)
            self.xy_pending = True
        return result

    def land_at(self, target_ned: np.ndarray) -> pc.Setpoint | None:
        nav, v = self.nav, self.nav.v
        if v.landed:
            return None
        here = v.here_ned_m()
        if self.xy_pending:
            if np.hypot(*(here[:2] - target_ned[:2])) > XY_FIRST_M:
                return nav.go(np.array([target_ned[0], target_ned[1], here[2]]), v.params["MPC_XY_CRUISE"])
            self.xy_pending = False
        return self.descend(target_ned)

    def descend(self, xy_ned: np.ndarray) -> pc.Setpoint:
        """Descend at xy: fast above MPC_LAND_ALT1, MPC_LAND_SPEED below MPC_LAND_ALT2, linear between."""
        v = self.nav.v
        p = v.params
        alt = max(float(v.state[S.POS][2]), 0.0)
        fast, slow = p["MPC_Z_VEL_MAX_DN"], p["MPC_LAND_SPEED"]
        a1, a2 = p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]
        if alt >= a1:
            speed = fast
        elif alt <= a2 or a1 <= a2:
            speed = slow
        else:
            speed = slow + (fast - slow) * (alt - a2) / (a1 - a2)
        xy_enu = frames.ned_to_enu(np.array([xy_ned[0], xy_ned[1], 0.0]))
        return pc.Setpoint(
            position_enu_m=(xy_enu[0], xy_enu[1], math.nan), velocity_enu_m_s=(math.nan, math.nan, -speed),
            yaw_rad=self.nav.hold_yaw_enu, z_speed_dn_max_m_s=max(fast, slow),
        )  # fmt: skip
