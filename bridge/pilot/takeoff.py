"""The end of a takeoff, as both autopilots' sequences judge it before the policy takes over.

Done when the autopilot holds (PX4's AUTO.LOITER, ArduCopter's GUIDED) near the start height and
is steady. Both judged on the autopilot's positions, not its velocity estimate:
- height within START_HEIGHT_TOLERANCE_M: PX4 holds MIS_TAKEOFF_ALT above *home*, which its
  estimate may have put away from the local origin before arming (PX4 SIH: holds at 10.5-10.8 m
  local for a 10 m takeoff, bridge/pilot/README.md "PX4 SIH"); the policies were trained from
  starts up to 0.5 m off and fly the rest;
- steady: the slope of its own positions over the last STEADY_SPAN_S below STEADY_SPEED_M_S (PX4
  SIH's EKF2 velocity is biased by up to 0.5 m/s for seconds: a hold judged on it may never end).
"""

from __future__ import annotations

import math

from bridge.pilot.link import PilotError
from bridge.pilot.telemetry import PositionHistory

START_HEIGHT_TOLERANCE_M = 1.0
STEADY_SPEED_M_S = 0.3
STEADY_SPAN_S = 0.5


class StartCheck:
    """Fed LOCAL_POSITION_NED messages; says whether the vehicle is at the start and steady, and
    what it last saw (for the error when it never is). Pure."""

    def __init__(self, start_up_m: float) -> None:
        self.start_up_m = start_up_m
        self._positions = PositionHistory(256)
        self.up_m = math.nan
        self.speed_m_s = math.nan

    def update(self, lpn) -> bool:
        self._positions.add(lpn)
        self.up_m = -float(lpn.z)
        v = self._positions.velocity_ned(STEADY_SPAN_S) if self._positions.covered_s() >= STEADY_SPAN_S else None
        self.speed_m_s = math.nan if v is None else math.sqrt(float(v @ v))
        return abs(self.up_m - self.start_up_m) < START_HEIGHT_TOLERANCE_M and self.speed_m_s < STEADY_SPEED_M_S

    def describe(self) -> str:
        return f"last seen {self.up_m:.2f} m up, moving {self.speed_m_s:.2f} m/s over {STEADY_SPAN_S:g} s of positions"


def wait_at_start(link, start_up_m: float, hold_mode, timeout_s: float) -> None:
    """Pump `link` until the vehicle is at start_up_m (ENU up) and steady, its heartbeat showing
    hold_mode; PilotError naming what it last saw after timeout_s."""
    check = StartCheck(start_up_m)

    def at_start() -> bool:
        lpn = link.latest.get("LOCAL_POSITION_NED")
        return lpn is not None and check.update(lpn) and link.mode is hold_mode

    try:
        link.wait_for(at_start, timeout_s, f"the climb to {start_up_m:g} m and a steady hold in {hold_mode.label}")
    except PilotError as exc:
        now = link.mode.label if link.mode is not None else "unknown"
        raise PilotError(f"{exc} ({check.describe()}, mode {now})") from None
