"""The native batched VectorEnv of the arsquad tasks: all N quadrotors in one compiled call per step.

Equal to N single QuadEnvs in gymnasium's SyncVectorEnv, step by step: sub-env i is seeded
from seed + i, autoreset is NEXT_STEP, infos carry the same keys and `_key` masks. A step is one
call of envs.kernels.step_block (autoreset, action, physics, task, float32 observation, infos);
Python only turns its output blocks into the gymnasium return values.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from arsquad.envs import kernels as ek
from arsquad.envs.spec import action_space, make_spec, observation_space, to_space
from arsquad.sim import dynamics
from arsquad.sim.layout import S
from arsquad.tasks import core, episode
from arsquad.tasks.kernels import M

RESETS_AHEAD = 32  # starts an env prepares at once (see QuadVectorEnv._prepare_starts)
# a step of fewer environments stays on one thread (tools/bench_sim.py --crossover)
PARALLEL_MIN_ENVS = episode.PARALLEL_MIN_ENVS
# the info block's state keys: (key, its `_key` mask's key, the block's column or columns)
_STATE_MASK_KEYS = tuple((key, f"_{key}", col) for key, col in ek.STATE_KEYS)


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
        self.num_envs = n = int(num_envs)
        self.spec_ = spec = make_spec(task, vehicle, control, randomize_init, **task_overrides)
        self.single_observation_space = observation_space(spec.task)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._rngs = [seeding.np_random(None)[0] for _ in range(n)]
        self._episodes: episode.Episodes | None = None
        self._autoreset = np.zeros(n, dtype=bool)
        # each env's prepared starts (RESETS_AHEAD at a time, drawn from its own generator):
        # state, task memory, action delay, first observation; _ahead_pos[i] the next one to use
        self._ahead_state = np.empty((n, RESETS_AHEAD, S.SIZE))
        self._ahead_mem = np.empty((n, RESETS_AHEAD, M.SIZE))
        self._ahead_delay = np.empty((n, RESETS_AHEAD), dtype=np.int64)
        self._ahead_obs = np.empty((n, RESETS_AHEAD, core.O.SIZE))
        # and its world: vehicle parameters, world row, generator, observation history
        self._ahead_params = np.empty((n, RESETS_AHEAD, spec.params.kernel_array.size))
        self._ahead_world = np.empty((n, RESETS_AHEAD, core.W.SIZE))
        self._ahead_rng = np.empty((n, RESETS_AHEAD), dtype=np.uint64)
        self._ahead_hist = np.empty((n, RESETS_AHEAD, spec.task.max_observation_delay_steps + 1, core.O.SIZE))
        self._ahead_pos = np.full(n, RESETS_AHEAD, dtype=np.int64)
        self._hover_cmd = np.ascontiguousarray(spec.hover_command[0])
        self._shared = ek.shared_args(spec, self.single_observation_space)

    @property
    def hover_action(self) -> np.ndarray:
        """(num_envs, 4) actions that hold level vehicles at rest."""
        return np.tile(self.spec_.hover_action.astype(np.float32), (self.num_envs, 1))

    def _prepare_starts(self, idx) -> None:
        """RESETS_AHEAD fresh starts for each env in idx, from its own generator: the very draws
        that one reset after another would take, in one vectorised call per env."""
        for i in idx:
            noise = core.sample_init_noise(self.spec_.task, self._rngs[i], RESETS_AHEAD)
            fresh, fresh_obs = episode.start_from_noise(self.spec_, noise)
            self._ahead_state[i], self._ahead_mem[i] = fresh.state, fresh.memory.packed
            self._ahead_delay[i], self._ahead_obs[i] = fresh.delay_steps, fresh_obs
            w = fresh.world
            self._ahead_params[i], self._ahead_world[i], self._ahead_rng[i], self._ahead_hist[i] = w.params, w.world, w.rng, w.history
            self._ahead_pos[i] = 0

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"got {len(seeds)} seeds for {n} envs")
        fresh_rng = [s is not None or self._episodes is None for s in seeds]
        self._rngs = [seeding.np_random(s)[0] if new else rng for s, new, rng in zip(seeds, fresh_rng, self._rngs)]
        self._ahead_pos[np.asarray(fresh_rng, dtype=bool)] = RESETS_AHEAD  # a new generator: new starts
        self._prepare_starts(np.flatnonzero(self._ahead_pos >= RESETS_AHEAD))
        rows, pos = np.arange(n), self._ahead_pos
        past = np.broadcast_to(self._hover_cmd, (n, self.spec_.command_queue_size, 4)).copy()
        world = core.World(self._ahead_params[rows, pos], self._ahead_world[rows, pos], self._ahead_rng[rows, pos],
                           self._ahead_hist[rows, pos])  # fmt: skip
        obs = self._ahead_obs[rows, pos]
        self._episodes = episode.Episodes(
            self._ahead_state[rows, pos], core.Memory(self._ahead_mem[rows, pos]), self._ahead_delay[rows, pos], past,
            world, obs.copy(),
        )  # fmt: skip
        e = self._episodes  # the rows every step updates in place, in step_block's order
        self._rows = (e.state, e.past_commands, e.delay_steps, e.memory.packed, world.params, world.world, world.rng,
                      world.history, self._autoreset, self._ahead_pos, self._ahead_state, self._ahead_mem,
                      self._ahead_delay, self._ahead_params, self._ahead_world, self._ahead_rng, self._ahead_hist,
                      self._ahead_obs)  # fmt: skip
        self._ahead_pos += 1
        self._autoreset[:] = False
        info = np.empty((n, ek.I.SIZE))
        ek.info_block(self._episodes.state, self._episodes.memory.packed, self.spec_.task.control_dt_s, info)
        return to_space(obs, self.single_observation_space), self._state_infos(info)

    def step(self, actions):
        eps = self._episodes
        if eps is None:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (n, 4):
            a = a.reshape(n, -1)
            if a.shape != (n, 4):
                raise ValueError(f"actions must have shape ({n}, 4), got {np.shape(actions)}")
        if not a.flags.c_contiguous:
            a = np.ascontiguousarray(a)
        obs = np.empty((n, core.O.SIZE), dtype=np.float32)
        reward = np.empty(n)
        terminated, truncated = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        info = np.empty((n, ek.I.SIZE))
        flags = np.empty((n, ek.B.SIZE), dtype=bool)
        threaded = n >= PARALLEL_MIN_ENVS and dynamics.thread_count() > 1
        while True:
            if not threaded:
                code = ek.step_block(*self._rows, a, obs, reward, terminated, truncated, info, flags, False, *self._shared)
            else:  # blocks of rows on threads: checked on the whole batch first, so no block fails
                code = ek.check_step(a, self._autoreset, self._ahead_pos, RESETS_AHEAD)
                if code == 0:
                    rows = self._rows + (a, obs, reward, terminated, truncated, info, flags)
                    code = sum(dynamics.run_in_blocks(ek.step_block, n, PARALLEL_MIN_ENVS, rows, (True,) + self._shared))
            if code != ek.NEED_STARTS:
                break
            # an env about to start over has used up its prepared starts: prepare more, call again
            self._prepare_starts(np.flatnonzero(self._autoreset & (self._ahead_pos >= RESETS_AHEAD)))
        if code == ek.BAD_ACTION:
            raise ValueError("actions must be finite (got NaN or inf)")
        infos = self._state_infos(info)
        if code > 0:  # some envs stepped (the others were autoreset: they report the reset's keys only)
            stepped = flags[:, ek.B.STEPPED]
            infos["crashed"], infos["_crashed"] = flags[:, ek.B.CRASHED], stepped
            infos["out_of_bounds"], infos["_out_of_bounds"] = flags[:, ek.B.OUT], stepped.copy()
            if code >= ek.ENDED:
                infos["success"], infos["_success"] = flags[:, ek.B.SUCCESS], flags[:, ek.B.ENDED]
        return obs, reward, terminated, truncated, infos

    def _state_infos(self, info: np.ndarray) -> dict[str, Any]:
        """The true state under named keys (tasks.episode.state_info's), batched, each with its
        `_key` mask (all True), as SyncVectorEnv merges them."""
        everyone = np.empty((len(_STATE_MASK_KEYS), self.num_envs), dtype=bool)
        everyone.fill(True)  # (np.ones costs three times as much here: a few us of a step's 20-50)
        infos: dict[str, Any] = {}
        for (key, mask_key, col), mask in zip(_STATE_MASK_KEYS, everyone):
            infos[key] = info[:, col]
            infos[mask_key] = mask
        return infos
