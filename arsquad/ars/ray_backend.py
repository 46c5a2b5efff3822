"""ARS rollouts on a Ray cluster (the optional extra `arsquad[ray]`), equal to the local run.

The driver runs algorithm.iterate as on one machine: it samples the N noise-table offsets and
the start noise from the run's RNG exactly as LocalBackend does. The N directions are split into
contiguous shards, one per worker; a worker is a Ray actor that holds the episode spec, the
compiled simulator (warmed up once) and the run's noise table, which travels once through Ray's
object store (zero-copy on a node), never per task. A shard is sent M, its offsets, nu, its
rows of start noise and the frozen normalisation; it rebuilds its 2n policies as iterate does
(steps.perturbed_weights), runs them with LocalBackend.evaluate_starts and sends back per
policy the return and env steps (bit for bit those of the whole batch) and the statistics of
the states it saw. Those statistics are merged shard by shard (Chan's update), so the V2
normalisation differs from the local one's by summation order only (about 1e-16 relative).

Faults: an actor that dies is restarted by Ray (its spec and table fetched again) and its shard
rerun; a shard is a pure function of what it is sent, so the iteration's result is unchanged.
Every wait is bounded: connecting (CONNECT_TIMEOUT_S), warming up, and each iteration.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from arsquad.ars import steps
from arsquad.ars.backend import LocalBackend
from arsquad.ars.config import ArsConfig
from arsquad.ars.noise import NoiseTable
from arsquad.ars.normalizer import RunningStat
from arsquad.errors import UserError
from arsquad.sim.control import ACTION_SIZE
from arsquad.tasks.core import O
from arsquad.tasks.episode import EpisodeSpec

CONNECT_TIMEOUT_S = 20.0  # reaching the cluster (TCP, then ray.init)
WARMUP_TIMEOUT_S = 120.0  # the actors' start: imports, compiled kernels from numba's cache
ITERATION_TIMEOUT_S = 1800.0  # one iteration's shards, restarts included
ACTOR_RESTARTS = 4  # times Ray restarts a dead worker (and reruns its shard) before the run fails
# one thread per worker process: a worker asks Ray for one CPU and uses one
SINGLE_THREAD_ENV = {var: "1" for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")}


class RayError(UserError):
    """Ray missing, a cluster that cannot be reached or cannot hold the workers asked for."""


def import_ray():
    """The ray module, or a one-line error naming the extra that installs it."""
    try:
        import ray
    except ImportError:
        raise RayError("--backend ray needs Ray, the optional extra: pip install 'arsquad[ray]'") from None
    return ray


# ---- the cluster ------------------------------------------------------------------------------
@dataclass(frozen=True)
class ClusterInfo:
    address: str  # as given ("auto", "ray://host:10001", "host:6379"), or "local" for a cluster started here
    cpus: int
    nodes: int
    ray_version: str


def _host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of 'ray://host:port' or 'host:port'; None for 'auto'."""
    if address == "auto":
        return None
    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RayError(f"--address {address!r}: expected auto, ray://HOST:PORT or HOST:PORT")
    return host.strip("[]"), int(port)


def _check_reachable(address: str, timeout_s: float) -> None:
    hp = _host_port(address)
    if hp is None:
        return
    try:
        socket.create_connection(hp, timeout=timeout_s).close()
    except OSError as exc:
        raise RayError(f"cannot reach the Ray cluster at {address}: {exc.strerror or exc} (is `ray start --head` running there?)") from None


def connect(address: str | None, num_cpus: int | None = None, timeout_s: float = CONNECT_TIMEOUT_S) -> ClusterInfo:
    """Join the cluster at `address` (Ray's own: auto, ray://host:10001, host:port), or start a
    local one of num_cpus CPUs (all cores if None; ignored with an address) for this process.
    Bounded by timeout_s."""
    ray = import_ray()
    if ray.is_initialized():
        raise RayError("Ray is already initialised in this process")
    kwargs: dict = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
    if address is None:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        # "local": a new cluster for this run, even where another local one runs (ray.init would join it)
        # on loopback: a cluster for this run only (Ray would bind the machine's outward address)
        kwargs.update(address="local", num_cpus=num_cpus, _node_ip_address="127.0.0.1",
                      runtime_env={"env_vars": SINGLE_THREAD_ENV})  # fmt: skip
    else:
        t0 = time.perf_counter()
        _check_reachable(address, timeout_s)
        kwargs = {"address": address, "log_to_driver": False, "logging_level": logging.WARNING,
                  "runtime_env": {"env_vars": SINGLE_THREAD_ENV}}  # fmt: skip
        return _join_bounded(ray, kwargs, address, timeout_s, time.perf_counter() - t0)
    # a local cluster starts in this thread: Ray's processes die with the thread that started them
    try:
        ray.init(**kwargs)
    except Exception as exc:  # noqa: BLE001 - e.g. no room for the object store
        raise RayError(f"cannot start a local Ray cluster: {_first_line(exc)}") from None
    return _info(ray, "local")


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def _info(ray, address: str) -> ClusterInfo:
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    return ClusterInfo(address, int(ray.cluster_resources().get("CPU", 0)), len(nodes), ray.__version__)


