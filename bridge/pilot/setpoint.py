"""Action -> setpoint (pure): a policy's normalised action as the MAVLink setpoint it flies."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import frames
from arsquad.sim.control import action_to_command
from arsquad.sim.layout import C
from arsquad.sim.vehicle import VehicleParams
from bridge.pilot.link import PilotError

ATTITUDE_IGNORE = 0b1000_0000  # SET_ATTITUDE_TARGET type_mask: use body rates and thrust only
SAME_HOVER = 1e-3  # hover thrusts this close (relative) are one vehicle's (parameters are rounded)


def thrust_scale(autopilot_hover: float | None, trained_hover: float) -> float:
    """The factor from the trained vehicle's normalised thrust to the autopilot's: its hover
    thrust (MPC_THR_HOVER, MOT_THST_HOVER) over the trained vehicle's, so that a thrust command
    asks for the same multiple of the weight; 1 where the autopilot does not say (None) or
    hovers at the same thrust."""
    if autopilot_hover is None:
        return 1.0
    if not 0.0 < autopilot_hover < 1.0:
        raise PilotError(f"the autopilot's hover thrust {autopilot_hover:g} is not in (0, 1)")
    scale = float(autopilot_hover) / float(trained_hover)
    return 1.0 if abs(scale - 1.0) < SAME_HOVER else scale


def checked_action(action: np.ndarray) -> np.ndarray:
    """The action if it can be sent (finite, within [-1, 1]); PilotError otherwise."""
    a = np.asarray(action, dtype=float)
    if a.shape != (4,) or not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1.0):
        raise PilotError(f"policy produced an action that is not sent: {a.tolist()}")
    return a


def setpoint_message(action: np.ndarray, control: str, params: VehicleParams, time_boot_ms: int,
                     target_system: int, target_component: int, thrust_scale: float = 1.0):  # fmt: skip
    """The MAVLink setpoint of a normalised action (the mapping of arsquad.sim.control):
    `ctbr` as SET_ATTITUDE_TARGET (body rates FRD, thrust times thrust_scale within [0, 1]),
    `motors` as SET_ACTUATOR_CONTROL_TARGET (arsquad's vehicle only)."""
    command = action_to_command(np.asarray(action, dtype=float)[None], params, control)[0]
    if control == "ctbr":
        rates_frd = frames.flu_to_frd(command[C.RATES])
        thrust = min(max(float(command[C.THRUST]) * thrust_scale, 0.0), 1.0)
        return mavlink.MAVLink_set_attitude_target_message(
            time_boot_ms, target_system, target_component, ATTITUDE_IGNORE, [1.0, 0.0, 0.0, 0.0],
            float(rates_frd[0]), float(rates_frd[1]), float(rates_frd[2]), thrust,
        )  # fmt: skip
    controls = [float(c) for c in command[C.MOTORS]] + [0.0] * 4
    return mavlink.MAVLink_set_actuator_control_target_message(
        time_boot_ms * 1000, 0, target_system, target_component, controls
    )
