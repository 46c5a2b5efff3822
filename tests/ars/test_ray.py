"""The Ray backend against the local one on a real Ray cluster (2 CPUs on 127.0.0.1, started once
for the module and shut down after it): equal runs for a seed, resume across backends, a worker
killed mid-iteration, the CLI, and the one-line errors (Ray missing, a cluster out of reach)."""

import csv
import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

ray = pytest.importorskip("ray", reason="the Ray tests need the extra: pip install -e '.[ray]' (tools/setup.sh installs it)")

from arsquad.ars import steps  # noqa: E402
from arsquad.ars import ray_backend as rb  # noqa: E402
from arsquad.ars.config import load_train_config  # noqa: E402
from arsquad.ars.noise import NoiseTable  # noqa: E402
from arsquad.ars.trainer import Trainer, build_spec, local_backend  # noqa: E402
from arsquad.sim.control import ACTION_SIZE  # noqa: E402
from arsquad.tasks.core import O  # noqa: E402

CPUS = 2
# Ray binds a machine's outward address unless told it runs on one host: this keeps it on loopback
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}


@pytest.fixture(scope="module")
def cluster():
    saved = {k: os.environ.get(k) for k in LOOPBACK_ENV}
    os.environ.update(LOOPBACK_ENV)
    info = rb.connect(None, CPUS)
    try:
        yield info
    finally:
        rb.disconnect()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def small_config(variant="V2-t", iterations=4, **ars):
    """Randomised starts, 1 s episodes, N = 5 (shards of 3 and 2 directions on 2 workers), 2
    episodes per direction: small, and every layout detail of the shards is exercised."""
    cfg = load_train_config("hover-udacity-motors")
    return dataclasses.replace(
        cfg,
        task_overrides={"runtime_s": 1.0},
        ars=dataclasses.replace(cfg.ars, variant=variant, iterations=iterations, n_directions=5, top_directions=3,
                                rollouts_per_direction=2, **ars),  # fmt: skip
        eval=dataclasses.replace(cfg.eval, every=2, episodes=4, trace_episodes=1),
        checkpoint_every=2,
    )


def ray_factory(workers=CPUS):
    return lambda spec, ars, table: rb.RayBackend(spec, ars, table, workers)


def read_log(run_dir):
    with (run_dir / "log.csv").open() as f:
        return list(csv.DictReader(f))


def assert_runs_equal(a, b, rtol):
    """Log (but wall time) and policy equal: exactly with rtol 0, else within rtol relative."""
    rows_a, rows_b = read_log(a), read_log(b)
    assert [(r["iteration"], r["timesteps"]) for r in rows_a] == [(r["iteration"], r["timesteps"]) for r in rows_b]
    for ra, rb_ in zip(rows_a, rows_b):
        for key in ("reward_mean", "reward_std", "reward_min", "reward_max", "sigma_r", "eval_return", "eval_success_rate"):
            if rtol == 0 or not ra[key]:
                assert ra[key] == rb_[key], key
            else:
                np.testing.assert_allclose(float(rb_[key]), float(ra[key]), rtol=rtol, atol=0, err_msg=key)
    pa, pb = (yaml.safe_load((d / "policy.yaml").read_text()) for d in (a, b))
    for key in ("weights", "obs_mean", "obs_std"):
        if rtol == 0:
            assert pa[key] == pb[key], key
        else:
            np.testing.assert_allclose(np.array(pb[key]), np.array(pa[key]), rtol=rtol, atol=1e-15, err_msg=key)
    assert pa["provenance"]["iterations"] == pb["provenance"]["iterations"]
    assert pa["provenance"]["timesteps"] == pb["provenance"]["timesteps"]


def test_v1_run_on_ray_is_bit_for_bit_the_local_run(cluster, tmp_path):
    # V1 has no state statistics: every number travels unchanged, so the run is bit for bit
    cfg = small_config("V1-t")
    Trainer.create(cfg, tmp_path / "local").run()
    Trainer.create(cfg, tmp_path / "ray", ray_factory()).run()
    assert_runs_equal(tmp_path / "local", tmp_path / "ray", rtol=0)
    sessions = yaml.safe_load((tmp_path / "ray" / "backend.yaml").read_text())["sessions"]
    assert sessions == [{**sessions[0], "from_iteration": 0, "backend": "ray", "workers": CPUS, "cluster_cpus": CPUS}]


