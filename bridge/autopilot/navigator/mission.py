"""AUTO.MISSION: fly the plan the mission server holds, item by item.

Waypoints and loiters: fly there at the cruise speed (MPC_XY_CRUISE, or DO_CHANGE_SPEED's), then
hold param1 s (LOITER_UNLIM: for ever); NAV_TAKEOFF climbs, NAV_LAND lands (at its position when
given), NAV_RETURN_TO_LAUNCH returns as AUTO.RTL does. Started on the ground, PX4 takes off to
MIS_TAKEOFF_ALT first. MISSION_CURRENT goes out whenever the item, the plan or the state changes;
MISSION_ITEM_REACHED as each item is done.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bridge import messages
from bridge.autopilot import mission_server as msn
from bridge.autopilot import position_control as pc
from bridge.autopilot.setpoints import yaw_ned_to_enu
from bridge.modes import Mode

if TYPE_CHECKING:
    from bridge.autopilot.navigator.navigator import Navigator


class Mission:
    def __init__(self, nav: Navigator) -> None:
        self.nav = nav
        self.seq = 0
        self.state = mavlink.MISSION_STATE_NO_MISSION
        self.phase = ""  # go, takeoff, hold, land, rtl, done
        self.hold_until_s = math.nan
        self.cruise_m_s = math.nan  # DO_CHANGE_SPEED's; NaN: MPC_XY_CRUISE
        self._last_reported = None

    @property
    def plan(self):
        return self.nav.v.mission_server.plan

    # ---- the plan and the current item ----------------------------------------------------------
    def enter(self) -> None:
        if self.state in (mavlink.MISSION_STATE_COMPLETE, mavlink.MISSION_STATE_NO_MISSION):
            self.set_seq(0)
        self.state = mavlink.MISSION_STATE_ACTIVE if self.plan else mavlink.MISSION_STATE_NO_MISSION
        self._start_item()

    def serve(self, replies) -> None:
        """Send the mission server's replies; a new plan restarts the mission from item 0."""
        v = self.nav.v
        for msg, peer in replies:
            v.send(msg, peer)
        ms = v.mission_server
        if not ms.changed:
            return
        ms.changed = False
        self.state = mavlink.MISSION_STATE_NOT_STARTED if self.plan else mavlink.MISSION_STATE_NO_MISSION
        self.set_seq(0)
        if v.mode is Mode.AUTO_MISSION:
            if self.plan:
                self.state = mavlink.MISSION_STATE_ACTIVE
                self._start_item()
            else:
                v.commander.set_mode(Mode.AUTO_LOITER)

    def on_set_current(self, msg, peer, wall_s: float) -> None:
        if not 0 <= msg.seq < len(self.plan):
            self.nav.v.reject("bad_mission_seq", f"MISSION_SET_CURRENT {msg.seq} of {len(self.plan)}")
            return
        self.set_seq(msg.seq)

    def set_seq(self, seq: int) -> None:
        self.seq = seq
        if self.nav.v.mode is Mode.AUTO_MISSION:
            self._start_item()
        self.nav.v.send(self.current_message())

    def _start_item(self) -> None:
        self.phase = "go"
        self.hold_until_s = math.nan
        if self.seq == 0:
            self.cruise_m_s = math.nan
        self.nav.hold_ned_m = self.nav.v.here_ned_m()

    def current_message(self):
        plan = self.plan
        total = len(plan) if plan else messages.UINT16_MAX
        mode = 1 if self.nav.v.mode is Mode.AUTO_MISSION else 2
        return mavlink.MAVLink_mission_current_message(self.seq, total, self.state, mode)

    def report_progress(self) -> None:
        """MISSION_CURRENT when anything in it changed since the last control period."""
        mc = self.current_message()
        key = (mc.seq, mc.total, mc.mission_state, mc.mission_mode)
        if key != self._last_reported:
            self._last_reported = key
            self.nav.v.send(mc)

    def _item_done(self) -> None:
        v = self.nav.v
        v.send(mavlink.MAVLink_mission_item_reached_message(self.seq))
        if self.seq + 1 < len(self.plan):
            self.seq += 1
            self._start_item()
        else:
            self.state = mavlink.MISSION_STATE_COMPLETE
            self.phase = "done"
            self.nav.hold_ned_m = v.here_ned_m()
            v.statustext(mavlink.MAV_SEVERITY_INFO, "Mission finished, loitering")
        v.send(self.current_message())

    # ---- what it flies ----------------------------------------------------------------------------
    def setpoint(self) -> pc.Setpoint | None:
        nav, v = self.nav, self.nav.v
        plan = self.plan
        p = v.params
        if not plan or self.phase == "done":
            return None if v.landed else nav.hold(nav.hold_ned_m)
        item = plan[self.seq]
        here = v.here_ned_m()
        speed = self.cruise_m_s if math.isfinite(self.cruise_m_s) else p["MPC_XY_CRUISE"]
        if item.command == msn.DO_CHANGE_SPEED:
            if item.param2 > 0:
                self.cruise_m_s = float(item.param2)
            self._item_done()
            return self.setpoint() if self.phase != "done" else nav.hold(nav.hold_ned_m)
        if item.command == msn.NAV_RETURN_TO_LAUNCH:
            if self.phase == "go":
                self.phase, nav.rtl.phase = "rtl", "climb"
                nav.hold_ned_m = here.copy()
            sp = nav.rtl.setpoint()
            if sp is None and v.landed:
                self._item_done()
            return sp
        target = msn.item_target_ned(item, v.origin, v.home_ned_m, here)
        if v.landed and self.phase == "go" and item.command != msn.NAV_LAND:
            # PX4 takes off first when a mission starts on the ground
            climb_to = min(target[2], v.home_ned_m[2] - p["MIS_TAKEOFF_ALT"])
            self.phase = "takeoff"
            nav.target_ned_m = np.array([here[0], here[1], climb_to])
        if self.phase == "takeoff":
            if here[2] <= nav.target_ned_m[2] + p["NAV_MC_ALT_RAD"]:
                self.phase = "go"
            else:
                return nav.hold(nav.target_ned_m, z_speed_up_max_m_s=p["MPC_TKO_SPEED"])
        if item.command == msn.NAV_TAKEOFF:
            target = np.array([nav.hold_ned_m[0], nav.hold_ned_m[1], target[2]])
            if abs(here[2] - target[2]) <= p["NAV_MC_ALT_RAD"]:
                self._item_done()
            return nav.hold(target, z_speed_up_max_m_s=p["MPC_TKO_SPEED"])
        if item.command == msn.NAV_LAND:
            if self.phase == "go":
                self.phase = "land"
                nav.target_ned_m = target
                nav.land.xy_pending = not (item.x == 0 and item.y == 0)
            if v.landed:
                self._item_done()
                return None
            return nav.land.land_at(nav.target_ned_m)
        # waypoints and loiters: fly there at cruise speed, then hold param1 seconds
        radius = item.param2 if item.command == msn.NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 > 0 else p["NAV_ACC_RAD"]
        if item.command == msn.NAV_WAYPOINT and math.isfinite(item.param4):
            nav.hold_yaw_enu = yaw_ned_to_enu(math.radians(item.param4))
        if self.phase == "go" and nav.near(target, radius, p["NAV_MC_ALT_RAD"]):
            self.phase = "hold"
            hold = item.param1 if item.command in (msn.NAV_WAYPOINT, msn.NAV_LOITER_TIME) else math.inf
            self.hold_until_s = v.t_s + (hold if math.isfinite(hold) else math.inf)
        if self.phase == "hold" and v.t_s >= self.hold_until_s:
            self._item_done()
            if self.phase == "done":
                return nav.hold(target)
            return self.setpoint()
        return nav.go(target, speed)
