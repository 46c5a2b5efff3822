"""Task configuration: the paper's Quad_Fly tasks as frozen dataclasses, loaded strictly."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from arsquad import config
from arsquad.config import check

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class InitRandomization:
    """Half-widths of the uniform distributions of randomised initial states, per axis."""

    position_m: float = 0.5
    velocity_m_s: float = 0.5
    roll_pitch_deg: float = 10.0
    yaw_deg: float = 30.0
    body_rates_rad_s: float = 0.5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            check(getattr(self, f.name) >= 0, f"init_randomization.{f.name}", "must be >= 0")


@dataclass(frozen=True)
class TakeoffReward:
    """The paper's takeoff reward TOR, made deterministic: constants instead of random values."""

    closing_reward: float = 1.0  # per control step in which the height error shrinks
    opening_penalty: float = 1.0  # per control step in which it grows
    # a change of the height error within +- this (m per control step) is neither: holding at
    # the target earns nothing from TOR, so creeping towards it forever is not the best policy
    deadband_m: float = 0.02
    crossing_bonus: float = 100.0  # once, the first time the vehicle reaches the target height
    distance_weight: float = 0.01  # plus eq. (2) scaled: -w * sum|p - target| per step
    # ours, not the paper's (0 there): per step within hold_radius_m of the target height, so
    # that holding the target, which the success criterion asks for, pays more than circling it
    hold_bonus: float = 0.0
    hold_radius_m: float = 1.0


