"""The task definitions as pure batched functions of (config, state, memory).

Used by the gymnasium envs, the ARS trainer and the MAVLink pilot alike, so a reward logged from
a MAVLink flight means what it means in training. Each function runs the task's compiled row
function (tasks.kernels) over the batch: the fused rollouts call the very same row functions.

Observation (N, OBS_SIZE), world ENU, body FLU, SI units; slices in `O`:
  position_error_enu_m = position - target (3), velocity_enu_m_s (3),
  quaternion_wxyz body->world with w >= 0 (4), body_rates_flu_rad_s (3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arsquad.sim import frames
from arsquad.sim.dynamics import make_state
from arsquad.sim.layout import P, S
from arsquad.sim.vehicle import VehicleParams
from arsquad.tasks import kernels
from arsquad.tasks.config import TaskConfig
from arsquad.tasks.kernels import M, W


class O:
    """Column slices of the observation."""

    POS_ERR = slice(0, 3)
    VEL = slice(3, 6)
    QUAT = slice(6, 10)
    RATES = slice(10, 13)
    SIZE = 13
    NAMES = (
        "pos_err_x_m", "pos_err_y_m", "pos_err_z_m",
        "vel_x_m_s", "vel_y_m_s", "vel_z_m_s",
        "quat_w", "quat_x", "quat_y", "quat_z",
        "rate_x_rad_s", "rate_y_rad_s", "rate_z_rad_s",
    )  # fmt: skip


@dataclass(frozen=True)
class Memory:
    """What a task remembers across the control steps of an episode, batched: one float64 row
    per episode (columns tasks.kernels.M), read through the named properties."""

    packed: np.ndarray  # (N, M.SIZE)

    @property
    def step(self) -> np.ndarray:
        """(N,) int64 control steps taken."""
        return self.packed[:, M.STEP].astype(np.int64)

    @property
    def prev_height_error_m(self) -> np.ndarray:  # |target z - z| after the previous step (takeoff)
        return self.packed[:, M.PREV_HEIGHT_ERROR]

    @property
    def crossed(self) -> np.ndarray:  # reached the target height at least once (takeoff)
        return self.packed[:, M.CROSSED] > 0.5

    @property
    def sq_error_sum_m2(self) -> np.ndarray:  # sum of squared position errors over the second half
        return self.packed[:, M.SQ_ERROR_SUM]

    @property
    def sq_error_count(self) -> np.ndarray:
        return self.packed[:, M.SQ_ERROR_COUNT].astype(np.int64)

    @property
    def window_max_height_error_m(self) -> np.ndarray:  # max |target z - z| over the final window
        return self.packed[:, M.WINDOW_MAX]

    def take(self, idx) -> "Memory":
        return Memory(self.packed[idx])

    def put(self, idx, other: "Memory") -> "Memory":
        """A copy with rows idx replaced by other's rows."""
        packed = self.packed.copy()
        packed[idx] = other.packed
        return Memory(packed)


START_NOISE_SIZE = 12  # position (3), velocity (3), roll/pitch (2), yaw (1), body rates (3)
DELAY_NOISE = START_NOISE_SIZE  # the column of the action-delay draw


class WN:
    """Columns of the world's draws in sample_init_noise's rows (uniform in [-1, 1], drawn only
    when the task randomises its world: task.randomizes_world)."""

    OBS_DELAY = DELAY_NOISE + 1
    MASS = OBS_DELAY + 1
    INERTIA = MASS + 1
    THRUST = INERTIA + 1
    MOTOR_TAU = THRUST + 1
    WIND_SPEED = MOTOR_TAU + 1
    WIND_DIRECTION = WIND_SPEED + 1
    SEED = WIND_DIRECTION + 1  # seeds the episode's own generator (observation noise, gusts)
    FIRST, SIZE = OBS_DELAY, SEED + 1 - OBS_DELAY


INIT_NOISE_SIZE = WN.SEED + 1


