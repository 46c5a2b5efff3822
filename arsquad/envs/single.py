"""`arsquad/Hover-v0`, `arsquad/Takeoff-v0`: one quadrotor as a gymnasium Env.

A thin stateful shell over tasks.episode (batch of one): it owns the RNG, the episode state and
the reset. Observation: tasks.core.O (float32); action: normalised, see sim.control.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from arsquad.envs.spec import action_space, make_spec, observation_space, to_space
from arsquad.tasks import episode


class QuadEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, task="hover", vehicle="udacity", control="motors", randomize_init=None, **task_overrides):
        self.spec_ = make_spec(task, vehicle, control, randomize_init, **task_overrides)
        self.observation_space = observation_space(self.spec_.task)
        self.action_space = action_space()
        self._episodes: episode.Episodes | None = None

    @property
    def hover_action(self) -> np.ndarray:
        """The action that holds a level vehicle at rest."""
        return self.spec_.hover_action.astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._episodes, obs = episode.reset(self.spec_, self.np_random, 1)
        return to_space(obs[0], self.observation_space), self._info(None)

    def step(self, action):
        if self._episodes is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(1, -1)
        r = episode.step(self.spec_, self._episodes, a)
        self._episodes = r.episodes
        return (
            to_space(r.obs[0], self.observation_space),
            float(r.reward[0]),
            bool(r.terminated[0]),
            bool(r.truncated[0]),
            self._info(r),
        )

    def _info(self, r: episode.StepResult | None) -> dict[str, Any]:
        info = {k: v[0] for k, v in episode.state_info(self.spec_, self._episodes).items()}
        info["sim_time_s"] = float(info["sim_time_s"])
        if r is not None:
            info["crashed"] = bool(r.crashed[0])
            info["out_of_bounds"] = bool(r.out_of_bounds[0])
            if r.terminated[0] or r.truncated[0]:
                info["success"] = bool(r.success[0])
        return info
