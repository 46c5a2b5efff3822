"""Hold modes: POSCTL and AUTO.LOITER hold where they entered, ALTCTL holds the altitude (level)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from arsquad.sim import frames
from bridge.autopilot import position_control as pc

if TYPE_CHECKING:
    from bridge.autopilot.navigator.navigator import Navigator


def position_hold(nav: Navigator) -> pc.Setpoint | None:
    return None if nav.v.landed else nav.hold(nav.hold_ned_m)


def altitude_hold(nav: Navigator) -> pc.Setpoint | None:
    if nav.v.landed:
        return None
    z = frames.ned_to_enu(nav.hold_ned_m)[2]
    return pc.Setpoint(position_enu_m=(math.nan, math.nan, z), acceleration_enu_m_s2=(0.0, 0.0, 0.0), yaw_rad=nav.hold_yaw_enu)
