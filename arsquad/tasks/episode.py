"""Batched episodes: one control step of N environments, from normalised actions to rewards.

The single env, the vector env and ARS rollouts all step through `step`, so they agree exactly:
  action -> command (sim.control) -> [action delay] -> dynamics for one control period
  (sim.dynamics.step) -> reward, termination, truncation, success (tasks.core).
Action delay (task.action_delay_s): an episode with a delay of d = q k + r physics steps (k per
control period) flies, in control step t, the command of step t - q - 1 for its first r physics
steps and that of step t - q for the remaining k - r; the commands not yet applied wait in a
queue (the hover command stands in for those before the first).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from arsquad.sim import control as ctl
from arsquad.sim import dynamics
from arsquad.sim.layout import CONTROL_LEVELS, S
from arsquad.sim.vehicle import VehicleParams
from arsquad.tasks import core, kernels
from arsquad.tasks.config import TaskConfig


# a control step of fewer environments stays on one thread (tools/bench_sim.py --crossover
# measures where two threads start to pay)
PARALLEL_MIN_ENVS = 512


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

    @functools.cached_property
    def hover_command(self) -> np.ndarray:
        """(1, 4) the command of the hover action: what the queue holds before the first."""
        return ctl.action_to_command(self.hover_action[None], self.params, self.control)

    @property
    def control_id(self) -> int:
        return CONTROL_LEVELS[self.control]

    @property
    def max_delay_steps(self) -> int:
        """The longest action delay the task can draw, in physics steps (0: no delay)."""
        return core.max_action_delay_steps(self.task, self.params.physics_dt_s)

    @property
    def command_queue_size(self) -> int:
        """Past commands an episode keeps: enough for the longest delay (0 without delay)."""
        d = self.max_delay_steps
        return 0 if d == 0 else d // self.physics_steps_per_control + 1


@dataclass(frozen=True)
class Episodes:
    """The running state of N episodes: simulator state, task memory, and each episode's action
    delay with its queue of commands not yet applied."""

    state: np.ndarray  # (N, S.SIZE)
    memory: core.Memory
    delay_steps: np.ndarray  # (N,) int64 physics steps
    past_commands: np.ndarray  # (N, Q, 4): [:, i] the command of control step t - 1 - i (Q = 0: no delay)

    @property
    def n(self) -> int:
        return self.state.shape[0]

    def take(self, idx) -> "Episodes":
        return Episodes(self.state[idx], self.memory.take(idx), self.delay_steps[idx], self.past_commands[idx])

    def assign(self, idx, other: "Episodes") -> None:
        """Rows idx replaced by other's rows, in place: for the owner of episodes that no one else
        holds (those a step just returned); put() is the copying form."""
        self.state[idx], self.memory.packed[idx] = other.state, other.memory.packed
        self.delay_steps[idx], self.past_commands[idx] = other.delay_steps, other.past_commands

    def put(self, idx, other: "Episodes") -> "Episodes":
        state, delay, past = self.state.copy(), self.delay_steps.copy(), self.past_commands.copy()
        state[idx], delay[idx], past[idx] = other.state, other.delay_steps, other.past_commands
        return Episodes(state, self.memory.put(idx, other.memory), delay, past)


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


def start(spec: EpisodeSpec, state: np.ndarray, delay_steps: np.ndarray | None = None) -> tuple[Episodes, np.ndarray]:
    """Episodes starting from given states (and action delays in physics steps, default the
    task's shortest); returns them and their first observation."""
    state = np.array(state, dtype=np.float64, order="C")
    n = state.shape[0]
    if delay_steps is None:
        delay_steps = core.action_delay_steps(spec.task, spec.params.physics_dt_s, np.full((n, core.INIT_NOISE_SIZE), -1.0))
    delay_steps = np.asarray(delay_steps, dtype=np.int64).reshape(n)
    if np.any(delay_steps < 0) or np.any(delay_steps > spec.max_delay_steps):
        raise ValueError(f"action delays must lie in [0, {spec.max_delay_steps}] physics steps")
    past = np.broadcast_to(spec.hover_command[:, None, :], (n, spec.command_queue_size, 4)).copy()
    return Episodes(state, core.initial_memory(spec.task, state), delay_steps, past), core.observation(spec.task, state)


def start_from_noise(spec: EpisodeSpec, noise: np.ndarray) -> tuple[Episodes, np.ndarray]:
    """Episodes from draws of core.sample_init_noise: their start states and action delays."""
    state = core.initial_state_from_noise(spec.task, spec.params, noise)
    return start(spec, state, core.action_delay_steps(spec.task, spec.params.physics_dt_s, noise))


def reset(spec: EpisodeSpec, rng: np.random.Generator | None, n: int) -> tuple[Episodes, np.ndarray]:
    """n new episodes from the task's start (and action delay) distribution."""
    return start_from_noise(spec, core.sample_init_noise(spec.task, rng, n))


def step(spec: EpisodeSpec, episodes: Episodes, action: np.ndarray) -> StepResult:
    """Advance N episodes by one control step with normalised actions (N, 4): one compiled call
    (tasks.kernels.control_step) for the command map, physics, delay and task."""
    a = np.ascontiguousarray(action, dtype=np.float64)
    n = episodes.n
    if a.shape != (n, ctl.ACTION_SIZE):
        raise ValueError(f"actions must have shape ({n}, {ctl.ACTION_SIZE}), got {a.shape}")
    state, past, packed = episodes.state.copy(), episodes.past_commands.copy(), episodes.memory.packed.copy()
    delay = episodes.delay_steps.copy()  # every array of the new episodes is their own (see assign)
    obs = np.empty((n, core.O.SIZE))
    reward = np.empty(n)
    flags = np.zeros((n, kernels.F_SIZE))
    rows = (state, past, delay, packed, a, obs, reward, flags)
    shared = (spec.control_id, spec.params.kernel_array, spec.params.physics_dt_s, spec.physics_steps_per_control, spec.task.kernel_array)
    if not all(dynamics.run_in_blocks(kernels.control_step, n, PARALLEL_MIN_ENVS, rows, shared)):
        raise ValueError("actions must be finite (got NaN or inf)")
    is_set = flags > 0.5
    crashed, out = is_set[:, kernels.F_CRASHED], is_set[:, kernels.F_OUT]
    return StepResult(
        episodes=Episodes(state, core.Memory(packed), delay, past),
        obs=obs,
        reward=reward,
        terminated=crashed | out,
        truncated=is_set[:, kernels.F_TRUNCATED],
        crashed=crashed,
        out_of_bounds=out,
        success=is_set[:, kernels.F_SUCCESS],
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
