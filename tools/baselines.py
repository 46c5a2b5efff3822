"""Baselines on the same environments as ARS (issue 6, item 3): SB3 DDPG (the paper's comparison),
TD3 and PPO, sb3-contrib's ARS, and arsquad's own ARS, each trained on the hover and takeoff tasks
of the Udacity vehicle and evaluated on the same episodes with the same success criterion.

Needs the optional extra: `pip install torch==2.13.0` first, then `pip install -e ".[baselines]"`.

Protocol, the same for every algorithm:
- environment: the training config's (TASKS below): `gym.make("arsquad/Hover-v0" | "arsquad/Takeoff-v0",
  vehicle, control, randomize_init, **task_overrides)`, the very spec `arsquad train` uses;
- evaluation: the config's EvalConfig (100 episodes from seed 1_000_003, success target 0.95),
  run through arsquad.tasks.rollout with the agent's deterministic action (`predict`), so the
  starts and the success test (tasks.core.success) are those of ARS's own evaluation;
- budget: the paper's 1000 training episodes are recorded (the first evaluation at or after
  1000 episodes), and training goes on until the evaluation reaches the target or the stated
  wall-clock limit (--limit-s, per task) runs out, whichever comes first;
- evaluated every `eval_every` env steps (HYPERPARAMETERS), wall time includes evaluations;
- one process, torch on one thread (torch.set_num_threads(1)).

Usage:
  python tools/baselines.py --algos ddpg td3 ppo ars-sb3 arsquad --tasks hover takeoff --seeds 5 \
      --limit-s hover=20 takeoff=40 --out runs/baselines
writes results.csv / results.md (one row per run), summary.md (per algorithm and task) and
per run curves/<algo>-<task>-seed<s>.npz (evaluation curve, training episode returns and, with
--record, training episode positions for the figures).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

# tasks of the study: the training config whose environment and evaluation every algorithm uses
TASKS = {"hover": "hover-udacity-motors", "takeoff": "takeoff-udacity-motors"}
PAPER_EPISODES = 1000  # the paper's budget (Section IV.A: 1000 episodes per agent)

# Hyperparameters (SB3 keyword arguments), one place for all of them. DDPG/TD3 use a 64x64 MLP
# instead of SB3's default 400x300: 2.5x faster here (about 250 env steps/s on one core) at the
# same number of updates per step; everything else is the SB3 default unless noted.
HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    "ddpg": {
        "learning_rate": 1e-3, "buffer_size": 1_000_000, "learning_starts": 100, "batch_size": 256,
        "tau": 0.005, "gamma": 0.99, "train_freq": 1, "gradient_steps": 1,
        "action_noise_std": 0.1,  # Gaussian exploration noise on the [-1, 1] actions
        "net_arch": [64, 64], "eval_every": 1_000,
    },
    "td3": {
        "learning_rate": 1e-3, "buffer_size": 1_000_000, "learning_starts": 100, "batch_size": 256,
        "tau": 0.005, "gamma": 0.99, "train_freq": 1, "gradient_steps": 1, "policy_delay": 2,
        "target_policy_noise": 0.2, "target_noise_clip": 0.5, "action_noise_std": 0.1,
        "net_arch": [64, 64], "eval_every": 1_000,
    },
    "ppo": {
        "learning_rate": 3e-4, "n_steps": 2048, "batch_size": 64, "n_epochs": 10, "gamma": 0.99,
        "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0, "net_arch": [64, 64],
        "eval_every": 4_096,
    },
    # the project's hover/takeoff ARS settings (N = 32, b = 16, alpha = nu = 0.03); sb3-contrib's
    # ARS has no state normaliser (ARS V1-t) and a linear policy with a bias, squashed by tanh
    "ars-sb3": {
        "n_delta": 32, "n_top": 16, "learning_rate": 0.03, "delta_std": 0.03, "zero_policy": True,
        "alive_bonus_offset": 0.0, "n_eval_episodes": 1, "eval_every": 16_000,
    },
    # arsquad's ARS V2-t with the training config's own hyperparameters; evaluated every 5 iterations
    "arsquad": {"eval_every_iterations": 5},
}
ALGOS = tuple(HYPERPARAMETERS)
RESULT_COLUMNS = (
    "algo", "task", "seed", "success", "episodes_to_success", "steps_to_success", "wall_s_to_success",
    "success_at_1000_episodes", "final_success_rate", "final_mean_return", "episodes", "timesteps",
    "wall_s", "limit_s", "stop",
)  # fmt: skip


# ---- environment and evaluation ----------------------------------------------------------------
def train_config(task: str):
    from arsquad.ars.config import load_train_config

    return load_train_config(TASKS[task])


def make_env(cfg, recorder: "EpisodeRecorder | None" = None):
    """The gymnasium env of a training config (the spec ARS trains in), optionally recorded."""
    import gymnasium as gym

    import arsquad  # noqa: F401  (registers the envs)

    env_id = {"hover": "arsquad/Hover-v0", "takeoff": "arsquad/Takeoff-v0"}[cfg.task]
    env = gym.make(env_id, vehicle=cfg.vehicle, control=cfg.control, randomize_init=cfg.randomize_init,
                   **cfg.task_overrides)  # fmt: skip
    return env if recorder is None else RecordEpisodes(env, recorder)


@dataclass
class EpisodeRecorder:
    """Training episodes as the agent flew them: returns, lengths, success, positions (optional)."""

    keep_positions: bool = False
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)  # (T+1, 3) per episode, ENU m

    @property
    def episodes(self) -> int:
        return len(self.returns)

    def add(self, ret: float, length: int, success: bool, positions: np.ndarray | None = None) -> None:
        self.returns.append(float(ret))
        self.lengths.append(int(length))
        self.success.append(bool(success))
        if self.keep_positions and positions is not None:
            self.positions.append(np.asarray(positions, dtype=np.float32))


def _record_episodes_wrapper():
    import gymnasium as gym

    class _RecordEpisodes(gym.Wrapper):
        def __init__(self, env, recorder: EpisodeRecorder) -> None:
            super().__init__(env)
            self.recorder = recorder
            self._ret, self._len, self._pos = 0.0, 0, []

        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            self._ret, self._len = 0.0, 0
            self._pos = [info["position_m"].copy()] if self.recorder.keep_positions else []
            return obs, info

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            self._ret += reward
            self._len += 1
            if self.recorder.keep_positions:
                self._pos.append(info["position_m"].copy())
            if terminated or truncated:
                pos = np.array(self._pos) if self._pos else None
                self.recorder.add(self._ret, self._len, info.get("success", False), pos)
            return obs, reward, terminated, truncated, info

    return _RecordEpisodes


def RecordEpisodes(env, recorder: EpisodeRecorder):
    """A gymnasium wrapper that reports every finished training episode to `recorder`."""
    return _record_episodes_wrapper()(env, recorder)


def sb3_batch_policy(model, observation_space) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """An SB3 model's deterministic action as an arsquad BatchPolicy: the observation is turned
    into what the gym env would have given it (float32, clipped to the space) first."""
    from arsquad.envs.spec import to_space

    def policy(obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        action, _ = model.predict(to_space(obs, observation_space), deterministic=True)
        return np.asarray(action, dtype=np.float64).reshape(len(idx), -1)

    return policy


def evaluate_batch_policy(cfg, policy) -> dict:
    """The ARS evaluation for any policy: cfg.eval.episodes episodes from cfg.eval.seed through
    arsquad.tasks.rollout, success by tasks.core.success (the summary `arsquad eval` prints)."""
    from arsquad.ars.evaluate import Evaluation
    from arsquad.ars.trainer import build_spec
    from arsquad.tasks import episode, rollout

    spec = build_spec(cfg)
    eps, obs = episode.reset(spec, np.random.default_rng(cfg.eval.seed), cfg.eval.episodes)
    result = rollout.rollout(spec, policy, eps, obs)
    return Evaluation(result, int(np.argmax(result.returns))).summary()


# ---- one run -----------------------------------------------------------------------------------
@dataclass
class RunOutcome:
    row: dict
    curve: list[dict]  # one entry per evaluation: episodes, timesteps, wall_s, success_rate, mean_return
    recorder: EpisodeRecorder


class _Clock:
    """Stops a run: success, or the wall-clock limit."""

    def __init__(self, cfg, limit_s: float, max_episodes: int | None = None) -> None:
        self.cfg, self.limit_s, self.max_episodes = cfg, limit_s, max_episodes
        self.t0 = time.perf_counter()
        self.curve: list[dict] = []

    def wall(self) -> float:
        return time.perf_counter() - self.t0

    def evaluate(self, policy, episodes: int, timesteps: int) -> bool:
        """Evaluate; True when training should stop."""
        s = evaluate_batch_policy(self.cfg, policy)
        self.curve.append({"episodes": episodes, "timesteps": timesteps, "wall_s": self.wall(),
                           "success_rate": s["success_rate"], "mean_return": s["mean_return"],
                           "eval_episodes": s["episodes"]})  # fmt: skip
        capped = self.max_episodes is not None and episodes >= self.max_episodes
        return self.success() or self.wall() >= self.limit_s or capped

    def success(self) -> bool:
        return bool(self.curve) and self.curve[-1]["success_rate"] >= self.cfg.eval.success_target


def build_sb3(algo: str, env, seed: int):
    """The SB3 / sb3-contrib model for `algo` with HYPERPARAMETERS."""
    import torch

    torch.set_num_threads(1)
    hp = {k: v for k, v in HYPERPARAMETERS[algo].items() if not k.startswith("eval_every")}
    common = {"seed": seed, "device": "cpu", "verbose": 0}
    if algo in ("ddpg", "td3"):
        from stable_baselines3 import DDPG, TD3
        from stable_baselines3.common.noise import NormalActionNoise

        n = env.action_space.shape[0]
        noise = NormalActionNoise(np.zeros(n), hp.pop("action_noise_std") * np.ones(n))
        net = hp.pop("net_arch")
        cls = DDPG if algo == "ddpg" else TD3
        return cls("MlpPolicy", env, action_noise=noise, policy_kwargs={"net_arch": net}, **hp, **common)
    if algo == "ppo":
        from stable_baselines3 import PPO

        net = hp.pop("net_arch")
        return PPO("MlpPolicy", env, policy_kwargs={"net_arch": {"pi": net, "vf": net}}, **hp, **common)
    if algo == "ars-sb3":
        from sb3_contrib import ARS

        return ARS("LinearPolicy", env, **hp, **common)
    raise ValueError(f"not an SB3 algorithm: {algo}")


def run_sb3(algo: str, task: str, seed: int, limit_s: float, record: bool = False, cfg=None,
            max_episodes: int | None = None) -> RunOutcome:
    """Train an SB3 agent in chunks of eval_every env steps, evaluating after each chunk."""
    cfg = cfg or train_config(task)
    recorder = EpisodeRecorder(keep_positions=record)
    env = make_env(cfg, recorder)
    clock = _Clock(cfg, limit_s, max_episodes)
    model = build_sb3(algo, env, seed)
    policy = sb3_batch_policy(model, env.observation_space)
    chunk = HYPERPARAMETERS[algo]["eval_every"]
    while True:
        model.learn(chunk, reset_num_timesteps=False)
        if clock.evaluate(policy, recorder.episodes, int(model.num_timesteps)):
            break
    env.close()
    return RunOutcome(_row(algo, task, seed, limit_s, clock), clock.curve, recorder)


def run_arsquad(task: str, seed: int, limit_s: float, record: bool = False, cfg=None,
                max_episodes: int | None = None) -> RunOutcome:
    """arsquad's ARS on the config's own hyperparameters, evaluated the same way as the others."""
    from arsquad.ars import algorithm
    from arsquad.ars.trainer import Trainer, make_policy
    from arsquad.ars.policy import act

    cfg = dataclasses.replace(cfg or train_config(task), seed=seed)
    trainer = Trainer(cfg, Path("/nonexistent"))  # no run folder: nothing is written
    recorder = EpisodeRecorder(keep_positions=record)
    clock = _Clock(cfg, limit_s, max_episodes)
    state, every = trainer.state, HYPERPARAMETERS["arsquad"]["eval_every_iterations"]
    while True:
        for _ in range(every):
            with _recording(recorder, cfg.task):
                state, log = algorithm.iterate(state, cfg.ars, trainer.table, trainer.backend)
            if not record:  # per-episode returns of the perturbed rollouts (k = 1, no shift)
                for r in log.rewards:
                    recorder.add(r, 0, False)
        pol = make_policy(trainer.spec, cfg, state, {})
        if clock.evaluate(lambda o, idx: act(pol, o), recorder.episodes, state.timesteps):
            break
        if state.iteration >= cfg.ars.iterations:
            break
    return RunOutcome(_row("arsquad", task, seed, limit_s, clock), clock.curve, recorder)


class _recording:
    """While active (with a recorder that keeps positions), record every training rollout of
    arsquad's LocalBackend: its fused rollout is swapped for one that traces all episodes."""

    def __init__(self, recorder: EpisodeRecorder, task: str) -> None:
        self.recorder = recorder

    def __enter__(self):
        if not self.recorder.keep_positions:
            return self
        from arsquad.ars import backend
        from arsquad.ars import fused as real

        recorder = self.recorder

        class Proxy:
            state_statistics = staticmethod(real.state_statistics)

            @staticmethod
            def rollout_linear(spec, episodes, *args, **kwargs):
                res, seen = real.rollout_linear(spec, episodes, *args, **{**kwargs, "record": range(episodes.n)})
                for i in range(episodes.n):
                    recorder.add(res.returns[i], res.steps[i], res.success[i], res.traces[i].position_enu_m)
                return res, seen

        self._saved = backend.fused
        backend.fused = Proxy
        return self

    def __exit__(self, *exc):
        if self.recorder.keep_positions:
            from arsquad.ars import backend

            backend.fused = self._saved
        return False