def sample_init_noise(task: TaskConfig, rng: np.random.Generator | None, n: int = 1) -> np.ndarray:
    """(n, INIT_NOISE_SIZE) uniform draws in [-1, 1] for randomised starts and action delays
    (zeros where the task does not randomise). The only use of the RNG in a reset, so one
    generator per env reproduces the same starts whether the envs are stepped alone or in a
    batch; a task without a delay range draws exactly what it drew before delays existed."""
    width = START_NOISE_SIZE * task.randomize_init + task.randomize_action_delay
    world = WN.SIZE if task.randomizes_world else 0
    noise = np.zeros((n, INIT_NOISE_SIZE))
    if width + world == 0:
        return noise
    if rng is None:
        raise ValueError(
            "randomize_init, an action_delay_s range and a randomised world (observation delay or "
            "noise, domain_randomization) need a random generator"
        )
    # one row per episode, in one call: a batch draws what one reset after another draws; the
    # world's columns come last, so a task without them draws exactly what it drew before
    draws = rng.uniform(-1.0, 1.0, (n, width + world))
    if task.randomize_init:
        noise[:, :START_NOISE_SIZE] = draws[:, :START_NOISE_SIZE]
    if task.randomize_action_delay:
        noise[:, DELAY_NOISE] = draws[:, width - 1]
    if world:
        noise[:, WN.FIRST : WN.FIRST + WN.SIZE] = draws[:, width:]
    return noise


@dataclass(frozen=True)
class World:
    """What an episode's world is, batched: each episode's vehicle parameters (the kernel array
    with its mass, inertia, thrust, motor lag and air), its wind and observation delay
    (layout kernels.W), its generator's state, and its history of observations."""

    params: np.ndarray  # (N, P.SIZE)
    world: np.ndarray  # (N, W.SIZE)
    rng: np.ndarray  # (N,) uint64
    history: np.ndarray  # (N, L, O.SIZE), newest first; L = the longest observation delay + 1


def world_from_noise(task: TaskConfig, params: VehicleParams, noise: np.ndarray) -> World:
    """The worlds of episodes from draws of sample_init_noise (zeros: the nominal vehicle, no
    wind, the task's midpoint delay; tasks.episode.start uses the shortest delay and wind)."""
    n = len(noise)
    dr = task.domain_randomization
    rows = np.repeat(params.kernel_array[None], n, axis=0)
    u = noise[:, WN.FIRST : WN.FIRST + WN.SIZE]
    if dr.mass_rel > 0:
        rows[:, P.MASS] *= 1.0 + dr.mass_rel * u[:, WN.MASS - WN.FIRST]
    if dr.inertia_rel > 0:  # the body's; the mixer keeps P.CTRL_INERTIA, the nominal
        rows[:, P.INERTIA] *= (1.0 + dr.inertia_rel * u[:, WN.INERTIA - WN.FIRST])[:, None]
    if dr.thrust_rel > 0:
        rows[:, P.THRUST_SCALE] = 1.0 + dr.thrust_rel * u[:, WN.THRUST - WN.FIRST]
    if dr.motor_tau_rel > 0:
        factor = 1.0 + dr.motor_tau_rel * u[:, WN.MOTOR_TAU - WN.FIRST]
        rows[:, P.TAU_UP] *= factor
        rows[:, P.TAU_DOWN] *= factor
    world = np.zeros((n, W.SIZE))
    lo, hi = dr.wind_speed_m_s
    speed = lo + (hi - lo) * 0.5 * (u[:, WN.WIND_SPEED - WN.FIRST] + 1.0)
    heading = np.pi * u[:, WN.WIND_DIRECTION - WN.FIRST]
    if hi > 0:
        world[:, W.WIND_MEAN0] = speed * np.cos(heading)
        world[:, W.WIND_MEAN0 + 1] = speed * np.sin(heading)
    lo_s, hi_s = task.observation_delay_s
    world[:, W.OBS_DELAY] = np.rint((lo_s + (hi_s - lo_s) * 0.5 * (u[:, WN.OBS_DELAY - WN.FIRST] + 1.0)) * task.control_rate_hz)
    world[:, W.OBS_DELAY] = np.minimum(world[:, W.OBS_DELAY], task.max_observation_delay_steps)
    rng = np.floor((u[:, WN.SEED - WN.FIRST] + 1.0) * 2.0**52).astype(np.uint64)
    history = np.zeros((n, task.max_observation_delay_steps + 1, O.SIZE))
    return World(rows, world, rng, history)


def initial_state(
    task: TaskConfig, params: VehicleParams, rng: np.random.Generator | None, n: int = 1
) -> np.ndarray:
    """n start states: the task's start pose, at rest with rotors at hover speed, or randomised
    about it (uniform per axis, half-widths in task.init_randomization) when task.randomize_init."""
    return initial_state_from_noise(task, params, sample_init_noise(task, rng, n))


