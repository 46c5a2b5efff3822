"""Control levels and the mapping from normalised actions in [-1, 1] to physical commands.

motors: a_i in [-1, 1] -> motor command u_i = (a_i + 1) / 2 in [0, 1], the fraction of the
        maximum rotor speed the motor is driven towards (rotor speed setpoint u_i * w_max).
ctbr:   a_0 -> collective thrust (a_0 + 1) / 2 in [0, 1], the fraction of four rotors' maximum
        static thrust; a_1..a_3 -> body rate setpoints a_i * max_rate_rad_s (roll, pitch, yaw,
        FLU), tracked by the vehicle's rate controller.
Actions outside [-1, 1] are clipped; non-finite actions are a ValueError.
"""

from __future__ import annotations

import numpy as np

from arsquad.sim.layout import C, CONTROL_LEVELS
from arsquad.sim.vehicle import VehicleParams

ACTION_SIZE = 4
ACTION_NAMES = {
    "motors": ("motor_0", "motor_1", "motor_2", "motor_3"),
    "ctbr": ("thrust", "rate_roll", "rate_pitch", "rate_yaw"),
}


def check_control(control: str) -> str:
    if control not in CONTROL_LEVELS:
        raise ValueError(f"unknown control level {control!r} (known: {', '.join(CONTROL_LEVELS)})")
    return control


def action_to_command(action: np.ndarray, params: VehicleParams, control: str) -> np.ndarray:
    """(N, 4) normalised actions -> (N, 4) physical commands of the control level (layout C)."""
    a = np.asarray(action, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != ACTION_SIZE:
        raise ValueError(f"actions must have shape (N, {ACTION_SIZE}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("actions must be finite (got NaN or inf)")
    a = np.clip(a, -1.0, 1.0)
    if check_control(control) == "motors":
        return (a + 1.0) / 2.0
    cmd = np.empty_like(a)
    cmd[:, C.THRUST] = (a[:, 0] + 1.0) / 2.0
    cmd[:, C.RATES] = a[:, 1:] * np.asarray(params.rate_controller.max_rate_rad_s)
    return cmd


def command_to_action(command: np.ndarray, params: VehicleParams, control: str) -> np.ndarray:
    """Inverse of action_to_command (within the action range)."""
    c = np.asarray(command, dtype=np.float64)
    if check_control(control) == "motors":
        return 2.0 * c - 1.0
    a = np.empty_like(c)
    a[..., 0] = 2.0 * c[..., C.THRUST] - 1.0
    a[..., 1:] = c[..., C.RATES] / np.asarray(params.rate_controller.max_rate_rad_s)
    return a


def hover_action(params: VehicleParams, control: str) -> np.ndarray:
    """(4,) the normalised action that holds a level vehicle at rest."""
    if check_control(control) == "motors":
        return np.full(ACTION_SIZE, 2.0 * params.hover_motor_command - 1.0)
    return np.array([2.0 * params.hover_collective_thrust - 1.0, 0.0, 0.0, 0.0])
