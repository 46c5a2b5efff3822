"""Safety (pure): the limits whose crossing ends the policy's control with a safe mode change."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SafetyLimits:
    """Any limit crossed ends the policy's control with a safe mode change."""

    geofence_min_enu_m: tuple[float, float, float] = (-50.0, -50.0, 0.5)
    geofence_max_enu_m: tuple[float, float, float] = (50.0, 50.0, 200.0)
    max_tilt_deg: float = 60.0
    max_speed_m_s: float = 15.0
    telemetry_timeout_s: float = 0.5  # no fresh position/attitude for this long: stale
    heartbeat_timeout_s: float = 3.0  # no autopilot heartbeat for this long: link lost
    on_trip: str = "hold"  # "hold" (the autopilot's position hold) or "land"


def safety_trip(state: np.ndarray, limits: SafetyLimits) -> str | None:
    """The reason the state breaks a limit, or None."""
    p = state[0, 0:3]
    lo, hi = np.asarray(limits.geofence_min_enu_m), np.asarray(limits.geofence_max_enu_m)
    if np.any(p < lo) or np.any(p > hi):
        return f"geofence: position {np.round(p, 2).tolist()} m ENU outside {list(lo)}..{list(hi)}"
    q = state[0, 6:10]
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (q[1] ** 2 + q[2] ** 2)))))
    if tilt > limits.max_tilt_deg:
        return f"tilt {tilt:.1f} deg over the {limits.max_tilt_deg:g} deg limit"
    speed = float(np.linalg.norm(state[0, 3:6]))
    if speed > limits.max_speed_m_s:
        return f"speed {speed:.1f} m/s over the {limits.max_speed_m_s:g} m/s limit"
    return None