def _row(algo: str, task: str, seed: int, limit_s: float, clock: _Clock) -> dict:
    curve = clock.curve
    first = next((c for c in curve if c["success_rate"] >= clock.cfg.eval.success_target), None)
    at_budget = next((c for c in curve if c["episodes"] >= PAPER_EPISODES), None)
    last = curve[-1]
    capped = clock.max_episodes is not None and last["episodes"] >= clock.max_episodes
    return {
        "algo": algo, "task": task, "seed": seed, "success": first is not None,
        "episodes_to_success": first["episodes"] if first else "",
        "steps_to_success": first["timesteps"] if first else "",
        "wall_s_to_success": round(first["wall_s"], 2) if first else "",
        "success_at_1000_episodes": at_budget["success_rate"] if at_budget else "",
        "final_success_rate": last["success_rate"], "final_mean_return": last["mean_return"],
        "episodes": last["episodes"], "timesteps": last["timesteps"], "wall_s": round(last["wall_s"], 2),
        "limit_s": limit_s, "stop": "success" if first else ("episodes" if capped else "limit"),
    }  # fmt: skip


def run(algo: str, task: str, seed: int, limit_s: float, record: bool = False, cfg=None,
        max_episodes: int | None = None) -> RunOutcome:
    """One training run under the protocol: until success, the wall-clock limit or max_episodes."""
    if algo == "arsquad":
        return run_arsquad(task, seed, limit_s, record, cfg, max_episodes)
    return run_sb3(algo, task, seed, limit_s, record, cfg, max_episodes)