def test_v2_run_on_ray_equals_the_local_run_to_1e_12_and_stops_at_the_same_iteration(cluster, tmp_path):
    # V2: the shards' state statistics are merged shard by shard, a different summation order
    cfg = small_config("V2-t", iterations=6)
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, success_target=0.25))
    local = Trainer.create(cfg, tmp_path / "local").run(until_success=True)
    on_ray = Trainer.create(cfg, tmp_path / "ray", ray_factory()).run(until_success=True)
    assert on_ray.iterations == local.iterations and on_ray.reached_target == local.reached_target
    assert_runs_equal(tmp_path / "local", tmp_path / "ray", rtol=1e-12)
    # one worker: one shard, its statistics summed in the batch's order, so bit for bit
    Trainer.create(cfg, tmp_path / "one", ray_factory(workers=1)).run(until_success=True)
    assert_runs_equal(tmp_path / "local", tmp_path / "one", rtol=0)


def test_a_run_resumed_on_the_other_backend_equals_the_uninterrupted_run(cluster, tmp_path):
    cfg = small_config("V1-t")
    Trainer.create(cfg, tmp_path / "full").run()
    Trainer.create(cfg, tmp_path / "half", ray_factory()).run(stop_after=2)
    Trainer.resume(tmp_path / "half", local_backend).run()
    assert_runs_equal(tmp_path / "full", tmp_path / "half", rtol=0)
    sessions = yaml.safe_load((tmp_path / "half" / "backend.yaml").read_text())["sessions"]
    assert [(s["from_iteration"], s["backend"]) for s in sessions] == [(0, "ray"), (2, "local")]


def test_a_worker_killed_mid_iteration_is_replaced_and_the_iteration_gives_the_same_result(cluster):
    cfg = small_config("V2-t")
    cfg = dataclasses.replace(cfg, task_overrides={"runtime_s": 3.0}, ars=dataclasses.replace(cfg.ars, n_directions=64))
    spec, table = build_spec(cfg), NoiseTable(cfg.seed, cfg.ars.noise_table_size)
    rng = np.random.default_rng(5)
    weights = 0.01 * rng.standard_normal((ACTION_SIZE, O.SIZE))
    mean, inv_std = 0.1 * rng.standard_normal(O.SIZE), 1.0 + rng.random(O.SIZE)
    offsets = table.sample_offsets(rng, cfg.ars.n_directions, weights.size)
    local = local_backend(spec, cfg.ars, table)
    starts = local.sample_starts(len(offsets), rng)
    candidates = steps.perturbed_weights(weights, table.directions(offsets, weights.shape), cfg.ars.noise)
    want_returns, want_steps, want_stat = local.evaluate_starts(candidates, mean, inv_std, starts)
    backend = rb.RayBackend(spec, cfg.ars, table, CPUS)
    try:
        pids = [pid for pid, _ in backend.worker_status()]
        refs, bounds = backend.submit(weights, offsets, cfg.ars.noise, mean, inv_std, starts)
        os.kill(pids[0], signal.SIGKILL)  # its shard (30 ms of compute here) is on its way or running
        returns, n_steps, stat = backend.gather(refs, bounds, len(offsets), O.SIZE)
        after = backend.worker_status()
    finally:
        backend.close()
    assert after[0][0] != pids[0], "worker 0 was not replaced"
    assert after[0][1] == 1, "the replacement did not rerun the killed worker's shard"
    assert after[1] == (pids[1], 1)
    np.testing.assert_array_equal(returns, want_returns)
    np.testing.assert_array_equal(n_steps, want_steps)
    assert stat.count == want_stat.count
    np.testing.assert_allclose(stat.mean, want_stat.mean, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(stat.m2, want_stat.m2, rtol=1e-12)


def test_workers_that_do_not_start_in_time_are_a_clear_error_and_give_their_cpus_back(cluster, monkeypatch):
    """A warm-up past its timeout (here 1 us: the actors cannot even start) is a RayError naming
    the wait, not Ray's own error about cancelling actor tasks; the workers are stopped, so a
    backend built after it gets the cluster's CPUs and answers."""
    cfg = small_config("V1-t")
    spec, table = build_spec(cfg), NoiseTable(cfg.seed, cfg.ars.noise_table_size)
    monkeypatch.setattr(rb, "WARMUP_TIMEOUT_S", 1e-6)
    with pytest.raises(rb.RayError, match=r"starting the workers: no result within 1e-06 s"):
        rb.RayBackend(spec, cfg.ars, table, CPUS)
    monkeypatch.setattr(rb, "WARMUP_TIMEOUT_S", 120.0)
    backend = rb.RayBackend(spec, cfg.ars, table, CPUS)  # would wait out its own timeout on held CPUs
    try:
        assert [n for _, n in backend.worker_status()] == [0] * CPUS
    finally:
        backend.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_cli(args, timeout_s=180, env=None):
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "arsquad.cli", *args], capture_output=True, text=True,
                         timeout=timeout_s, env={**os.environ, **(env or {})})  # fmt: skip
    return out, time.perf_counter() - t0


