"""Offboard: the setpoint stream an external controller sends, and PX4's rules for it.

A valid setpoint replaces the last one; in lockstep OFFBOARD it also advances time by one control
period. The stream counts as running while setpoints arrive at >= 2 Hz (simulated time); it is
lost after COM_OF_LOSS_T s without one (the commander then takes COM_OBL_RC_ACT).

Lockstep through a lossy link: a setpoint's time stamp (`setpoint_stamp_ms`: SET_ATTITUDE_TARGET's
and SET_POSITION_TARGET_*'s time_boot_ms, SET_ACTUATOR_CONTROL_TARGET's time_usec / 1000) names
the telemetry it answers; arsquad's pilot stamps each with the time_boot_ms of the position it
acted on. A stamped setpoint whose stamp is not newer than the newest one stepped on since
lockstep began has been answered already (a client's repeat after a lost step, or a late copy
that jitter let another overtake): it does not step time again; a repeat of the newest is
answered with that step's telemetry again (`Vehicle.repeat_step_telemetry`), so a lost step's
telemetry comes again too. Stamp 0 means unstamped: every such setpoint steps, as before.
Clients stamping from their own clock must keep their stamps increasing (at most one setpoint
per millisecond).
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


def setpoint_stamp_ms(msg) -> int:
    """The time stamp (ms) a setpoint carries; 0 when it carries none."""
    if msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
        return int(msg.time_usec) // 1000
    return int(getattr(msg, "time_boot_ms", 0))


class Offboard:
    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.setpoint: OffboardSetpoint | None = None
        self.last_setpoint_s = -math.inf
        self.last_thrust = vehicle.vehicle_params.hover_collective_thrust  # attitude targets without thrust
        self.newest_stepped_ms: int | None = None  # lockstep: the newest stamp stepped on (None: none yet)
        self.repeats = 0  # lockstep: stamped setpoints already stepped on (not stepped again)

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
        if not v.lockstep_active:
            self.newest_stepped_ms = None  # a new lockstep run starts its own stamps
        else:
            stamp = setpoint_stamp_ms(msg)
            if stamp != 0 and self.newest_stepped_ms is not None and stamp <= self.newest_stepped_ms:
                self.repeats += 1
                if stamp == self.newest_stepped_ms:
                    v.repeat_step_telemetry()
                return
            if stamp != 0:
                self.newest_stepped_ms = stamp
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