# ---- tables ------------------------------------------------------------------------------------
def summary_rows(rows: list[dict]) -> list[dict]:
    """Per (algo, task): runs, successes, median wall/steps/episodes to success, final rate."""
    out = []
    for algo, task in dict.fromkeys((r["algo"], r["task"]) for r in rows):
        mine = [r for r in rows if r["algo"] == algo and r["task"] == task]
        ok = [r for r in mine if r["success"]]
        med = lambda k: float(np.median([float(r[k]) for r in ok])) if ok else math.nan  # noqa: E731
        out.append({
            "algo": algo, "task": task, "runs": len(mine), "successes": len(ok),
            "median_episodes_to_success": med("episodes_to_success"),
            "median_steps_to_success": med("steps_to_success"),
            "median_wall_s_to_success": med("wall_s_to_success"),
            "mean_final_success_rate": float(np.mean([r["final_success_rate"] for r in mine])),
            "mean_final_return": float(np.mean([r["final_mean_return"] for r in mine])),
            "median_episodes_run": float(np.median([r["episodes"] for r in mine])),
            "median_steps_run": float(np.median([r["timesteps"] for r in mine])),
            "limit_s": mine[0]["limit_s"],
        })  # fmt: skip
    return out


def write_results(out: Path, rows: list[dict]) -> None:
    from arsquad.ars.policy import atomic_write_text
    from arsquad.ars.sweep import csv_text, markdown_table

    atomic_write_text(out / "results.csv", csv_text(rows, RESULT_COLUMNS))
    atomic_write_text(out / "results.md", markdown_table(rows, RESULT_COLUMNS))
    summary = summary_rows(rows)
    atomic_write_text(out / "summary.md", markdown_table(summary, list(summary[0]) if summary else []))


