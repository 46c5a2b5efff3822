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


# a control step of fewer environments stays on one thread: tools/bench_sim.py --crossover
# measures where two threads start to pay (x500, 17 December 2026, borrowed kernels: one thread
# 1.91 M env steps/s against 1.74 M on two at 512 envs, 2.01 M against 2.26 M at 1024)
PARALLEL_MIN_ENVS = 1024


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
        """Past commands an episode keeps: enough for the longest delay (0 without delay; 1 if
        only for action loss: the last command received holds)."""
        d = self.max_delay_steps
        return (1 if self.task.action_loss > 0 else 0) if d == 0 else d // self.physics_steps_per_control + 1


@dataclass(frozen=True)
class Episodes:
    """The running state of N episodes: simulator state, task memory, each episode's action
    delay with its queue of commands not yet applied, its world (vehicle parameters, wind,
    observation delay, generator, observation history) and the observation its policy sees next."""

    state: np.ndarray  # (N, S.SIZE)
    memory: core.Memory
    delay_steps: np.ndarray  # (N,) int64 physics steps
    past_commands: np.ndarray  # (N, Q, 4): [:, i] the command of control step t - 1 - i (Q = 0: no delay)
    world: core.World
    sensed: np.ndarray  # (N, O.SIZE) the observation the policy acts on next (delayed, noisy)

    @property
    def n(self) -> int:
        return self.state.shape[0]

    def _arrays(self) -> tuple:
        w = self.world
        return (self.state, self.memory.packed, self.delay_steps, self.past_commands,
                w.params, w.world, w.rng, w.history, self.sensed)  # fmt: skip

    @staticmethod
    def _from(a: tuple) -> "Episodes":
        return Episodes(a[0], core.Memory(a[1]), a[2], a[3], core.World(*a[4:8]), a[8])

    def take(self, idx) -> "Episodes":
        return Episodes._from(tuple(x[idx] for x in self._arrays()))

    def assign(self, idx, other: "Episodes") -> None:
        """Rows idx replaced by other's rows, in place: for the owner of episodes that no one else
        holds (those a step just returned); put() is the copying form."""
        for mine, theirs in zip(self._arrays(), other._arrays()):
            mine[idx] = theirs

    def put(self, idx, other: "Episodes") -> "Episodes":
        arrays = tuple(x.copy() for x in self._arrays())
        for mine, theirs in zip(arrays, other._arrays()):
            mine[idx] = theirs
        return Episodes._from(arrays)


@dataclass(frozen=True)
class StepResult:
    episodes: Episodes
    obs: np.ndarray  # (N, O.SIZE) what the policy sees (delayed and noisy if the task says so)
    true_obs: np.ndarray  # (N, O.SIZE) the observation of the true state
    reward: np.ndarray  # (N,)
    terminated: np.ndarray  # (N,) crash or out of bounds
    truncated: np.ndarray  # (N,) full runtime reached
    crashed: np.ndarray
    out_of_bounds: np.ndarray
    success: np.ndarray  # (N,), meaningful where terminated | truncated


def start(
    spec: EpisodeSpec, state: np.ndarray, delay_steps: np.ndarray | None = None, world: core.World | None = None
) -> tuple[Episodes, np.ndarray]:
    """Episodes starting from given states (and action delays in physics steps, default the
    task's shortest; worlds, default the nominal vehicle with the task's shortest observation
    delay and lowest wind); returns them and the first observation their policy sees."""
    state = np.array(state, dtype=np.float64, order="C")
    n = state.shape[0]
    lowest = np.zeros((n, core.INIT_NOISE_SIZE))
    lowest[:, [core.DELAY_NOISE, core.WN.OBS_DELAY, core.WN.WIND_SPEED]] = -1.0
    if delay_steps is None:
        delay_steps = core.action_delay_steps(spec.task, spec.params.physics_dt_s, lowest)
    delay_steps = np.asarray(delay_steps, dtype=np.int64).reshape(n)
    if np.any(delay_steps < 0) or np.any(delay_steps > spec.max_delay_steps):
        raise ValueError(f"action delays must lie in [0, {spec.max_delay_steps}] physics steps")
    if world is None:
        world = core.world_from_noise(spec.task, spec.params, lowest)
    if world.params.shape != (n, spec.params.kernel_array.size) or world.history.shape[1] != spec.task.max_observation_delay_steps + 1:
        raise ValueError("worlds must match the states (one row each) and the task's observation delay")
    world = core.World(*(np.array(a, order="C") for a in (world.params, world.world, world.rng, world.history)))
    past = np.broadcast_to(spec.hover_command[:, None, :], (n, spec.command_queue_size, 4)).copy()
    obs = core.observation(spec.task, state)
    sensed = np.empty_like(obs)
    kernels.start_sensing(spec.task.kernel_array, obs, world.history, world.world, world.rng, sensed)
    eps = Episodes(state, core.initial_memory(spec.task, state), delay_steps, past, world, sensed)
    return eps, sensed.copy()


def start_from_noise(spec: EpisodeSpec, noise: np.ndarray) -> tuple[Episodes, np.ndarray]:
    """Episodes from draws of core.sample_init_noise: their start states, action delays, worlds."""
    state = core.initial_state_from_noise(spec.task, spec.params, noise)
    delays = core.action_delay_steps(spec.task, spec.params.physics_dt_s, noise)
    return start(spec, state, delays, core.world_from_noise(spec.task, spec.params, noise))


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
    # every array of the new episodes is their own (see assign)
    state, packed, delay, past, params, world, rng, hist, _ = (x.copy() for x in episodes._arrays())
    obs = np.empty((n, core.O.SIZE))
    sensed = np.empty((n, core.O.SIZE))
    reward = np.empty(n)
    flags = np.zeros((n, kernels.F_SIZE))
    rows = (state, past, delay, packed, params, world, rng, hist, a, obs, sensed, reward, flags)
    shared = (spec.control_id, spec.params.physics_dt_s, spec.physics_steps_per_control, spec.task.kernel_array)
    if not all(dynamics.run_in_blocks(kernels.control_step, n, PARALLEL_MIN_ENVS, rows, shared)):
        raise ValueError("actions must be finite (got NaN or inf)")
    is_set = flags > 0.5
    crashed, out = is_set[:, kernels.F_CRASHED], is_set[:, kernels.F_OUT]
    return StepResult(
        episodes=Episodes(state, core.Memory(packed), delay, past, core.World(params, world, rng, hist), sensed),
        obs=sensed.copy(),
        true_obs=obs,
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
