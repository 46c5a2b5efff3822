"""Control levels and the mapping from normalised actions in [-1, 1] to physical commands.

motors: a_i in [-1, 1] -> motor command u_i = (a_i + 1) / 2 in [0, 1], the fraction of the
        maximum rotor speed the motor is driven towards (rotor speed setpoint u_i * w_max).
ctbr:   a_0 -> collective thrust (a_0 + 1) / 2 in [0, 1], the fraction of four rotors' maximum
        static thrust; a_1..a_3 -> body rate setpoints a_i * max_rate_rad_s (roll, pitch, yaw,
        FLU), tracked by the vehicle's rate controller.
Actions outside [-1, 1] are clipped; non-finite actions are a ValueError.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from arsquad.sim.layout import C, CONTROL_LEVELS, CTBR, P
from arsquad.sim import kernel_cache
from arsquad.sim.vehicle import VehicleParams

kernel_cache.guard()  # before anything is compiled: drop a cache that no longer matches

ACTION_SIZE = 4
_P_MAX_RATE0 = P.MAX_RATE0
ACTION_NAMES = {
    "motors": ("motor_0", "motor_1", "motor_2", "motor_3"),
    "ctbr": ("thrust", "rate_roll", "rate_pitch", "rate_yaw"),
}


def check_control(control: str) -> str:
    if control not in CONTROL_LEVELS:
        raise ValueError(f"unknown control level {control!r} (known: {', '.join(CONTROL_LEVELS)})")
    return control


@numba.njit(cache=True, error_model="numpy", inline="always")
def command_from_action_row(acts, i_act, level, params, i_par, cmds, i_cmd):
    """The action -> command map for one row, compiled (the fused loops call it): the action
    acts[i_act] to the command cmds[i_cmd] (layout C); params[i_par] is the vehicle's
    kernel_array. Returns True, or False (nothing written) for a non-finite action."""
    for i in range(4):
        if not math.isfinite(acts[i_act, i]):
            return False
    if level == CTBR:
        cmds[i_cmd, 0] = (min(max(acts[i_act, 0], -1.0), 1.0) + 1.0) / 2.0
        for i in range(3):
            cmds[i_cmd, 1 + i] = min(max(acts[i_act, 1 + i], -1.0), 1.0) * params[i_par, _P_MAX_RATE0 + i]
    else:
        for i in range(4):
            cmds[i_cmd, i] = (min(max(acts[i_act, i], -1.0), 1.0) + 1.0) / 2.0
    return True


@numba.njit(cache=True, error_model="numpy")
def _commands_from_actions(a, level, params, cmd):
    ok = True
    for e in range(a.shape[0]):
        ok &= command_from_action_row(a, e, level, params, 0, cmd, e)
    return ok


def max_rates(params: VehicleParams) -> np.ndarray:
    """(3,) the body rates (rad/s) a ctbr action of +-1 asks for."""
    return np.asarray(params.rate_controller.max_rate_rad_s, dtype=np.float64)


def action_to_command(action: np.ndarray, params: VehicleParams, control: str) -> np.ndarray:
    """(N, 4) normalised actions -> (N, 4) physical commands of the control level (layout C)."""
    a = np.ascontiguousarray(action, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != ACTION_SIZE:
        raise ValueError(f"actions must have shape (N, {ACTION_SIZE}), got {a.shape}")
    cmd = np.empty_like(a)
    if not _commands_from_actions(a, CONTROL_LEVELS[check_control(control)], params.kernel_array[None], cmd):
        raise ValueError("actions must be finite (got NaN or inf)")
    return cmd


def command_to_action(command: np.ndarray, params: VehicleParams, control: str) -> np.ndarray:
    """Inverse of action_to_command (within the action range)."""
    c = np.asarray(command, dtype=np.float64)
    if check_control(control) == "motors":
        return 2.0 * c - 1.0
    a = np.empty_like(c)
    a[..., 0] = 2.0 * c[..., C.THRUST] - 1.0
    a[..., 1:] = c[..., C.RATES] / max_rates(params)
    return a


def hover_action(params: VehicleParams, control: str) -> np.ndarray:
    """(4,) the normalised action that holds a level vehicle at rest."""
    if check_control(control) == "motors":
        return np.full(ACTION_SIZE, 2.0 * params.hover_motor_command - 1.0)
    return np.array([2.0 * params.hover_collective_thrust - 1.0, 0.0, 0.0, 0.0])
