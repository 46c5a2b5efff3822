"""The task definitions, written once as pure batched functions of (config, state, memory).

Used by the gymnasium envs, the ARS trainer and the MAVLink pilot alike, so a reward logged from
a MAVLink flight means what it means in training.

Observation (N, OBS_SIZE), world ENU, body FLU, SI units; slices in `O`:
  position_error_enu_m = position - target (3), velocity_enu_m_s (3),
  quaternion_wxyz body->world with w >= 0 (4), body_rates_flu_rad_s (3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arsquad.sim import frames
from arsquad.sim.dynamics import make_state
from arsquad.sim.layout import S
from arsquad.sim.vehicle import VehicleParams
from arsquad.tasks.config import TaskConfig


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
    """What a task remembers across the control steps of an episode, batched (N,)."""

    step: np.ndarray  # control steps taken
    prev_height_error_m: np.ndarray  # |target z - z| after the previous step (takeoff)
    crossed: np.ndarray  # reached the target height at least once (takeoff)
    sq_error_sum_m2: np.ndarray  # sum of squared position errors over the second half (hover)
    sq_error_count: np.ndarray
    window_max_height_error_m: np.ndarray  # max |target z - z| over the final window (takeoff)

    def take(self, idx) -> "Memory":
        return Memory(**{k: v[idx] for k, v in self.__dict__.items()})

    def put(self, idx, other: "Memory") -> "Memory":
        """A copy with rows idx replaced by other's rows."""
        out = {}
        for k, v in self.__dict__.items():
            v = v.copy()
            v[idx] = getattr(other, k)
            out[k] = v
        return Memory(**out)


START_NOISE_SIZE = 12  # position (3), velocity (3), roll/pitch (2), yaw (1), body rates (3)
DELAY_NOISE = START_NOISE_SIZE  # the column of the action-delay draw
INIT_NOISE_SIZE = START_NOISE_SIZE + 1


def sample_init_noise(task: TaskConfig, rng: np.random.Generator | None, n: int = 1) -> np.ndarray:
    """(n, INIT_NOISE_SIZE) uniform draws in [-1, 1] for randomised starts and action delays
    (zeros where the task does not randomise). The only use of the RNG in a reset, so one
    generator per env reproduces the same starts whether the envs are stepped alone or in a
    batch; a task without a delay range draws exactly what it drew before delays existed."""
    width = START_NOISE_SIZE * task.randomize_init + task.randomize_action_delay
    noise = np.zeros((n, INIT_NOISE_SIZE))
    if width == 0:
        return noise
    if rng is None:
        raise ValueError("randomize_init and an action_delay_s range need a random generator")
    draws = rng.uniform(-1.0, 1.0, (n, width))
    if task.randomize_init:
        noise[:, :START_NOISE_SIZE] = draws[:, :START_NOISE_SIZE]
    if task.randomize_action_delay:
        noise[:, DELAY_NOISE] = draws[:, -1]
    return noise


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


def observation(task: TaskConfig, state: np.ndarray) -> np.ndarray:
    """The policy's input (N, O.SIZE) for states (N, S.SIZE)."""
    obs = np.empty((state.shape[0], O.SIZE), dtype=np.float64)
    obs[:, O.POS_ERR] = state[:, S.POS] - task.target_enu_m
    obs[:, O.VEL] = state[:, S.VEL]
    obs[:, O.QUAT] = frames.quat_canonical(state[:, S.QUAT])
    obs[:, O.RATES] = state[:, S.RATES]
    return obs


def initial_memory(task: TaskConfig, state: np.ndarray) -> Memory:
    n = state.shape[0]
    return Memory(
        step=np.zeros(n, dtype=np.int64),
        prev_height_error_m=np.abs(task.target_position_enu_m[2] - state[:, S.POS][:, 2]),
        crossed=np.zeros(n, dtype=bool),
        sq_error_sum_m2=np.zeros(n),
        sq_error_count=np.zeros(n, dtype=np.int64),
        window_max_height_error_m=np.zeros(n),
    )