def test_cli_train_on_an_existing_cluster_by_address_equals_local_train(cluster, tmp_path):
    address = ray.get_runtime_context().gcs_address
    common = ["train", "hover-udacity-motors", "--iterations", "3", "--quiet", "--seed", "7"]
    local, _ = run_cli([*common, "--out", str(tmp_path / "local")])
    on_ray, _ = run_cli([*common, "--out", str(tmp_path / "ray"), "--backend", "ray", "--address", address, "--workers", "2"])
    assert local.returncode == 0, local.stderr
    assert on_ray.returncode == 0, on_ray.stderr
    assert_runs_equal(tmp_path / "local", tmp_path / "ray", rtol=1e-12)
    (session,) = yaml.safe_load((tmp_path / "ray" / "backend.yaml").read_text())["sessions"]
    assert (session["backend"], session["workers"], session["cluster_cpus"], session["address"]) == ("ray", 2, CPUS, address)


def test_an_unreachable_cluster_is_one_line_and_exit_2_quickly(tmp_path):
    out, took_s = run_cli(["train", "hover-udacity-motors", "--out", str(tmp_path / "x"), "--backend", "ray",
                           "--address", f"127.0.0.1:{free_port()}"], timeout_s=60)  # fmt: skip
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "cannot reach the Ray cluster at 127.0.0.1:" in out.stderr
    assert took_s < 30
    assert not (tmp_path / "x").exists()


def test_an_address_that_answers_but_is_no_ray_head_gives_up_within_the_connect_wait():
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(4)
        port = silent.getsockname()[1]
        code = (
            "import sys; from arsquad.ars import ray_backend as rb\n"
            f"try: rb.connect('127.0.0.1:{port}', timeout_s=3)\n"
            "except rb.RayError as e: print(e); sys.exit(2)\n"
        )
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        took_s = time.perf_counter() - t0
    assert out.returncode == 2, out.stderr
    assert out.stdout.strip().startswith(f"no answer from a Ray cluster at 127.0.0.1:{port} within 3 s") or out.stdout.startswith("cannot join")
    assert took_s < 30


def test_without_ray_the_backend_is_a_one_line_error_naming_the_extra(tmp_path):
    code = (
        "import sys; sys.modules['ray'] = None\n"  # as if not installed
        "from arsquad.cli import main\n"
        f"sys.exit(main(['train', 'hover-udacity-motors', '--out', {str(tmp_path / 'x')!r}, '--backend', 'ray']))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == "arsquad train: --backend ray needs Ray, the optional extra: pip install 'arsquad[ray]'"


def test_shards_cover_the_directions_in_order_without_empty_ones():
    assert rb.shard_bounds(5, 2) == [(0, 2), (2, 5)]
    assert rb.shard_bounds(3, 8) == [(0, 1), (1, 2), (2, 3)]
    for n, w in [(1, 1), (16, 3), (512, 64), (7, 7)]:
        b = rb.shard_bounds(n, w)
        assert b[0][0] == 0 and b[-1][1] == n and all(hi > lo for lo, hi in b)
        assert all(b[i][1] == b[i + 1][0] for i in range(len(b) - 1))
        assert max(hi - lo for lo, hi in b) - min(hi - lo for lo, hi in b) <= 1


# ---- sweeps ------------------------------------------------------------------------------------
from arsquad.ars import ray_sweep  # noqa: E402
from arsquad.ars import sweep as sw  # noqa: E402


def sweep_config():
    """4 iterations at most, evaluated every 2 (success at 0.25 on 4 episodes, so some runs stop
    early and some do not)."""
    cfg = small_config("V1-t", iterations=4)
    return dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, success_target=0.25))


