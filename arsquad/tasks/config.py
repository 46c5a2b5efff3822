"""Task configuration: the paper's Quad_Fly tasks as frozen dataclasses, loaded strictly."""

from __future__ import annotations

import dataclasses
import functools
import math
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
class ObservationNoise:
    """Standard deviations of the zero-mean Gaussian noise on what the policy observes, drawn
    afresh every control step from the episode's own seeded generator (0: none, the default).

    position_m (m, per ENU axis of the position error), velocity_m_s (m/s, per ENU axis),
    attitude_rad (rad, per body axis: the observed attitude is the true one turned by a small
    rotation with these angles; the quaternion stays a unit quaternion with w >= 0),
    body_rates_rad_s (rad/s, per FLU axis). Each must be >= 0 and finite; sensible ranges for
    a companion computer's estimate: 0-0.05 m, 0-0.1 m/s, 0-0.02 rad, 0-0.1 rad/s.
    """

    position_m: float = 0.0
    velocity_m_s: float = 0.0
    attitude_rad: float = 0.0
    body_rates_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            check(math.isfinite(v) and v >= 0, f"observation_noise.{f.name}", f"must be finite and >= 0, got {v}")

    @property
    def any(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in dataclasses.fields(self))


@dataclass(frozen=True)
class DomainRandomization:
    """The vehicle and its air, drawn once per episode (uniformly, from the episode's generator).
    The defaults (all 0) fly the nominal vehicle in still air, exactly as without this block.

    Relative half-widths r (a factor drawn from U(1 - r, 1 + r), 0 <= r <= 0.5):
      mass_rel: the vehicle's mass (the policy and the mixer still assume the nominal one);
      inertia_rel: one factor for all three principal moments (so the triangle inequality
        holds); the rate controller's mixer keeps assuming the nominal inertia;
      thrust_rel: the rotors' thrust coefficient (the mixer's thrust -> rotor speed map keeps
        the nominal one, so a ctbr thrust command yields that much more or less thrust);
      motor_tau_rel: one factor for the rise and the fall time constants of the motor lag.
    Wind (ENU m/s; it acts through the body drag and the propeller inflow: airspeed = velocity
    - wind, in sim.dynamics):
      wind_speed_m_s: [min, max] of the constant wind's horizontal speed, 0 <= min <= max <= 30,
        blowing from a uniformly random horizontal direction;
      gust_std_m_s: stationary standard deviation (m/s, per ENU axis, >= 0) of the gust, an
        Ornstein-Uhlenbeck velocity added to the constant wind, g <- phi g + std sqrt(1 - phi^2) n
        each control step, phi = exp(-control period / gust_tau_s), n ~ N(0, 1), started from its
        stationary distribution;
      gust_tau_s: the gust's correlation time (s, > 0).
    """

    mass_rel: float = 0.0
    inertia_rel: float = 0.0
    thrust_rel: float = 0.0
    motor_tau_rel: float = 0.0
    wind_speed_m_s: tuple[float, float] = (0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_tau_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("mass_rel", "inertia_rel", "thrust_rel", "motor_tau_rel"):
            v = getattr(self, name)
            check(math.isfinite(v) and 0 <= v <= 0.5, f"domain_randomization.{name}", f"must lie in [0, 0.5], got {v}")
        lo, hi = self.wind_speed_m_s
        key = "domain_randomization.wind_speed_m_s"
        check(math.isfinite(lo) and math.isfinite(hi), key, "must be finite")
        check(0 <= lo <= hi <= 30, key, f"needs 0 <= min <= max <= 30 m/s, got [{lo}, {hi}]")
        v = self.gust_std_m_s
        check(math.isfinite(v) and 0 <= v <= 10, "domain_randomization.gust_std_m_s", f"must lie in [0, 10] m/s, got {v}")
        v = self.gust_tau_s
        check(math.isfinite(v) and v > 0, "domain_randomization.gust_tau_s", f"must be > 0 s, got {v}")

    @property
    def any(self) -> bool:
        scalars = (self.mass_rel, self.inertia_rel, self.thrust_rel, self.motor_tau_rel, self.gust_std_m_s)
        return any(x > 0 for x in scalars) or self.wind_speed_m_s[1] > 0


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
    # observation latency [min, max] in s: per episode a delay is drawn uniformly from the range
    # (the episode's generator) and rounded to whole control periods d; the policy then sees, at
    # control step t, the observation of step t - d (the start's before the first d steps).
    # [0, 0]: none. Errors: min < 0, min > max, max >= runtime_s.
    observation_delay_s: tuple[float, float] = (0.0, 0.0)
    observation_noise: ObservationNoise = field(default_factory=ObservationNoise)
    # a lossy link, per control step (each draw from the episode's generator): with probability
    # action_loss the step's command is lost and the vehicle keeps the last one it received (the
    # hover command before the first); with probability observation_loss the step's observation
    # is lost and the policy's sensor keeps the previous one it received (observation noise, if
    # any, is still drawn afresh). Both in [0, 0.9]; 0 (the default): no loss, no draws.
    action_loss: float = 0.0
    observation_loss: float = 0.0
    domain_randomization: DomainRandomization = field(default_factory=DomainRandomization)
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
        lo_s, hi_s = self.observation_delay_s
        check(lo_s >= 0, "observation_delay_s", f"must be >= 0 s (got min {lo_s})")
        check(lo_s <= hi_s, "observation_delay_s", f"min {lo_s} s must be <= max {hi_s} s")
        check(hi_s < self.runtime_s, "observation_delay_s", f"max {hi_s} s must be below runtime_s {self.runtime_s} s")
        for key in ("action_loss", "observation_loss"):
            v = getattr(self, key)
            check(math.isfinite(v) and 0 <= v <= 0.9, key, f"must lie in [0, 0.9], got {v}")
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

    @property
    def randomizes_world(self) -> bool:
        """Whether a reset draws observation latency, noise, loss or domain randomisation (the
        draws come after those of the start and the action delay, which stay as they were)."""
        return (self.observation_delay_s[1] > 0 or self.observation_noise.any or self.domain_randomization.any
                or self.action_loss > 0 or self.observation_loss > 0)  # fmt: skip

    @functools.cached_property
    def max_observation_delay_steps(self) -> int:
        """The longest observation delay the range can draw, in control periods."""
        return int(round(self.observation_delay_s[1] * self.control_rate_hz))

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
