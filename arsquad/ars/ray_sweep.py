"""`arsquad sweep --backend ray`: each training run of a sweep as one Ray task (one CPU).

A task trains in a temporary folder of the node it runs on (sweep.run_job, single-threaded) and
returns the run's row of runs.csv and the files of its run folder, which the driver writes into
runs/<label>-seed<seed>/ and then into the tables, as the runs finish: nodes need no shared
file system. A run left unfinished by an interrupted sweep travels to its task and continues from
its checkpoint; a task whose worker dies is rerun by Ray (the run is a pure function of its
config and seed, so its result is the same).
"""

from __future__ import annotations

import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from arsquad.ars.ray_backend import RayError, connect, disconnect, import_ray
from arsquad.ars.sweep import Job, Runner, run_job

RUN_TIMEOUT_S = 6 * 3600.0  # one run's task at most (a wait bounded even on a stalled cluster)
TASK_RETRIES = 3  # reruns of a task whose worker died


def folder_files(folder: Path) -> dict[str, bytes]:
    """Every file under folder, by path relative to it (a run folder: a few small files)."""
    folder = Path(folder)
    if not folder.is_dir():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def write_files(folder: Path, files: dict[str, bytes]) -> None:
    """folder_files' inverse; each file written atomically (text as text, binaries as bytes)."""
    for rel, data in files.items():
        path = Path(folder) / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_bytes(data)
        tmp.replace(path)


def train_in_task(job: Job, started: dict[str, bytes]) -> tuple[dict, dict[str, bytes]]:
    """The body of a run's task: the run trained (or continued from the `started` folder) in a
    temporary folder; its row and its folder's files."""
    with tempfile.TemporaryDirectory(prefix="arsquad-sweep-") as tmp:
        run_dir = Path(tmp) / job.run_dir.name
        write_files(run_dir, started)
        row = run_job(Job(job.cfg, job.label, run_dir))
        return row, folder_files(run_dir)


def run_on_ray(max_in_flight: int) -> Runner:
    """A sweep.Runner on the connected cluster, with at most max_in_flight tasks at a time."""
    ray = import_ray()
    task = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(train_in_task)

    def run(jobs: list[Job], on_row: Callable[[dict], None]) -> None:
        queue = list(jobs)
        pending: dict = {}
        try:
            while queue or pending:
                while queue and len(pending) < max_in_flight:
                    job = queue.pop(0)
                    pending[task.remote(job, folder_files(job.run_dir))] = job
                done, _ = ray.wait(list(pending), num_returns=1, timeout=RUN_TIMEOUT_S)
                if not done:
                    raise RayError(f"no run of the sweep finished within {RUN_TIMEOUT_S:g} s")
                for ref in done:
                    job = pending.pop(ref)
                    try:
                        row, files = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        raise RayError(f"run {job.label} seed {job.cfg.seed} failed on Ray: {str(exc).strip().splitlines()[0]}") from None
                    write_files(job.run_dir, files)
                    on_row(row)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise

    return run


@contextmanager
def session(address: str | None, workers: int) -> Iterator[tuple[Runner, int]]:
    """For a with block: the cluster joined (or a local one of `workers` CPUs started), and a
    runner keeping `workers` runs in flight."""
    if workers < 1:
        raise RayError(f"--workers {workers}: need at least 1")
    connect(address, workers)
    try:
        yield run_on_ray(workers), workers
    finally:
        disconnect()

