"""Batched episodes: one control step of N environments, from normalised actions to rewards.

The single env, the vector env and ARS rollouts all step through `step`, so they agree exactly:
  action -> command (sim.control) -> dynamics for one control period (sim.dynamics.step)
  -> reward, termination, truncation, success (tasks.core).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arsquad.sim import control as ctl
from arsquad.sim import dynamics
from arsquad.sim.layout import S
from arsquad.sim.vehicle import VehicleParams
from arsquad.tasks import core
from arsquad.tasks.config import TaskConfig


@dataclass(frozen=True)
class EpisodeSpec:
    """What fixes an environment: vehicle, task and control level."""

    params: VehicleParams
    task: TaskConfig
    control: str

    def __post_init__(self) -> None:
        ctl.check_control(self.control)
        ratio = self.params.physics_rate_hz / self.task.control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"control_rate_hz {self.task.control_rate_hz} must divide the physics rate "
                f"{self.params.physics_rate_hz} Hz of vehicle {self.params.name!r}"
            )

    @property
    def physics_steps_per_control(self) -> int:
        return int(round(self.params.physics_rate_hz / self.task.control_rate_hz))

    @property
    def hover_action(self) -> np.ndarray:
        return ctl.hover_action(self.params, self.control)


@dataclass(frozen=True)
class Episodes:
    """The running state of N episodes: simulator state and task memory."""

    state: np.ndarray  # (N, S.SIZE)
    memory: core.Memory

    @property
    def n(self) -> int:
        return self.state.shape[0]

    def take(self, idx) -> "Episodes":
        return Episodes(self.state[idx], self.memory.take(idx))

    def put(self, idx, other: "Episodes") -> "Episodes":
        state = self.state.copy()
        state[idx] = other.state
        return Episodes(state, self.memory.put(idx, other.memory))


@dataclass(frozen=True)
class StepResult:
    episodes: Episodes
    obs: np.ndarray  # (N, O.SIZE)
    reward: np.ndarray  # (N,)
    terminated: np.ndarray  # (N,) crash or out of bounds
    truncated: np.ndarray  # (N,) full runtime reached
    crashed: np.ndarray
    out_of_bounds: np.ndarray
    success: np.ndarray  # (N,), meaningful where terminated | truncated


def start(spec: EpisodeSpec, state: np.ndarray) -> tuple[Episodes, np.ndarray]:
    """Episodes starting from given states; returns them and their first observation."""
    return Episodes(state, core.initial_memory(spec.task, state)), core.observation(spec.task, state)


def reset(spec: EpisodeSpec, rng: np.random.Generator | None, n: int) -> tuple[Episodes, np.ndarray]:
    """n new episodes from the task's start distribution."""
    return start(spec, core.initial_state(spec.task, spec.params, rng, n))


def step(spec: EpisodeSpec, episodes: Episodes, action: np.ndarray) -> StepResult:
    """Advance N episodes by one control step with normalised actions (N, 4)."""
    command = ctl.action_to_command(action, spec.params, spec.control)
    state = dynamics.step(
        episodes.state, command, spec.params, spec.control, n_steps=spec.physics_steps_per_control
    )
    crashed, out = core.termination(spec.task, state)
    failed = crashed | out
    reward, memory = core.step_reward(spec.task, state, episodes.memory, failed)
    truncated = core.truncation(spec.task, memory) & ~failed
    ended = failed | truncated
    success = core.success(spec.task, state, memory, failed) if ended.any() else np.zeros_like(ended)
    return StepResult(
        episodes=Episodes(state, memory),
        obs=core.observation(spec.task, state),
        reward=reward,
        terminated=failed,
        truncated=truncated,
        crashed=crashed,
        out_of_bounds=out,
        success=success,
    )


def state_info(spec: EpisodeSpec, episodes: Episodes) -> dict[str, np.ndarray]:
    """The true state under named keys, SI units, ENU/FLU, batched (N, ...)."""
    s = episodes.state  # every step makes a new state array, so views stay valid
    return {
        "sim_time_s": episodes.memory.step * spec.task.control_dt_s,
        "position_m": s[:, S.POS],
        "velocity_m_s": s[:, S.VEL],
        "quaternion_wxyz": s[:, S.QUAT],
        "body_rates_rad_s": s[:, S.RATES],
        "rotor_speeds_rad_s": s[:, S.ROTORS],
    }