def _join_bounded(ray, kwargs: dict, address: str, timeout_s: float, spent_s: float) -> ClusterInfo:
    """ray.init(address=...) on a helper thread, given up timeout_s after the connect began,
    spent_s ago (Ray's own waits for an address that answers but is not a Ray head run to
    minutes)."""
    outcome: dict = {}

    def init() -> None:
        try:
            ray.init(**kwargs)
            outcome["ok"] = True
        except Exception as exc:  # noqa: BLE001 - any failure to join is the user's to fix
            outcome["error"] = exc

    thread = threading.Thread(target=init, name="arsquad-ray-connect", daemon=True)
    worker_log = logging.getLogger("ray._private.worker")
    level = worker_log.level
    worker_log.setLevel(logging.ERROR)  # its warning that a helper thread sets no SIGTERM handler
    try:
        thread.start()
        thread.join(max(1.0, timeout_s - spent_s))
    finally:
        worker_log.setLevel(level)
    if thread.is_alive():
        raise RayError(f"no answer from a Ray cluster at {address} within {timeout_s:g} s")
    if "error" in outcome:
        raise RayError(f"cannot join the Ray cluster at {address}: {_first_line(outcome['error'])}")
    return _info(ray, address)


def disconnect() -> None:
    """Leave the cluster (and stop it, if this process started it)."""
    ray = import_ray()
    if ray.is_initialized():
        ray.shutdown()


@contextmanager
def session(address: str | None, workers: int | None = None) -> Iterator[Callable[..., "RayBackend"]]:
    """For a with block: the cluster joined (or a local one of `workers` CPUs started), and a
    trainer.BackendFactory that puts `workers` Ray workers (default: one per cluster CPU) on it."""
    if workers is not None and workers < 1:
        raise RayError(f"--workers {workers}: need at least 1")
    info = connect(address, workers)
    try:
        yield lambda spec, ars, table: RayBackend(spec, ars, table, workers, info)
    finally:
        disconnect()


# ---- the workers ------------------------------------------------------------------------------
class RolloutWorker:
    """One Ray actor: the episode spec, a LocalBackend on one thread and the run's noise table,
    held for the whole run; evaluates shards of directions."""

    def __init__(self, spec: EpisodeSpec, rollouts_per_direction: int, reward_shift: float,
                 collect_stats: bool) -> None:  # fmt: skip
        self.local = LocalBackend(spec, rollouts_per_direction, reward_shift, collect_stats)
        self.table: NoiseTable | None = None  # fetched by the first shard (again after a restart)
        self.shards_done = 0

    def warm(self, weights: np.ndarray) -> int:
        """Run one tiny shard so the compiled kernels are loaded; returns this process's id."""
        zeros = np.zeros(weights.shape[-1])
        noise = self.local.sample_starts(1, np.random.default_rng(0))
        self.local.evaluate_starts(np.stack([weights, weights]), zeros, np.ones_like(zeros), noise)
        return os.getpid()

    def status(self) -> tuple[int, int]:
        """(process id, shards evaluated by this process)."""
        return os.getpid(), self.shards_done

    def evaluate(self, table_ref: list, weights: np.ndarray, offsets: np.ndarray, noise: float, mean: np.ndarray,
                 inv_std: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple, float]:  # fmt: skip
        """Returns and env steps of the shard's 2n policies ([+ directions, then -]), the
        statistics of the states they saw as (count, mean, m2), and the shard's compute time.
        table_ref: [ObjectRef of the run's NoiseTable], read once per process (a read-only view
        of the object store's shared memory on this node)."""
        t0 = time.perf_counter()
        if self.table is None:
            import ray

            self.table = ray.get(table_ref[0])
        directions = self.table.directions(offsets, weights.shape)
        candidates = steps.perturbed_weights(weights, directions, noise)
        returns, n_steps, stat = self.local.evaluate_starts(candidates, mean, inv_std, starts)
        self.shards_done += 1
        return returns, n_steps, (stat.count, stat.mean, stat.m2), time.perf_counter() - t0


