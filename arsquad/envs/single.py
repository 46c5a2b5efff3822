"""`arsquad/Hover-v0`, `arsquad/Takeoff-v0`: one quadrotor as a gymnasium Env.

A thin stateful shell over tasks.episode (batch of one): it owns the RNG, the episode state and
the reset. Observation: tasks.core.O (float32); action: normalised, see sim.control.

A step is one compiled call, the vector env's (envs.kernels.step_block) on a batch of one that
never autoresets: it updates the episode's rows in place and writes the observation, reward,
flags and info block into arrays prepared at the reset; only the observation and the info
block are new arrays each step (a caller may keep them). tests/envs checks it against
tasks.episode.step, step by step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from arsquad.envs import kernels as ek
from arsquad.envs.spec import action_space, make_spec, observation_space, to_space
from arsquad.sim.control import ACTION_SIZE
from arsquad.tasks import episode
from arsquad.tasks.core import O

_CRASHED, _OUT, _SUCCESS = ek.B.CRASHED, ek.B.OUT, ek.B.SUCCESS


class QuadEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, task="hover", vehicle="udacity", control="motors", randomize_init=None, **task_overrides):
        self.spec_ = spec = make_spec(task, vehicle, control, randomize_init, **task_overrides)
        self.observation_space = observation_space(spec.task)
        self.action_space = action_space()
        self._episodes: episode.Episodes | None = None
        self._shared = ek.shared_args(spec, self.observation_space)
        self._action = np.zeros((1, ACTION_SIZE))
        self._reward = np.zeros(1)
        self._terminated = np.zeros(1, dtype=bool)
        self._truncated = np.zeros(1, dtype=bool)
        self._flags = np.zeros((1, ek.B.SIZE), dtype=bool)
        self._rows: tuple = ()
        self._autoreset = np.zeros(1, dtype=bool)

    @property
    def hover_action(self) -> np.ndarray:
        """The action that holds a level vehicle at rest."""
        return self.spec_.hover_action.astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        e, obs = episode.reset(self.spec_, self.np_random, 1)
        self._episodes = e
        w = e.world
        # step_block's autoreset arguments: cleared before every step (the kernel sets it when an
        # episode ends), so its prepared starts (none) are never read
        self._autoreset = autoreset = np.zeros(1, dtype=bool)
        ahead_pos = np.zeros(1, dtype=np.int64)
        none = tuple(np.empty((1, 0) + a.shape[1:], a.dtype) for a in
                     (e.state, e.memory.packed, e.delay_steps, w.params, w.world, w.rng, w.history, e.sensed))  # fmt: skip
        self._rows = (e.state, e.past_commands, e.delay_steps, e.memory.packed, w.params, w.world, w.rng, w.history,
                      autoreset, ahead_pos) + none  # fmt: skip
        info = np.empty((1, ek.I.SIZE))
        ek.info_block(e.state, e.memory.packed, self.spec_.task.control_dt_s, info)
        return to_space(obs[0], self.observation_space), self._info(info[0])

    def step(self, action):
        if self._episodes is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action)
        if a.size != ACTION_SIZE:
            raise ValueError(f"actions must have shape (1, {ACTION_SIZE}), got {a.reshape(1, -1).shape}")
        self._action[0] = a.reshape(ACTION_SIZE)
        obs = np.empty((1, O.SIZE), dtype=np.float32)
        info = np.empty((1, ek.I.SIZE))
        flags = self._flags
        self._autoreset[0] = False  # a single env steps on past an episode's end (no autoreset)
        code = ek.step_block(*self._rows, self._action, obs, self._reward, self._terminated, self._truncated, info,
                             flags, False, *self._shared)  # fmt: skip
        if code == ek.BAD_ACTION:
            raise ValueError("actions must be finite (got NaN or inf)")
        terminated, truncated = bool(self._terminated[0]), bool(self._truncated[0])
        out = self._info(info[0])
        out["crashed"] = bool(flags[0, _CRASHED])
        out["out_of_bounds"] = bool(flags[0, _OUT])
        if terminated or truncated:
            out["success"] = bool(flags[0, _SUCCESS])
        return obs[0], float(self._reward[0]), terminated, truncated, out

    @staticmethod
    def _info(row: np.ndarray) -> dict[str, Any]:
        """The true state under tasks.episode.state_info's keys (views of this step's info row;
        the time a float)."""
        info = {key: row[col] for key, col in ek.STATE_KEYS}
        info["sim_time_s"] = float(info["sim_time_s"])
        return info