def termination(task: TaskConfig, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(crashed, out_of_bounds), each (N,) bool: either ends the episode as a failure."""
    crashed = state[:, S.CRASHED] > 0.5
    p = state[:, S.POS]
    out = ((p <= task.bounds_min_enu_arr) | (p > task.bounds_max_enu_arr)).any(axis=1)  # the floor counts
    return crashed, out


def step_reward(
    task: TaskConfig, state: np.ndarray, memory: Memory, failed: np.ndarray
) -> tuple[np.ndarray, Memory]:
    """Reward (N,) for the control step that ended in `state`, and the updated memory.

    `failed` marks episodes that ended this step by crash or leaving the bounds."""
    err = state[:, S.POS] - task.target_enu_m
    dist = np.abs(err).sum(axis=1)
    height_error = np.abs(err[:, 2])
    step = memory.step + 1
    if task.name == "hover":
        # eq. (2): R = R - sum|(x, y, z) - (tx, ty, tz)|; Udacity: 1 - 0.3 sum|...|
        weight, offset = (1.0, 0.0) if task.reward == "l1" else (0.3, 1.0)
        reward = offset - weight * dist
        worst = offset - weight * task.max_distance_l1_m
        crossed = memory.crossed
    else:
        tor = task.takeoff
        change = height_error - memory.prev_height_error_m
        reward = np.where(change < -tor.deadband_m, tor.closing_reward, 0.0)
        reward = reward - np.where(change > tor.deadband_m, tor.opening_penalty, 0.0)
        first_cross = (err[:, 2] >= 0.0) & ~memory.crossed
        reward = reward + np.where(first_cross, tor.crossing_bonus, 0.0) - tor.distance_weight * dist
        reward = reward + np.where(height_error <= tor.hold_radius_m, tor.hold_bonus, 0.0)
        worst = -tor.opening_penalty - tor.distance_weight * task.max_distance_l1_m
        crossed = memory.crossed | first_cross
    if task.penalize_early_end and failed.any():
        # every remaining step costs the worst reward a step inside the bounds can earn
        remaining = np.where(failed, task.max_steps - step, 0)
        reward = reward + remaining * min(worst, 0.0)
    # success bookkeeping
    second_half = step > task.max_steps // 2
    if second_half.any():
        sq_error_sum = memory.sq_error_sum_m2 + np.where(second_half, np.einsum("ij,ij->i", err, err), 0.0)
    else:
        sq_error_sum = memory.sq_error_sum_m2
    if task.name == "takeoff":  # the final window is takeoff's criterion only
        in_window = step > task.max_steps - task.takeoff_window_steps
        window_max = np.where(in_window, np.maximum(memory.window_max_height_error_m, height_error), 0.0)
    else:
        window_max = memory.window_max_height_error_m
    new_memory = Memory(
        step=step,
        prev_height_error_m=height_error,
        crossed=crossed,
        sq_error_sum_m2=sq_error_sum,
        sq_error_count=memory.sq_error_count + second_half,
        window_max_height_error_m=window_max,
    )
    return reward, new_memory


def truncation(task: TaskConfig, memory: Memory) -> np.ndarray:
    """(N,) bool: the episode has run its full length."""
    return memory.step >= task.max_steps


def rms_error_second_half_m(memory: Memory) -> np.ndarray:
    """RMS position error over the second half of the episode (nan before it started)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(memory.sq_error_sum_m2 / memory.sq_error_count)


def success(task: TaskConfig, state: np.ndarray, memory: Memory, failed: np.ndarray) -> np.ndarray:
    """(N,) bool, meaningful on an episode's last step: the task's success criterion.

    hover: never crashed or out of bounds, RMS position error over the second half <= 0.10 m.
    takeoff: no crash, final height error <= 1 m and <= 2 m over the final 2 s."""
    complete = (memory.step >= task.max_steps) & ~failed
    if task.name == "hover":
        rms = rms_error_second_half_m(memory)
        return complete & (rms <= task.hover_rms_error_m)
    final_error = np.abs(task.target_position_enu_m[2] - state[:, S.POS][:, 2])
    return (
        complete
        & (final_error <= task.takeoff_final_error_m)
        & (memory.window_max_height_error_m <= task.takeoff_window_error_m)
    )