def save_curves(path: Path, outcome: RunOutcome) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = outcome.recorder
    arrays = {
        "eval_" + k: np.array([c[k] for c in outcome.curve]) for k in ("episodes", "timesteps", "wall_s", "success_rate", "mean_return")
    }
    arrays["episode_returns"] = np.array(rec.returns)
    arrays["episode_lengths"] = np.array(rec.lengths)
    arrays["episode_success"] = np.array(rec.success)
    if rec.positions:
        arrays["positions"] = np.concatenate(rec.positions)
        arrays["position_offsets"] = np.cumsum([0] + [len(p) for p in rec.positions])
    np.savez_compressed(path, **arrays)


def parse_limits(items: list[str]) -> dict[str, float]:
    limits = {}
    for item in items:
        task, sep, value = item.partition("=")
        if not sep or task not in TASKS:
            raise SystemExit(f"--limit-s {item!r}: expected TASK=SECONDS with TASK one of {', '.join(TASKS)}")
        limits[task] = float(value)
    return limits


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    p.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per algorithm and task")
    p.add_argument("--limit-s", nargs="+", default=["hover=20", "takeoff=40"], metavar="TASK=S",
                   help="wall-clock limit per run (default hover=20 takeoff=40)")
    p.add_argument("--max-episodes", type=int, help="also stop once this many training episodes ran (e.g. 1000, the paper's budget)")
    p.add_argument("--record", action="store_true", help="keep training-episode positions (for Figs. 6-7)")
    p.add_argument("--out", default="runs/baselines", help="output folder")
    args = p.parse_args(argv)
    limits = {"hover": 20.0, "takeoff": 40.0, **parse_limits(args.limit_s)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"argv": sys.argv, "tasks": TASKS, "hyperparameters": HYPERPARAMETERS, "limits_s": limits}
    (out / "baselines.json").write_text(json.dumps(meta, indent=2) + "\n")
    rows = []
    for task in args.tasks:
        for algo in args.algos:
            for seed in range(args.seeds):
                outcome = run(algo, task, seed, limits[task], args.record, max_episodes=args.max_episodes)
                rows.append(outcome.row)
                save_curves(out / "curves" / f"{algo}-{task}-seed{seed}.npz", outcome)
                write_results(out, rows)
                r = outcome.row
                print(f"{algo:8s} {task:8s} seed {seed}: {r['stop']:7s} {r['episodes']} episodes, "
                      f"{r['timesteps']:,} steps, {r['wall_s']} s, final success {r['final_success_rate']:.2f}",
                      flush=True)  # fmt: skip
    print((out / "summary.md").read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
