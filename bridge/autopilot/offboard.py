"""Offboard: the setpoint stream an external controller sends, and PX4's rules for it.

A valid setpoint replaces the last one; in lockstep OFFBOARD it also advances time by one control
period. The stream counts as running while setpoints arrive at >= 2 Hz (simulated time); it is
lost after COM_OF_LOSS_T s without one (the commander then takes COM_OBL_RC_ACT).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from bridge.autopilot.setpoints import (
    BadSetpoint,
    OffboardSetpoint,
    decode_actuator_control_target,
    decode_attitude_target,
    decode_position_target_global,
    decode_position_target_local,
)

if TYPE_CHECKING:
    from bridge.autopilot.vehicle import Vehicle

OFFBOARD_STREAM_MAX_GAP_S = 0.5  # PX4: the setpoint stream must run at >= 2 Hz


class Offboard:
    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.setpoint: OffboardSetpoint | None = None
        self.last_setpoint_s = -math.inf
        self.last_thrust = vehicle.vehicle_params.hover_collective_thrust  # attitude targets without thrust

    def on_setpoint(self, msg, peer, wall_s: float) -> None:
        v = self.v
        mtype = msg.get_type()
        try:
            if mtype == "SET_POSITION_TARGET_LOCAL_NED":
                sp = decode_position_target_local(msg, v.state)
            elif mtype == "SET_POSITION_TARGET_GLOBAL_INT":
                sp = decode_position_target_global(msg, v.origin, v.home_ned_m)
            elif mtype == "SET_ATTITUDE_TARGET":
                sp = decode_attitude_target(msg, self.last_thrust)
            else:
                sp = decode_actuator_control_target(msg)
        except BadSetpoint as exc:
            v.reject(exc.kind, f"{mtype}: {exc}")
            return
        self.setpoint = sp
        self.last_setpoint_s = v.t_s
        if math.isfinite(sp.thrust):
            self.last_thrust = sp.thrust
        if v.lockstep_active:
            v.step_control_period()

    def stream_running(self) -> bool:
        """PX4's rule for entering OFFBOARD: setpoints arriving at >= 2 Hz (simulated time)."""
        return self.setpoint is not None and self.v.t_s - self.last_setpoint_s <= OFFBOARD_STREAM_MAX_GAP_S

    def signal_lost(self) -> bool:
        return self.v.t_s - self.last_setpoint_s > self.v.params["COM_OF_LOSS_T"]