@dataclass(frozen=True)
class TaskConfig:
    """One task: start, target, timing, reward, bounds, action latency and success criterion.

    action_delay_s: [min, max] seconds of action latency (default [0, 0], none). Each episode
    draws its delay uniformly from the range (from the episode's generator, after the start
    draws), rounded to whole physics steps of the vehicle; a command emitted at control step t
    reaches the vehicle that many physics steps later, the command before it holding meanwhile
    (before the first command: the hover command). Errors: min < 0, min > max, max >= runtime_s.
    """

    name: Literal["hover", "takeoff"]
    start_position_enu_m: Vec3 = (0.0, 0.0, 10.0)
    start_euler_deg: Vec3 = (0.0, 0.0, 0.0)  # roll, pitch, yaw (ENU yaw: 0 faces east)
    target_position_enu_m: Vec3 = (0.0, 0.0, 10.0)
    runtime_s: float = 5.0  # episode length; the episode is truncated after it
    control_rate_hz: float = 50.0  # policy actions per second
    # hover reward per control step: "l1" is the paper's eq. (2), -sum|p - target|;
    # "udacity" is the Udacity task's 1 - 0.3 sum|p - target|
    reward: Literal["l1", "udacity"] = "l1"
    # ending early (crash, out of bounds) also costs, for every remaining step, the worst reward
    # a step inside the bounds can earn (the distance term at the farthest corner of the box):
    # no episode that ends early beats one that stays in the box to the end
    penalize_early_end: bool = True
    takeoff: TakeoffReward = field(default_factory=TakeoffReward)
    bounds_min_enu_m: Vec3 = (-150.0, -150.0, 0.0)  # leaving the box (or touching z_min) ends it
    bounds_max_enu_m: Vec3 = (150.0, 150.0, 300.0)
    randomize_init: bool = False
    init_randomization: InitRandomization = field(default_factory=InitRandomization)
    # action latency [min, max] in s: per episode a delay is drawn uniformly from this range (with
    # the episode's generator, like the randomised starts; no draw when min == max), rounded to
    # whole physics steps; the command of control step t reaches the vehicle that many physics
    # steps later, the earlier commands (the hover command before the first) holding until then.
    # Delays of a control period or more are modelled (a queue of commands). [0, 0]: none.
    action_delay_s: tuple[float, float] = (0.0, 0.0)
    # success: hover, RMS position error over the second half of the episode at most this
    hover_rms_error_m: float = 0.10
    # success: takeoff, final height error and height error over the final window at most these
    takeoff_final_error_m: float = 1.0
    takeoff_window_error_m: float = 2.0
    takeoff_window_s: float = 2.0

    def __post_init__(self) -> None:
        check(self.runtime_s > 0, "runtime_s", "must be > 0")
        check(self.control_rate_hz > 0, "control_rate_hz", "must be > 0")
        check(self.max_steps >= 2, "runtime_s", "must hold at least two control steps")
        lo, hi = self.bounds_min_enu_m, self.bounds_max_enu_m
        check(all(a < b for a, b in zip(lo, hi)), "bounds_min_enu_m", "must be below bounds_max_enu_m")
        for key in ("start_position_enu_m", "target_position_enu_m"):
            p = getattr(self, key)
            check(all(a < x < b for a, x, b in zip(lo, p, hi)), key, "must lie inside the bounds")
        if self.randomize_init:
            r = self.init_randomization.position_m
            start = self.start_position_enu_m
            check(
                all(a < x - r and x + r < b for a, x, b in zip(lo, start, hi)),
                "init_randomization.position_m",
                "randomised start positions would leave the bounds",
            )
        lo_s, hi_s = self.action_delay_s
        check(lo_s >= 0, "action_delay_s", f"must be >= 0 s (got min {lo_s})")
        check(lo_s <= hi_s, "action_delay_s", f"min {lo_s} s must be <= max {hi_s} s")
        check(hi_s < self.runtime_s, "action_delay_s", f"max {hi_s} s must be below runtime_s {self.runtime_s} s")
        check(self.hover_rms_error_m > 0, "hover_rms_error_m", "must be > 0")
        check(self.takeoff_window_s > 0, "takeoff_window_s", "must be > 0")
        if self.name == "takeoff":
            check(self.takeoff_window_s <= self.runtime_s, "takeoff_window_s", "must be <= runtime_s")

    # derived values, computed once (the hot loop reads them every step)
    @functools.cached_property
    def control_dt_s(self) -> float:
        return 1.0 / self.control_rate_hz

    @functools.cached_property
    def target_enu_m(self) -> np.ndarray:
        return np.asarray(self.target_position_enu_m, dtype=float)

    @functools.cached_property
    def bounds_min_enu_arr(self) -> np.ndarray:
        return np.asarray(self.bounds_min_enu_m, dtype=float)

    @functools.cached_property
    def bounds_max_enu_arr(self) -> np.ndarray:
        return np.asarray(self.bounds_max_enu_m, dtype=float)

    @functools.cached_property
    def takeoff_window_steps(self) -> int:
        return int(round(self.takeoff_window_s * self.control_rate_hz))

    @functools.cached_property
    def max_distance_l1_m(self) -> float:
        """The largest sum|p - target| inside the bounds (at the farthest corner)."""
        t = self.target_position_enu_m
        lo, hi = self.bounds_min_enu_m, self.bounds_max_enu_m
        return float(sum(max(ti - a, b - ti) for ti, a, b in zip(t, lo, hi)))

    @functools.cached_property
    def kernel_array(self) -> np.ndarray:
        """The task as the compiled task functions read it (tasks.kernels.T)."""
        from arsquad.tasks.kernels import task_array  # kernels imports this module

        return task_array(self)

    @property
    def has_action_delay(self) -> bool:
        return self.action_delay_s[1] > 0.0

    @property
    def randomize_action_delay(self) -> bool:
        """Whether a reset draws a delay (min < max); a fixed delay needs no draw."""
        return self.action_delay_s[0] < self.action_delay_s[1]

    @functools.cached_property
    def max_steps(self) -> int:
        """Control steps in a full episode."""
        return int(round(self.runtime_s * self.control_rate_hz))


def load_task(task: str | Path | TaskConfig, **overrides: Any) -> TaskConfig:
    """A shipped task by name (`hover`, `takeoff`), a YAML path or a TaskConfig, with field
    overrides (e.g. runtime_s=10, randomize_init=True); an unknown override is a ConfigError."""
    if isinstance(task, TaskConfig):
        base, where = config.to_dict(task), "task"
    else:
        path = config.resolve_named(task, "tasks", "task")
        base, where = config.read_yaml(path), str(path)
    if not overrides:
        return config.from_dict(TaskConfig, base, where)
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = list(value) if isinstance(value, tuple) else value
    return config.from_dict(TaskConfig, merged, f"{where} (with overrides)")


def task_names() -> list[str]:
    return config.shipped_names("tasks")