def shard_bounds(n_directions: int, n_workers: int) -> list[tuple[int, int]]:
    """Contiguous, non-empty [lo, hi) blocks of directions, as even as they can be."""
    n = min(n_directions, n_workers)
    cuts = [n_directions * i // n for i in range(n + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


class RayBackend:
    """algorithm.TableBackend over Ray actors (one CPU each) of the connected cluster."""

    def __init__(self, spec: EpisodeSpec, ars: ArsConfig, table: NoiseTable, workers: int | None = None,
                 cluster_info: ClusterInfo | None = None) -> None:  # fmt: skip
        ray = import_ray()
        if not ray.is_initialized():
            raise RayError("RayBackend needs a connected cluster (ray_backend.connect)")
        self.ray = ray
        self.spec = spec
        self.k = int(ars.rollouts_per_direction)
        self.sampler = LocalBackend(spec, self.k)  # draws the start noise, runs nothing
        self.table = table
        self.cluster_info = cluster_info
        cpus = int(ray.cluster_resources().get("CPU", 0))
        self.n_workers = int(workers) if workers is not None else max(cpus, 1)
        if self.n_workers < 1:
            raise RayError(f"--workers {workers}: need at least 1")
        if self.n_workers > cpus:
            raise RayError(f"--workers {self.n_workers}: the cluster has {cpus} CPUs (one worker each)")
        self.last_shard_s: list[float] = []  # compute time of each shard of the last iteration
        self.table_ref = ray.put(table)  # once; every worker process reads it from here, by reference
        actor = ray.remote(num_cpus=1, max_restarts=ACTOR_RESTARTS, max_task_retries=ACTOR_RESTARTS)(RolloutWorker)
        self.actors = [
            actor.remote(spec, self.k, ars.reward_shift, ars.normalize_states)
            for _ in range(self.n_workers)
        ]
        zero = np.zeros((ACTION_SIZE, O.SIZE))
        self._get([a.warm.remote(zero) for a in self.actors], WARMUP_TIMEOUT_S, "starting the workers")

    def _get(self, refs: list, timeout_s: float, what: str) -> list:
        ray = self.ray
        try:
            return ray.get(refs, timeout=timeout_s)
        except ray.exceptions.GetTimeoutError:
            # the refs are actor tasks, which Ray cannot force-cancel: stop the workers instead
            # (their CPUs go back to the cluster; this backend is done either way)
            self.close()
            raise RayError(f"{what}: no result within {timeout_s:g} s (cluster busy, or too few CPUs?)") from None
        except ray.exceptions.RayActorError as exc:
            raise RayError(f"{what}: a worker failed and was not replaced ({_first_line(exc)})") from None

    def describe(self) -> dict:
        """What the run folder records of this backend."""
        info = self.cluster_info
        return {
            "backend": "ray", "workers": self.n_workers,
            "cluster_cpus": int(self.ray.cluster_resources().get("CPU", 0)),
            "cluster_nodes": info.nodes if info else None, "address": info.address if info else None,
            "ray_version": self.ray.__version__,
        }  # fmt: skip

    def worker_status(self) -> list[tuple[int, int]]:
        """(process id, shards done by that process) per worker, for fault tests and benchmarks."""
        return self._get([a.status.remote() for a in self.actors], WARMUP_TIMEOUT_S, "asking the workers")

    def submit(self, weights: np.ndarray, offsets: np.ndarray, noise: float, mean: np.ndarray,
               inv_std: np.ndarray, starts: np.ndarray) -> tuple[list, list[tuple[int, int]]]:  # fmt: skip
        """Send each worker its shard; the pending results and the shards' bounds."""
        bounds = shard_bounds(len(offsets), self.n_workers)
        # M and the normalisation are a few hundred bytes: sent inline with each shard
        refs = [
            actor.evaluate.remote([self.table_ref], weights, offsets[lo:hi], noise, mean, inv_std, starts[lo * self.k : hi * self.k])
            for actor, (lo, hi) in zip(self.actors, bounds)
        ]
        return refs, bounds

    def gather(self, refs: list, bounds: list[tuple[int, int]], n_directions: int, dim: int):
        """The shards' results in the layout of Backend.evaluate."""
        results = self._get(refs, ITERATION_TIMEOUT_S, "an iteration")
        returns = np.empty(2 * n_directions)
        n_steps = np.empty(2 * n_directions, dtype=np.int64)
        stat = RunningStat.empty(dim)
        for (lo, hi), (r, s, (count, mean, m2), _) in zip(bounds, results):
            n = hi - lo
            returns[lo:hi], returns[n_directions + lo : n_directions + hi] = r[:n], r[n:]
            n_steps[lo:hi], n_steps[n_directions + lo : n_directions + hi] = s[:n], s[n:]
            stat = stat.merge(RunningStat(int(count), mean, m2))
        self.last_shard_s = [res[3] for res in results]
        return returns, n_steps, stat

    def evaluate_offsets(self, weights: np.ndarray, offsets: np.ndarray, noise: float, mean: np.ndarray,
                         inv_std: np.ndarray, rng: np.random.Generator):  # fmt: skip
        # the start noise drawn as LocalBackend draws it: the run's RNG is left in the same state
        starts = self.sampler.sample_starts(len(offsets), rng)
        refs, bounds = self.submit(weights, offsets, noise, mean, inv_std, starts)
        return self.gather(refs, bounds, len(offsets), weights.shape[-1])

    def close(self) -> None:
        """Stop the workers (the cluster stays up)."""
        for actor in self.actors:
            self.ray.kill(actor, no_restart=True)
        self.actors = []