def run_rows(out):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in sw.read_runs(out)]


def test_a_sweep_on_ray_tasks_writes_the_local_pool_s_tables_and_run_folders(cluster, tmp_path):
    seeds = [3, 11, 40]
    sw.sweep(sweep_config(), seeds, tmp_path / "local", workers=1)
    seen = []
    sw.sweep(sweep_config(), seeds, tmp_path / "ray", workers=2, progress=seen.append, runner=ray_sweep.run_on_ray(2))
    assert run_rows(tmp_path / "ray") == run_rows(tmp_path / "local")
    assert len(seen) == 3  # a row as each run finished
    for s in seeds:
        a, b = tmp_path / "local" / "runs" / f"base-seed{s}", tmp_path / "ray" / "runs" / f"base-seed{s}"
        assert sorted(ray_sweep.folder_files(a)) == sorted(ray_sweep.folder_files(b))
        assert_runs_equal(a, b, rtol=0)


def test_an_interrupted_ray_sweep_keeps_its_rows_and_resume_runs_only_the_rest(cluster, tmp_path):
    seeds = [3, 11, 40, 77]
    sw.sweep(sweep_config(), seeds, tmp_path / "full", workers=1)

    def stop_after_first(row):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sw.sweep(sweep_config(), seeds, tmp_path / "cut", workers=1, progress=stop_after_first, runner=ray_sweep.run_on_ray(1))
    kept = sw.read_runs(tmp_path / "cut")
    assert len(kept) == 1
    resumed = []
    sw.sweep(sweep_config(), seeds, tmp_path / "cut", workers=2, progress=resumed.append, resume=True, runner=ray_sweep.run_on_ray(2))
    assert sorted(r["seed"] for r in resumed) == sorted(set(seeds) - {kept[0]["seed"]})
    assert run_rows(tmp_path / "cut") == run_rows(tmp_path / "full")
    with pytest.raises(sw.SweepError, match="another seeds"):
        sw.sweep(sweep_config(), [3, 11], tmp_path / "cut", resume=True, runner=ray_sweep.run_on_ray(2))


def test_an_unfinished_run_folder_travels_to_its_task_and_continues_to_the_same_result(cluster, tmp_path):
    cfg = dataclasses.replace(sweep_config(), seed=11)
    Trainer.create(cfg, tmp_path / "full").run(until_success=True)
    Trainer.create(cfg, tmp_path / "half").run(until_success=True, stop_after=2)
    job = sw.Job(cfg, "base", tmp_path / "half")
    row, files = ray.get(ray.remote(num_cpus=1)(ray_sweep.train_in_task).remote(job, ray_sweep.folder_files(job.run_dir)), timeout=120)
    ray_sweep.write_files(job.run_dir, files)
    assert_runs_equal(tmp_path / "full", tmp_path / "half", rtol=0)
    assert row["iterations"] == int(read_log(tmp_path / "full")[-1]["iteration"])


def test_cli_sweep_on_ray_by_address_writes_the_local_sweep_s_rows(cluster, tmp_path):
    address = ray.get_runtime_context().gcs_address
    common = ["sweep", "hover-udacity-motors", "--seeds", "2", "--iterations", "2", "--quiet"]
    local, _ = run_cli([*common, "--out", str(tmp_path / "local")])
    on_ray, _ = run_cli([*common, "--out", str(tmp_path / "ray"), "--backend", "ray", "--address", address])
    assert local.returncode == 0, local.stderr
    assert on_ray.returncode == 0, on_ray.stderr
    assert run_rows(tmp_path / "ray") == run_rows(tmp_path / "local")
    assert json.loads((tmp_path / "ray" / "sweep.json").read_text())["backend"] == "ray"