def initial_state_from_noise(task: TaskConfig, params: VehicleParams, noise: np.ndarray) -> np.ndarray:
    """Start states from draws of sample_init_noise, scaled by the randomisation half-widths."""
    r = task.init_randomization
    half_width = np.repeat(
        [r.position_m, r.velocity_m_s, np.radians(r.roll_pitch_deg), np.radians(r.yaw_deg), r.body_rates_rad_s],
        [3, 3, 2, 1, 3],
    )
    d = noise[:, :START_NOISE_SIZE] * half_width
    pos = np.asarray(task.start_position_enu_m, dtype=float) + d[:, 0:3]
    euler = np.radians(task.start_euler_deg) + d[:, 6:9]
    q = frames.quat_from_euler(euler[:, 0], euler[:, 1], euler[:, 2])
    return make_state(len(noise), pos, d[:, 3:6], q, d[:, 9:12], params.hover_rotor_speed_rad_s)


def action_delay_steps(task: TaskConfig, physics_dt_s: float, noise: np.ndarray) -> np.ndarray:
    """(n,) int64 action delays in whole physics steps, from draws of sample_init_noise:
    uniform over task.action_delay_s, rounded to the nearest physics step."""
    lo_s, hi_s = task.action_delay_s
    delay_s = lo_s + (hi_s - lo_s) * 0.5 * (noise[:, DELAY_NOISE] + 1.0)
    return np.rint(delay_s / physics_dt_s).astype(np.int64)


def max_action_delay_steps(task: TaskConfig, physics_dt_s: float) -> int:
    """The longest delay, in physics steps, that the task's range can draw."""
    return int(np.rint(task.action_delay_s[1] / physics_dt_s))


def _rows(state: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(state, dtype=np.float64)


def observation(task: TaskConfig, state: np.ndarray) -> np.ndarray:
    """The policy's input (N, O.SIZE) for states (N, S.SIZE)."""
    state = _rows(state)
    obs = np.empty((state.shape[0], O.SIZE), dtype=np.float64)
    kernels.observe_batch(task.kernel_array, state, obs)
    return obs


def initial_memory(task: TaskConfig, state: np.ndarray) -> Memory:
    packed = np.zeros((state.shape[0], M.SIZE))
    packed[:, M.PREV_HEIGHT_ERROR] = np.abs(task.target_position_enu_m[2] - state[:, S.POS][:, 2])
    return Memory(packed)


def termination(task: TaskConfig, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(crashed, out_of_bounds), each (N,) bool: either ends the episode as a failure (touching
    the floor of the bounds counts)."""
    state = _rows(state)
    crashed = np.empty(state.shape[0], dtype=np.bool_)
    out = np.empty(state.shape[0], dtype=np.bool_)
    kernels.terminate_batch(task.kernel_array, state, crashed, out)
    return crashed, out


def step_reward(
    task: TaskConfig, state: np.ndarray, memory: Memory, failed: np.ndarray
) -> tuple[np.ndarray, Memory]:
    """Reward (N,) for the control step that ended in `state`, and the updated memory.

    `failed` marks episodes that ended this step by crash or leaving the bounds. hover: the
    paper's eq. (2), -sum|p - target| (or Udacity's 1 - 0.3 sum|p - target|); takeoff: the
    paper's TOR (TakeoffReward); an early end costs the worst in-bounds step reward for every
    remaining step (penalize_early_end)."""
    state = _rows(state)
    packed = memory.packed.copy()
    reward = np.empty(state.shape[0])
    kernels.reward_batch(task.kernel_array, state, packed, np.ascontiguousarray(failed, dtype=np.bool_), reward)
    return reward, Memory(packed)


def truncation(task: TaskConfig, memory: Memory) -> np.ndarray:
    """(N,) bool: the episode has run its full length."""
    return memory.packed[:, M.STEP] >= task.max_steps


def rms_error_second_half_m(memory: Memory) -> np.ndarray:
    """RMS position error over the second half of the episode (nan before it started)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(memory.packed[:, M.SQ_ERROR_SUM] / memory.packed[:, M.SQ_ERROR_COUNT])


def success(task: TaskConfig, state: np.ndarray, memory: Memory, failed: np.ndarray) -> np.ndarray:
    """(N,) bool, meaningful on an episode's last step: the task's success criterion.

    hover: never crashed or out of bounds, RMS position error over the second half <= 0.10 m.
    takeoff: no crash, final height error <= 1 m and <= 2 m over the final 2 s."""
    state = _rows(state)
    out = np.empty(state.shape[0], dtype=np.bool_)
    kernels.success_batch(task.kernel_array, state, memory.packed, np.ascontiguousarray(failed, dtype=np.bool_), out)
    return out
