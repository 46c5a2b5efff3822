"""Flight control: the command each mode gives the dynamics, once per control period.

Disarmed or terminated: motors off. OFFBOARD: the setpoint's own level (`motors`, body rates, an
attitude, or a position setpoint through the position controller). The manual modes fly as with
centred sticks (this vehicle has no RC): MANUAL and STABILIZED level at MPC_THR_HOVER, ACRO zero
rates. The position and AUTO modes fly the navigator's setpoint through the position
controller (PX4's mc_pos_control), or idle at MPC_THR_MIN on the ground with nothing to do.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from arsquad.sim.layout import C
from bridge.autopilot import position_control as pc
from bridge.autopilot.setpoints import ctbr_command
from bridge.modes import Mode

if TYPE_CHECKING:
    from bridge.autopilot.vehicle import Vehicle


class FlightControl:
    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.memory = pc.Memory()  # the position controller's integrator and slew state

    def reset(self) -> None:
        self.memory = pc.Memory()

    def command(self) -> tuple[str, np.ndarray]:
        """(control level, command) for the next control period."""
        v = self.v
        if not v.armed or v.terminated:
            return "motors", np.zeros(C.SIZE)
        g = v.gains
        sp = v.offboard.setpoint
        if v.mode is Mode.OFFBOARD and sp is not None:
            if sp.kind == "motors":
                return "motors", sp.motors.copy()
            if sp.kind == "rates":
                return "ctbr", ctbr_command(sp.thrust, sp.rates_flu_rad_s)
            if sp.kind == "attitude":
                yaw_ff = float(sp.rates_flu_rad_s[2])
                return "ctbr", pc.attitude_command(v.state, sp.q_enu_flu, sp.thrust, yaw_ff, g)
            return "ctbr", self.position_control(sp.position)
        if v.mode in (Mode.MANUAL, Mode.STABILIZED):  # centred sticks: level, hover throttle
            q_sp = pc.yaw_quaternion(v.navigator.hold_yaw_enu)
            return "ctbr", pc.attitude_command(v.state, q_sp, g.thr_hover, 0.0, g)
        if v.mode is Mode.ACRO:
            return "ctbr", ctbr_command(g.thr_hover, np.zeros(3))
        nav_sp = v.navigator.setpoint()
        if nav_sp is None:  # on the ground with nothing to climb to: idle
            self.reset()
            return "ctbr", ctbr_command(g.thr_min, np.zeros(3))
        return "ctbr", self.position_control(nav_sp)

    def position_control(self, sp: pc.Setpoint) -> np.ndarray:
        v = self.v
        if v.landed:  # no integrator wind-up against the ground
            m = self.memory
            self.memory = pc.Memory(np.zeros(3), m.previous_velocity_enu_m_s, m.previous_velocity_setpoint_enu_m_s)
        cmd, self.memory = pc.control(v.state, sp, v.gains, self.memory, v.control_period_s)
        return cmd
