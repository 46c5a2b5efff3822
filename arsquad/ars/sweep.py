"""`arsquad sweep`: one ARS training run per seed (the paper's 100-seed study, Section IV.B) or
per seed and point of a hyperparameter grid (the paper's claim that ARS is insensitive to its
hyperparameters), on a pool of worker processes (2 by default, one single-threaded run each).

Seeds are drawn uniformly and without repetition from [low, high) (the paper: [0, 1000)) by a
generator whose seed is recorded. Every run trains until the evaluation success target of its
config (or the config's iteration cap) with `Trainer.run(until_success=True)`.

Output folder:
  sweep.json   what was run: config, seed range, RNG seed, seeds, grid, workers, machine, wall time
  runs.csv     one row per run (also runs.md): iterations, env steps and wall time to success,
               final evaluation success rate and return
  summary.csv  one row per grid point (also summary.md): success fraction, median and quartiles
               of iterations, env steps and wall time to success (over the runs that succeeded)
  runs/<label>-seed<seed>/   each run's folder (as `arsquad train` writes it)
The tables are rewritten after every finished run, so an interrupted sweep keeps what it has;
`--resume` runs only what is missing (an unfinished run continues from its checkpoint).
`--backend ray` runs each run as a Ray task instead (arsquad.ars.ray_sweep, docs/ray.md).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import io
import itertools
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from arsquad import __version__, config
from arsquad.ars.config import TrainConfig, load_train_config
from arsquad.ars.policy import atomic_write_text
from arsquad.errors import UserError
from arsquad.progress import ProgressLine

# ARS hyperparameters a grid may vary, and their types
GRID_KEYS = {"step_size": float, "noise": float, "n_directions": int, "top_directions": int}
RUN_COLUMNS = (
    "label", "seed", "success", "iterations", "timesteps", "wall_s",
    "eval_success_rate", "eval_mean_return", "eval_episodes",
)  # fmt: skip
SUMMARY_COLUMNS = (
    "label", "step_size", "noise", "n_directions", "top_directions", "runs", "successes",
    "success_fraction",
    "iterations_q25", "iterations_median", "iterations_q75",
    "timesteps_q25", "timesteps_median", "timesteps_q75",
    "wall_s_q25", "wall_s_median", "wall_s_q75",
)  # fmt: skip


class SweepError(UserError):
    """A sweep that cannot run as asked (bad seed range, grid or output folder)."""


# ---- what to run ------------------------------------------------------------------------------
def parse_seed_range(text: str) -> tuple[int, int]:
    """'LOW:HIGH' -> (low, high), the half-open interval seeds are drawn from."""
    try:
        low, high = (int(part) for part in text.split(":"))
    except ValueError:
        raise SweepError(f"--seed-range {text!r}: expected LOW:HIGH, two integers, e.g. 0:1000") from None
    if not 0 <= low < high:
        raise SweepError(f"--seed-range {text!r}: need 0 <= LOW < HIGH")
    return low, high


def draw_seeds(n: int, low: int, high: int, rng_seed: int) -> list[int]:
    """n distinct training seeds drawn uniformly from [low, high) (the paper's protocol)."""
    if n < 1:
        raise SweepError(f"--seeds {n}: need at least one seed")
    if n > high - low:
        raise SweepError(f"--seeds {n}: the range [{low}, {high}) holds only {high - low} distinct seeds")
    rng = np.random.default_rng(rng_seed)
    return sorted(int(s) for s in rng.choice(np.arange(low, high), size=n, replace=False))


def parse_grid(text: str) -> dict[str, list]:
    """'step_size=0.01,0.03;noise=0.02,0.05' -> {'step_size': [0.01, 0.03], 'noise': [...]}."""
    grid: dict[str, list] = {}
    for part in filter(None, (p.strip() for p in text.split(";"))):
        key, sep, values = part.partition("=")
        key = key.strip()
        if not sep or key not in GRID_KEYS:
            raise SweepError(f"--grid {part!r}: expected KEY=V1,V2,... with KEY one of {', '.join(GRID_KEYS)}")
        try:
            grid[key] = [GRID_KEYS[key](v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise SweepError(f"--grid {part!r}: values of {key} must be {GRID_KEYS[key].__name__}s") from None
        if not grid[key]:
            raise SweepError(f"--grid {part!r}: no values")
    if not grid:
        raise SweepError(f"--grid {text!r}: empty")
    return grid


@dataclass(frozen=True)
class Point:
    """One point of a hyperparameter grid: ARS overrides and a label naming them."""

    label: str
    overrides: dict

    def apply(self, cfg: TrainConfig) -> TrainConfig:
        return dataclasses.replace(cfg, ars=dataclasses.replace(cfg.ars, **self.overrides))


BASE = Point("base", {})


def grid_points(grid: dict[str, list], base: TrainConfig) -> tuple[list[Point], list[str]]:
    """Every combination of the grid's values; combinations with b > N are skipped (returned as
    labels), since ARS cannot keep more directions than it samples."""
    keys = list(grid)
    points, skipped = [], []
    for values in itertools.product(*(grid[k] for k in keys)):
        overrides = dict(zip(keys, values))
        label = "-".join(f"{_ABBREV[k]}{v:g}" for k, v in overrides.items())
        try:
            Point(label, overrides).apply(base)
        except config.ConfigError:
            skipped.append(label)
            continue
        points.append(Point(label, overrides))
    if not points:
        raise SweepError(f"--grid: no valid combination (skipped {', '.join(skipped)})")
    return points, skipped


_ABBREV = {"step_size": "a", "noise": "nu", "n_directions": "N", "top_directions": "b"}


# ---- one run (in a worker process) -------------------------------------------------------------
@dataclass(frozen=True)
class Job:
    cfg: TrainConfig
    label: str
    run_dir: Path


def run_job(job: Job) -> dict:
    """Train one run to its success target (or iteration cap); its row of runs.csv. A run
    folder left by an interrupted sweep continues from its checkpoint (the same result)."""
    from arsquad.ars.trainer import Trainer

    started = (job.run_dir / "config.yaml").exists()
    trainer = Trainer.resume(job.run_dir) if started else Trainer.create(job.cfg, job.run_dir)
    result = trainer.run(until_success=True)
    ev = result.eval_summary
    return {
        "label": job.label,
        "seed": job.cfg.seed,
        "success": bool(result.reached_target),
        "iterations": result.iterations,
        "timesteps": result.timesteps,
        "wall_s": round(result.wall_s, 3),
        "eval_success_rate": ev["success_rate"],
        "eval_mean_return": ev["mean_return"],
        "eval_episodes": ev["episodes"],
    }


THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def _single_threaded() -> None:
    """Pool initializer: one thread per worker, so two workers use two cores and no more."""
    for var in THREAD_VARS:
        os.environ[var] = "1"


class _WorkerEnvironment:
    """While the pool starts its workers, the parent's environment says one thread (spawned
    workers import numpy before the initializer runs); restored afterwards."""

    def __enter__(self) -> None:
        self.saved = {var: os.environ.get(var) for var in THREAD_VARS}
        _single_threaded()

    def __exit__(self, *exc) -> None:
        for var, value in self.saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value


# ---- statistics and tables ---------------------------------------------------------------------
def quartiles(values: Sequence[float]) -> tuple[float, float, float]:
    """(25th percentile, median, 75th percentile); NaNs when there are no values."""
    if len(values) == 0:
        return (math.nan,) * 3
    q = np.percentile(np.asarray(values, dtype=float), [25, 50, 75])
    return float(q[0]), float(q[1]), float(q[2])


def summarize(rows: list[dict], points: Sequence[Point], base: TrainConfig) -> list[dict]:
    """Per grid point: success fraction and quartiles of what it took the successful runs."""
    out = []
    for p in points:
        cfg = p.apply(base).ars
        mine = [r for r in rows if r["label"] == p.label]
        ok = [r for r in mine if r["success"]]
        row = {
            "label": p.label, "step_size": cfg.step_size, "noise": cfg.noise,
            "n_directions": cfg.n_directions, "top_directions": cfg.top_directions,
            "runs": len(mine), "successes": len(ok),
            "success_fraction": len(ok) / len(mine) if mine else math.nan,
        }  # fmt: skip
        for key in ("iterations", "timesteps", "wall_s"):
            q25, q50, q75 = quartiles([r[key] for r in ok])
            row.update({f"{key}_q25": q25, f"{key}_median": q50, f"{key}_q75": q75})
        out.append(row)
    return out


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return f"{v:.4g}" if abs(v) < 1e5 else f"{v:,.0f}"
    if isinstance(v, int):
        return f"{v:,}" if abs(v) >= 10_000 else str(v)
    return str(v)


def markdown_table(rows: list[dict], columns: Sequence[str]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_fmt(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def csv_text(rows: list[dict], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def read_runs(out: Path) -> list[dict]:
    """runs.csv back as typed rows (for figures and reports)."""
    with (Path(out) / "runs.csv").open() as f:
        rows = list(csv.DictReader(f))
    typed = []
    for r in rows:
        typed.append({
            "label": r["label"], "seed": int(r["seed"]), "success": r["success"] == "True",
            "iterations": int(r["iterations"]), "timesteps": int(r["timesteps"]), "wall_s": float(r["wall_s"]),
            "eval_success_rate": float(r["eval_success_rate"]), "eval_mean_return": float(r["eval_mean_return"]),
            "eval_episodes": int(r["eval_episodes"]),
        })  # fmt: skip
    return typed


def write_tables(out: Path, rows: list[dict], points: Sequence[Point], base: TrainConfig) -> list[dict]:
    rows = sorted(rows, key=lambda r: ([p.label for p in points].index(r["label"]), r["seed"]))
    summary = summarize(rows, points, base)
    atomic_write_text(out / "runs.csv", csv_text(rows, RUN_COLUMNS))
    atomic_write_text(out / "runs.md", markdown_table(rows, RUN_COLUMNS))
    atomic_write_text(out / "summary.csv", csv_text(summary, SUMMARY_COLUMNS))
    atomic_write_text(out / "summary.md", markdown_table(summary, SUMMARY_COLUMNS))
    return summary


def _finished_rows(out: Path, info: dict) -> list[dict]:
    """The rows of runs.csv of a sweep to resume, which must be of the same config, seeds and grid."""
    try:
        recorded = json.loads((out / "sweep.json").read_text())
    except (OSError, ValueError):
        raise SweepError(f"{out}: no sweep to resume (no readable sweep.json)") from None
    for key in ("config", "seeds", "points"):
        if recorded.get(key) != info[key]:
            raise SweepError(f"{out}: --resume with another {key} than the sweep recorded there")
    return read_runs(out) if (out / "runs.csv").exists() else []


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "arsquad": __version__,
    }


# ---- the sweep ---------------------------------------------------------------------------------
class SweepBar(ProgressLine):
    """Progress over runs: done, successes, the last run, elapsed and remaining time."""

    def __init__(self, total: int, stream=None) -> None:
        super().__init__(total, stream)
        self.done, self.ok = 0, 0
        self.t0 = time.perf_counter()

    def __call__(self, row: dict) -> None:
        self.done += 1
        self.ok += bool(row["success"])
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / self.done * (self.total - self.done)
        text = (
            f"{self.done}/{self.total} runs  success {self.ok}/{self.done}  last {row['label']} seed {row['seed']}: "
            f"{row['iterations']} it, {row['wall_s']:.1f} s  elapsed {elapsed:.0f} s  eta {eta:.0f} s"
        )
        self.show(self.done, text, milestone=self.done == self.total or self.done % max(1, self.total // 20) == 0)


@dataclass
class SweepResult:
    out: Path
    rows: list[dict]
    summary: list[dict]
    wall_s: float


# runs the jobs, calling back with each run's row as it finishes: run_on_pool, or ray_sweep's
Runner = Callable[[list[Job], Callable[[dict], None]], None]


def run_on_pool(workers: int) -> Runner:
    """The local runner: `workers` single-threaded processes of this machine."""

    def run(jobs: list[Job], on_row: Callable[[dict], None]) -> None:
        # imported here, not with the module: the CLI imports this module to build its whole
        # parser (`arsquad --help`, the MAVLink verbs), and only a sweep needs them (30-70 ms)
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from multiprocessing import get_context

        pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_single_threaded)
        with _WorkerEnvironment(), pool:
            pending = {pool.submit(run_job, job) for job in jobs}
            try:
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        on_row(fut.result())
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise

    return run


def sweep(
    base: TrainConfig,
    seeds: Sequence[int],
    out: Path,
    points: Sequence[Point] = (BASE,),
    workers: int = 2,
    meta: dict | None = None,
    progress: Callable[[dict], None] | None = None,
    resume: bool = False,
    runner: Runner | None = None,
) -> SweepResult:
    """Train every (point, seed) pair on `workers` processes (or with `runner`); write the
    tables into `out`. resume: keep the finished runs of an interrupted sweep of the same
    config, seeds and grid in `out`, and run the rest."""
    out = Path(out)
    if workers < 1:
        raise SweepError(f"--workers {workers}: need at least 1")
    jobs = [
        Job(dataclasses.replace(p.apply(base), seed=s), p.label, out / "runs" / f"{p.label}-seed{s}")
        for p in points
        for s in seeds
    ]
    info = {
        **(meta or {}),
        "config": config.to_dict(base),
        "seeds": list(seeds),
        "points": [{"label": p.label, **p.overrides} for p in points],
        "workers": workers,
        "machine": machine(),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    rows = _finished_rows(out, info) if resume else []
    if not resume and out.exists() and any(out.iterdir()):
        raise SweepError(f"{out}: output folder exists and is not empty (give another --out, or --resume it)")
    finished = {(r["label"], r["seed"]) for r in rows}
    jobs = [j for j in jobs if (j.label, j.cfg.seed) not in finished]
    (out / "runs").mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "sweep.json", json.dumps(info, indent=2) + "\n")
    summary = write_tables(out, rows, points, base)
    t0 = time.perf_counter()

    def on_row(row: dict) -> None:
        nonlocal summary
        rows.append(row)
        summary = write_tables(out, rows, points, base)  # first: an interrupt keeps this row
        if progress is not None:
            progress(row)

    (runner or run_on_pool(workers))(jobs, on_row)
    wall = time.perf_counter() - t0
    info["wall_s"] = round(wall, 2)
    info["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    atomic_write_text(out / "sweep.json", json.dumps(info, indent=2) + "\n")
    return SweepResult(out, rows, summary, wall)


# ---- command line ------------------------------------------------------------------------------
def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the `sweep` verb on an argparse subparsers object."""
    p = subparsers.add_parser(
        "sweep",
        help="train one ARS run per seed (and grid point) on a process pool; tables of steps and time to success",
        description=__doc__.split("\n\n")[0],
    )
    _add_arguments(p)
    p.set_defaults(func=cmd_sweep)
    return p


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="a shipped training config name (e.g. hover-udacity-motors) or a YAML path")
    p.add_argument("--seeds", type=int, default=100, help="training seeds per grid point (default 100)")
    p.add_argument("--seed-range", default="0:1000", metavar="LOW:HIGH", help="draw seeds uniformly from [LOW, HIGH) (default 0:1000)")
    p.add_argument("--rng-seed", type=int, default=0, help="seed of the generator that draws the training seeds (recorded)")
    p.add_argument("--grid", metavar="SPEC", help="hyperparameter grid, e.g. 'step_size=0.01,0.03;noise=0.02,0.05;n_directions=16,32;top_directions=8,16'; every combination runs with the same seeds")
    p.add_argument("--out", metavar="DIR", help="output folder (default: runs/sweep-<config>)")
    p.add_argument("--workers", type=int, default=2, help="runs at a time, one CPU each (default 2: both cores); with --backend ray, Ray tasks at a time (and the local cluster's CPUs)")
    p.add_argument("--resume", action="store_true", help="continue the interrupted sweep in --out (same config, seeds and grid): run only what is missing")
    p.add_argument("--backend", choices=("local", "ray"), default="local", help="a process pool on this machine (default), or one Ray task per run (needs arsquad[ray])")
    p.add_argument("--address", metavar="ADDR", help="with --backend ray: Ray's address (auto, ray://HOST:10001, HOST:PORT); none starts a local cluster of --workers CPUs")
    p.add_argument("--iterations", type=int, help="override the config's iteration cap")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def cmd_sweep(args: argparse.Namespace) -> int:
    base = load_train_config(args.config)
    if args.iterations is not None:
        if args.iterations < 1:
            raise SweepError("--iterations must be >= 1")
        base = dataclasses.replace(base, ars=dataclasses.replace(base.ars, iterations=args.iterations))
    low, high = parse_seed_range(args.seed_range)
    seeds = draw_seeds(args.seeds, low, high, args.rng_seed)
    points, skipped = (grid_points(parse_grid(args.grid), base) if args.grid else ([BASE], []))
    if skipped:
        print(f"skipping grid points with top_directions > n_directions: {', '.join(skipped)}", file=sys.stderr)
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{base.name}"
    meta = {"seed_range": [low, high], "rng_seed": args.rng_seed, "grid": args.grid, "skipped": skipped}
    if args.backend == "ray":
        from arsquad.ars import ray_sweep

        where = ray_sweep.session(args.address, args.workers)  # yields (runner, workers)
    elif args.address is not None:
        raise SweepError("--address goes with --backend ray")
    else:
        where = contextlib.nullcontext((None, args.workers))
    bar = None if args.quiet else SweepBar(len(points) * len(seeds))
    try:
        with where as (runner, workers):
            meta["backend"] = args.backend
            result = sweep(base, seeds, out, points, workers, meta, bar, args.resume, runner)
    finally:
        if bar is not None:
            bar.close()
    print(markdown_table(result.summary, SUMMARY_COLUMNS), end="")
    print(f"{len(result.rows)} runs in {result.wall_s:.1f} s on {workers} workers ({args.backend}); tables in {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m arsquad.ars.sweep ...`: the same as `arsquad sweep ...`."""
    parser = argparse.ArgumentParser(prog="python -m arsquad.ars.sweep", description=__doc__.split("\n\n")[0])
    _add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_sweep(args)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted; the tables hold the finished runs", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
