"""The native batched VectorEnv of the arsquad tasks: all N quadrotors in one dynamics call.

Equal to N single QuadEnvs in gymnasium's SyncVectorEnv, step by step: sub-env i is seeded
from seed + i, autoreset is NEXT_STEP, infos carry the same keys and `_key` masks.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from arsquad.envs.spec import action_space, make_spec, observation_space, to_space
from arsquad.sim.layout import S
from arsquad.tasks import core, episode

RESETS_AHEAD = 32  # starts an env makes at once (see QuadVectorEnv._restart)


class QuadVectorEnv(VectorEnv):
    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        task="hover",
        vehicle="udacity",
        control="motors",
        randomize_init=None,
        **task_overrides,
    ):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.spec_ = make_spec(task, vehicle, control, randomize_init, **task_overrides)
        self.single_observation_space = observation_space(self.spec_.task)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._episodes: episode.Episodes | None = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._ahead: list[tuple[episode.Episodes, np.ndarray, int] | None] = [None] * self.num_envs

    @property
    def hover_action(self) -> np.ndarray:
        """(num_envs, 4) actions that hold level vehicles at rest."""
        return np.tile(self.spec_.hover_action.astype(np.float32), (self.num_envs, 1))

    def _restart(self, episodes: episode.Episodes, obs: np.ndarray, idx: np.ndarray) -> None:
        """Fresh episodes for the envs in idx, written into episodes and obs in place. Each env
        draws from its own generator; its starts are made RESETS_AHEAD at a time (the very draws
        that one reset after another would take, in one vectorised call)."""
        for i in idx:
            ahead = self._ahead[i]
            if ahead is None or ahead[2] == ahead[0].n:
                noise = core.sample_init_noise(self.spec_.task, self._rngs[i], RESETS_AHEAD)
                fresh, fresh_obs = episode.start_from_noise(self.spec_, noise)
                ahead = (fresh, fresh_obs, 0)
            fresh, fresh_obs, row = ahead
            episodes.assign([i], fresh.take([row]))
            obs[i] = fresh_obs[row]
            self._ahead[i] = (fresh, fresh_obs, row + 1)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"got {len(seeds)} seeds for {self.num_envs} envs")
        fresh_rng = [s is not None or self._episodes is None for s in seeds]
        self._rngs = [seeding.np_random(s)[0] if new else rng for s, new, rng in zip(seeds, fresh_rng, self._rngs)]
        self._ahead = [None if new else ahead for new, ahead in zip(fresh_rng, self._ahead)]
        everyone = np.arange(self.num_envs)
        self._episodes, obs = episode.start(self.spec_, np.zeros((self.num_envs, S.SIZE)))  # overwritten:
        self._restart(self._episodes, obs, everyone)
        self._autoreset[:] = False
        return to_space(obs, self.single_observation_space), self._infos(None, np.zeros(self.num_envs, dtype=bool))

    def step(self, actions):
        if self._episodes is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)
        r = episode.step(self.spec_, self._episodes, a)
        episodes, obs = r.episodes, r.obs
        reward, terminated, truncated = r.reward, r.terminated.copy(), r.truncated.copy()
        was_reset = self._autoreset.copy()
        if was_reset.any():
            # NEXT_STEP autoreset: envs that ended on the previous step start over, ignoring
            # this step's action, with reward 0 and no termination
            idx = np.flatnonzero(was_reset)
            self._restart(episodes, obs, idx)  # the step's episodes and obs are new arrays, ours alone
            reward = reward.copy()
            reward[idx], terminated[idx], truncated[idx] = 0.0, False, False
        self._episodes = episodes
        self._autoreset = terminated | truncated
        return to_space(obs, self.single_observation_space), reward, terminated, truncated, self._infos(r, was_reset)

    def _infos(self, r: episode.StepResult | None, was_reset: np.ndarray) -> dict[str, Any]:
        """Infos as SyncVectorEnv merges them: each key batched, with a `_key` mask."""
        everyone = np.ones(self.num_envs, dtype=bool)
        infos: dict[str, Any] = {}
        for key, value in episode.state_info(self.spec_, self._episodes).items():
            infos[key], infos[f"_{key}"] = value, everyone.copy()
        if r is None:
            return infos
        stepped = ~was_reset  # a reset env reports its reset info only
        if not stepped.any():
            return infos
        for key, value in (("crashed", r.crashed), ("out_of_bounds", r.out_of_bounds)):
            infos[key], infos[f"_{key}"] = np.where(stepped, value, False), stepped.copy()
        ended = stepped & (r.terminated | r.truncated)
        if ended.any():
            infos["success"], infos["_success"] = np.where(ended, r.success, False), ended
        return infos
