"""Building an EpisodeSpec from the keyword arguments of gym.make / gym.make_vec."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from arsquad.envs.kernels import clip_to_float32
from arsquad.sim.control import ACTION_SIZE
from arsquad.sim.vehicle import VehicleParams, load_vehicle
from arsquad.tasks.config import TaskConfig, load_task
from arsquad.tasks.core import O
from arsquad.tasks.episode import EpisodeSpec


def make_spec(
    task: str | Path | TaskConfig = "hover",
    vehicle: str | Path | VehicleParams = "udacity",
    control: str = "motors",
    randomize_init: bool | None = None,
    **task_overrides: Any,
) -> EpisodeSpec:
    """vehicle: a preset name or YAML path; control: "motors" or "ctbr"; randomize_init and any
    other TaskConfig field (runtime_s=10, target_position_enu_m=(0, 0, 20), ...) override the task."""
    if randomize_init is not None:
        task_overrides["randomize_init"] = bool(randomize_init)
    return EpisodeSpec(load_vehicle(vehicle), load_task(task, **task_overrides), control)


MAX_SPEED_M_S = 1e3  # observation bounds beyond anything a quadrotor reaches
MAX_BODY_RATE_RAD_S = 1e3


def observation_space(task: TaskConfig) -> spaces.Box:
    """Bounds: position error within the task's box, |quaternion| <= 1, generous speed and rate
    limits (observations are clipped to them, which only a tumbling, escaping vehicle reaches)."""
    extent = np.asarray(task.bounds_max_enu_m) - np.asarray(task.bounds_min_enu_m)
    high = np.empty(O.SIZE, dtype=np.float32)
    high[O.POS_ERR] = extent
    high[O.VEL] = MAX_SPEED_M_S
    high[O.QUAT] = 1.0
    high[O.RATES] = MAX_BODY_RATE_RAD_S
    return spaces.Box(-high, high, dtype=np.float32)


def to_space(obs: np.ndarray, space: spaces.Box) -> np.ndarray:
    """float32 observations (O.SIZE,) or (N, O.SIZE) clipped to the space's bounds."""
    obs = np.ascontiguousarray(obs, dtype=np.float64)
    out = np.empty(obs.shape, dtype=np.float32)
    clip_to_float32(obs.reshape(-1, obs.shape[-1]), space.low, space.high, out.reshape(-1, obs.shape[-1]))
    return out


def action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=(ACTION_SIZE,), dtype=np.float32)
