"""Safety (pure): the limits whose crossing ends the policy's control with a safe mode change."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arsquad.sim import frames
from arsquad.sim.layout import S


@dataclass(frozen=True)
class SafetyLimits:
    """Any limit crossed ends the policy's control with a safe mode change."""

    geofence_min_enu_m: tuple[float, float, float] = (-50.0, -50.0, 0.5)
    geofence_max_enu_m: tuple[float, float, float] = (50.0, 50.0, 200.0)
    max_tilt_deg: float = 60.0
    # the tilt trips where it will be this far ahead at its present rate (0: where it is now). A
    # flip seen at 40 deg and 300 deg/s trips now, not after the next lost telemetry; a transient
    # at its peak (rate 0) or recovering does not trip below max_tilt_deg
    tilt_lookahead_s: float = 0.1
    max_speed_m_s: float = 15.0
    telemetry_timeout_s: float = 0.5  # no fresh position/attitude for this long: stale
    heartbeat_timeout_s: float = 3.0  # no autopilot heartbeat for this long: link lost
    on_trip: str = "hold"  # "hold" (the autopilot's position hold) or "land"


def tilt_and_rate_deg(quat_wxyz: np.ndarray, rates_flu_rad_s: np.ndarray) -> tuple[float, float]:
    """The tilt (deg, the body's up axis from the world's) and its rate of change (deg/s,
    positive tilting further), from the body->world quaternion and the body rates. With R the
    rotation, cos(tilt) = R22 and dR22/dt = R20 wy - R21 wx (dR/dt = R [w]x)."""
    r20, r21, r22 = frames.quat_matrix_rows(*(float(v) for v in quat_wxyz))[2]
    wx, wy = float(rates_flu_rad_s[0]), float(rates_flu_rad_s[1])
    tilt = math.acos(max(-1.0, min(1.0, r22)))
    sin_tilt = math.sin(tilt)
    if sin_tilt < 1e-6:  # level (or upside down): any roll or pitch rate tilts it
        rate = math.hypot(wx, wy) * (1.0 if r22 > 0 else -1.0)
    else:
        rate = -(r20 * wy - r21 * wx) / sin_tilt
    return math.degrees(tilt), math.degrees(rate)


def safety_trip(state: np.ndarray, limits: SafetyLimits) -> str | None:
    """The reason the state breaks a limit, or None."""
    p = state[0, 0:3]
    lo, hi = np.asarray(limits.geofence_min_enu_m), np.asarray(limits.geofence_max_enu_m)
    if np.any(p < lo) or np.any(p > hi):
        return f"geofence: position {np.round(p, 2).tolist()} m ENU outside {list(lo)}..{list(hi)}"
    tilt, rate = tilt_and_rate_deg(state[0, S.QUAT], state[0, S.RATES])
    if tilt > limits.max_tilt_deg:
        return f"tilt {tilt:.1f} deg over the {limits.max_tilt_deg:g} deg limit"
    ahead = tilt + max(rate, 0.0) * limits.tilt_lookahead_s
    if ahead > limits.max_tilt_deg:
        return (f"tilt {tilt:.1f} deg rising at {rate:.0f} deg/s: {ahead:.1f} deg in "
                f"{limits.tilt_lookahead_s:g} s, over the {limits.max_tilt_deg:g} deg limit")
    speed = float(np.linalg.norm(state[0, 3:6]))
    if speed > limits.max_speed_m_s:
        return f"speed {speed:.1f} m/s over the {limits.max_speed_m_s:g} m/s limit"
    return None
