"""`arsquad train`: ARS on the built-in simulator, into a run folder that can be resumed.

Run folder:
  config.yaml       the resolved training config (seed included)
  log.csv           one row per iteration: timesteps, wall time, rewards, evaluations
  checkpoint.yaml   everything needed to continue: M, state statistics, RNG state, counters
  traces/eval_NNNN.npz  the tracer: evaluation episodes (states, actions, rewards per step)
  policy.yaml       the final policy
  backend.yaml      where each session of the run trained: local, or Ray with its cluster size
Every file is written atomically (a temporary file renamed into place), so an interrupted run
leaves the previous version of each, and `--resume` continues from the checkpoint to the same
result as an uninterrupted run.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import math
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from arsquad import __version__, config
from arsquad.errors import UserError
from arsquad.progress import ProgressLine
from arsquad.ars import algorithm, evaluate
from arsquad.ars import policy as policy_io
from arsquad.ars.algorithm import ArsState
from arsquad.ars.backend import LocalBackend
from arsquad.ars.config import ArsConfig, TrainConfig
from arsquad.ars.noise import NoiseTable
from arsquad.ars.normalizer import RunningStat
from arsquad.sim.control import ACTION_NAMES, ACTION_SIZE
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks.config import load_task
from arsquad.tasks.core import O
from arsquad.tasks.episode import EpisodeSpec
from arsquad.tasks.trace import save_traces

# libyaml's emitter where PyYAML has it: the same text as yaml.safe_dump, about 4x faster (a
# checkpoint is written at every evaluation)
_YAML_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)

LOG_COLUMNS = (
    "iteration", "timesteps", "wall_s", "reward_mean", "reward_std", "reward_min", "reward_max",
    "sigma_r", "eval_return", "eval_success_rate", "eval_episodes",
)  # fmt: skip


def local_backend(spec: EpisodeSpec, ars: ArsConfig, table: NoiseTable) -> LocalBackend:
    """The default backend: every rollout on this machine (table: not needed, the directions
    arrive as weights)."""
    return LocalBackend(spec, ars.rollouts_per_direction, ars.reward_shift, ars.normalize_states)


# (spec, ARS config, the run's noise table) -> a Backend or TableBackend, e.g. ray_backend's
BackendFactory = Callable[[EpisodeSpec, ArsConfig, NoiseTable], "algorithm.Backend | algorithm.TableBackend"]


class RunError(UserError):
    """A run folder that cannot be used as asked (exists, or has nothing to resume)."""


def build_spec(cfg: TrainConfig) -> EpisodeSpec:
    """The training environment of a config: vehicle, task (with overrides), control level."""
    task = load_task(cfg.task, **{"randomize_init": cfg.randomize_init, **cfg.task_overrides})
    return EpisodeSpec(load_vehicle(cfg.vehicle), task, cfg.control)


def make_policy(spec: EpisodeSpec, cfg: TrainConfig, state: ArsState, provenance: dict) -> policy_io.Policy:
    mean, std = state.normalisation(cfg.ars)
    return policy_io.Policy(
        weights=state.weights.copy(),
        obs_mean=mean,
        obs_std=std,
        action_offset=spec.hover_action.copy(),
        observation_names=O.NAMES,
        action_names=ACTION_NAMES[spec.control],
        control=spec.control,
        vehicle=spec.params.name,
        task=spec.task.name,
        control_rate_hz=spec.task.control_rate_hz,
        provenance=provenance,
    )


@dataclass
class TrainResult:
    run_dir: Path
    policy: policy_io.Policy
    iterations: int
    timesteps: int
    wall_s: float
    eval_summary: dict
    reached_target: bool


def _write_yaml(path: Path, data: dict) -> None:
    policy_io.atomic_write_text(path, yaml.dump(data, Dumper=_YAML_DUMPER, sort_keys=False))


def _write_log(path: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=LOG_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    policy_io.atomic_write_text(path, buf.getvalue())


class _FileWriter:
    """Writes files on one background thread, in the order given, each atomically
    (policy.atomic_write_text: a temporary file, fsync, rename; or a writer of its own that is
    atomic, such as save_traces), so that the disk's fsync waits (a few ms each, two per
    checkpoint) and the trace file's packing (about 6 ms) overlap the next iterations instead of
    stalling them. flush() waits for every write so far and raises the first error."""

    def __init__(self) -> None:
        self._queue: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def call(self, writer: Callable[..., None], *args) -> None:
        """writer(*args) on the thread, after the writes before it (args must not change since)."""
        self._raise()
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="arsquad-run-writer", daemon=True)
            self._thread.start()
        self._queue.put((writer, args))

    def flush(self) -> None:
        """Wait for every write so far (the thread then ends; a later write starts another)."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        self._raise()

    def _raise(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            writer, args = item
            try:
                if self._error is None:  # after a failure, the later files are not written
                    writer(*args)
            except BaseException as e:  # noqa: BLE001 - handed to the trainer's thread by flush()
                self._error = e


class Trainer:
    """A stateful shell around algorithm.iterate: the run folder, evaluation, logging."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, backend: BackendFactory = local_backend) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.spec = build_spec(cfg)
        self.table = NoiseTable(cfg.seed, cfg.ars.noise_table_size, background=True)  # drawn while the kernels load
        self.backend = backend(self.spec, cfg.ars, self.table)
        self.state = algorithm.initial_state((ACTION_SIZE, O.SIZE), cfg.seed)
        self.rows: list[dict] = []
        self.wall_s = 0.0  # wall time of earlier sessions of a resumed run
        self.last_eval: dict = {}
        self._writer = _FileWriter()  # checkpoints and the log; every run() returns with them on disk

    # ---- run folder ---------------------------------------------------------------------------
    @classmethod
    def create(cls, cfg: TrainConfig, run_dir: Path, backend: BackendFactory = local_backend) -> "Trainer":
        run_dir = Path(run_dir)
        if run_dir.exists() and any(run_dir.iterdir()):
            raise RunError(f"{run_dir}: run folder exists and is not empty (use --resume {run_dir}, or another --out)")
        trainer = cls(cfg, run_dir, backend)
        policy_io.atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(config.to_dict(cfg), sort_keys=False))
        return trainer

    @classmethod
    def resume(cls, run_dir: Path, backend: BackendFactory = local_backend) -> "Trainer":
        """Continue from the checkpoint, on any backend (the result does not depend on it)."""
        run_dir = Path(run_dir)
        if not (run_dir / "config.yaml").exists():
            raise RunError(f"{run_dir}: not a run folder (no config.yaml)")
        cfg = config.load(TrainConfig, run_dir / "config.yaml")
        trainer = cls(cfg, run_dir, backend)
        ckpt_path = run_dir / "checkpoint.yaml"
        if ckpt_path.exists():
            trainer._load_checkpoint(ckpt_path)
        return trainer

    def _checkpoint(self) -> None:
        s = self.state
        data = {
            "iteration": s.iteration,
            "timesteps": s.timesteps,
            "wall_s": self.wall_s + self._session_s(),
            "weights": s.weights.tolist(),
            "stat": {"count": s.stat.count, "mean": s.stat.mean.tolist(), "m2": s.stat.m2.tolist()},
            "rng_state": s.rng_state,
            "last_eval": self.last_eval,
        }
        self._writer.call(_write_yaml, self.run_dir / "checkpoint.yaml", data)
        self._writer.call(_write_log, self.run_dir / "log.csv", list(self.rows))

    def _load_checkpoint(self, path: Path) -> None:
        data = yaml.safe_load(path.read_text())
        stat = data["stat"]
        self.state = ArsState(
            weights=np.array(data["weights"], dtype=np.float64),
            stat=RunningStat(int(stat["count"]), np.array(stat["mean"]), np.array(stat["m2"])),
            iteration=int(data["iteration"]),
            timesteps=int(data["timesteps"]),
            rng_state=data["rng_state"],
        )
        self.wall_s = float(data["wall_s"])
        self.last_eval = data.get("last_eval") or {}
        log = self.run_dir / "log.csv"
        if log.exists():
            with log.open() as f:
                self.rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= self.state.iteration]

    def _record_backend(self) -> None:
        """Append this session's backend (its describe(): kind, workers, cluster size) to backend.yaml."""
        path = self.run_dir / "backend.yaml"
        sessions = (yaml.safe_load(path.read_text()) or {}).get("sessions", []) if path.exists() else []
        describe = getattr(self.backend, "describe", None)
        info = describe() if describe is not None else {"backend": type(self.backend).__name__}
        started = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        sessions.append({"from_iteration": self.state.iteration, **info, "started_utc": started})
        policy_io.atomic_write_text(path, yaml.safe_dump({"sessions": sessions}, sort_keys=False))

    # ---- training -----------------------------------------------------------------------------
    def _session_s(self) -> float:
        return time.perf_counter() - self._t0

    def current_policy(self) -> policy_io.Policy:
        return make_policy(self.spec, self.cfg, self.state, self._provenance())

    def _provenance(self) -> dict:
        return {
            "config": self.cfg.name,
            "task_overrides": dict(self.cfg.task_overrides),  # what `arsquad eval` flies it in
            "seed": self.cfg.seed,
            "variant": self.cfg.ars.variant,
            "iterations": self.state.iteration,
            "timesteps": self.state.timesteps,
            "wall_s": round(self.wall_s + self._session_s(), 3),
            "evaluation": self.last_eval,
            "arsquad_version": __version__,
            "created_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        }

    def _evaluate(self, screen: bool = False) -> dict:
        """Evaluate the current policy; screen (training until success): stop its episodes early
        once the target is out of reach (evaluate.evaluate's success_target)."""
        ev = self.cfg.eval
        target = ev.success_target if screen else None
        result = evaluate.evaluate(self.spec, self.current_policy(), ev.episodes, ev.seed, ev.trace_episodes, target)
        summary = result.summary()
        summary["iteration"] = self.state.iteration
        summary["seed"] = ev.seed
        summary["best_episode"] = result.best
        if result.result.traces:
            self._writer.call(save_traces, self.run_dir / "traces" / f"eval_{self.state.iteration:04d}.npz", result.result.traces)
        self.last_eval = summary
        return summary

    def run(
        self,
        until_success: bool = False,
        progress: Callable[[dict], None] | None = None,
        stop_after: int | None = None,
    ) -> TrainResult:
        """Train to cfg.ars.iterations (or the evaluation target with until_success).
        stop_after: stop (as if interrupted) once this many iterations are complete."""
        cfg = self.cfg
        self._t0 = time.perf_counter()
        self._record_backend()
        reached = bool(self.last_eval) and self.last_eval.get("success_rate", 0) >= cfg.eval.success_target
        if self.state.iteration == 0 and not self.rows:
            summary = self._evaluate(screen=until_success)
            self.rows.append(self._row(None, summary))
        try:
            while self.state.iteration < cfg.ars.iterations and not (until_success and reached):
                if stop_after is not None and self.state.iteration >= stop_after:
                    break
                self.state, it_log = algorithm.iterate(self.state, cfg.ars, self.table, self.backend)
                summary = None
                last = self.state.iteration == cfg.ars.iterations
                if self.state.iteration % cfg.eval.every == 0 or last:
                    summary = self._evaluate(screen=until_success)
                    reached = summary["success_rate"] >= cfg.eval.success_target
                self.rows.append(self._row(it_log, summary))
                if progress is not None:
                    progress(self.rows[-1])
                if summary is not None or self.state.iteration % cfg.checkpoint_every == 0:
                    self._checkpoint()
        except KeyboardInterrupt:
            self._checkpoint()  # the last complete iteration; --resume continues from it
            raise
        finally:
            self._writer.flush()  # whatever happened, what was checkpointed is on disk
        self._checkpoint()
        self._writer.flush()
        done = self.state.iteration >= cfg.ars.iterations or (until_success and reached)
        policy = self.current_policy()
        if done:
            policy_io.save(policy, self.run_dir / "policy.yaml")
        return TrainResult(
            self.run_dir, policy, self.state.iteration, self.state.timesteps,
            self.wall_s + self._session_s(), self.last_eval, reached,
        )  # fmt: skip

    def _row(self, it_log: algorithm.IterationLog | None, summary: dict | None) -> dict:
        row = {
            "iteration": self.state.iteration,
            "timesteps": self.state.timesteps,
            "wall_s": f"{self.wall_s + self._session_s():.4f}",
        }
        if it_log is not None:
            r = it_log.rewards
            row.update(
                reward_mean=repr(float(r.mean())), reward_std=repr(float(r.std())),
                reward_min=repr(float(r.min())), reward_max=repr(float(r.max())),
                sigma_r=repr(it_log.sigma_r),
            )  # fmt: skip
        if summary is not None:
            row.update(eval_return=repr(summary["mean_return"]), eval_success_rate=repr(summary["success_rate"]),
                       eval_episodes=str(summary["episodes"]))  # fmt: skip
        return {k: row.get(k, "") for k in LOG_COLUMNS}


@dataclass(frozen=True)
class RunRecord:
    """What a run folder holds, read back: config, log rows, the last evaluation's traces."""

    run_dir: Path
    cfg: TrainConfig
    rows: list[dict]
    last_eval_traces: dict  # episode index -> Trace
    target_enu_m: tuple[float, float, float]


def load_run(run_dir: Path) -> RunRecord:
    """Read a run folder written by Trainer (for figures and reports)."""
    from arsquad.tasks.trace import load_traces

    run_dir = Path(run_dir)
    log = run_dir / "log.csv"
    if not log.exists() or not (run_dir / "config.yaml").exists():
        raise RunError(f"{run_dir}: not a run folder (no log.csv or config.yaml)")
    cfg = config.load(TrainConfig, run_dir / "config.yaml")
    with log.open() as f:
        rows = list(csv.DictReader(f))
    trace_files = sorted((run_dir / "traces").glob("eval_*.npz"))
    traces = load_traces(trace_files[-1]) if trace_files else {}
    return RunRecord(run_dir, cfg, rows, traces, build_spec(cfg).task.target_position_enu_m)


class ProgressBar(ProgressLine):
    """Training progress: iteration, env steps, reward, the last evaluation, elapsed time."""

    def __init__(self, total: int, stream=None) -> None:
        super().__init__(total, stream)
        self.last_eval = ""

    def __call__(self, row: dict) -> None:
        it = int(row["iteration"])
        if row["eval_success_rate"]:
            self.last_eval = f"{float(row['eval_success_rate']):.2f}"
        reward = float(row["reward_mean"]) if row["reward_mean"] else math.nan
        text = (
            f"it {it}/{self.total}  steps {int(row['timesteps']):,}  reward {reward:.4g}  "
            f"eval success {self.last_eval or '-'}  {float(row['wall_s']):.1f} s"
        )
        self.show(it, text, milestone=bool(row["eval_success_rate"]))
