"""numba's on-disk cache of the kernels: a cache that no longer matches is rebuilt, not loaded."""

import json
import os
import subprocess
import sys
from pathlib import Path

STEP = """
import json, numpy as np
from arsquad.sim import dynamics, kernel_cache
from arsquad.sim.vehicle import load_vehicle
v = load_vehicle("x500")
s = dynamics.step(dynamics.hover_state(v, 3), np.full((3, 4), 0.6), v, "motors", n_steps=20)
print(json.dumps({"state": s.tolist(), "current": kernel_cache.is_current(), "warm": kernel_cache.is_warm()}))
"""


def _run(cache_dir: Path) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    out = subprocess.run([sys.executable, "-c", STEP], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_stale_or_foreign_cache_is_rebuilt_not_loaded(tmp_path):
    first = _run(tmp_path)
    assert first["current"]
    assert not first["warm"], "a process that compiled one kernel is no warm-up: setup must still run it"
    cached = [f for f in tmp_path.rglob("*.nbc")]
    assert cached, "numba wrote no cache"
    # another machine's or another version's cache: a different stamp, unreadable entries
    for f in cached:
        f.write_bytes(b"not machine code")
    stamps = list(tmp_path.rglob("arsquad-kernels.stamp"))
    assert len(stamps) == 1
    stamps[0].write_text("from another numba on another CPU")
    again = _run(tmp_path)
    assert again["current"]
    assert again["state"] == first["state"]
    assert all(f.read_bytes() != b"not machine code" for f in tmp_path.rglob("*.nbc"))


AFTER_WARMUP = """
import importlib, json, sys, tempfile
import gymnasium as gym
import numpy as np
import arsquad
from arsquad import cli
from arsquad.sim import kernel_cache
from arsquad.tasks.episode import PARALLEL_MIN_ENVS
out = tempfile.mkdtemp()
cli.main(["train", "hover-x500-motors", "--iterations", "1", "--quiet", "--out", out + "/run"])
cli.main(["eval", "hover-x500-ctbr", "--episodes", "8", "--randomize", "--json"])
for n in (3, PARALLEL_MIN_ENVS + 1):  # one thread, and a batch split across threads
    env = gym.make_vec("arsquad/Hover-v0", num_envs=n, vectorization_mode="vector_entry_point", vehicle="x500")
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.hover_action)
env = gym.make("arsquad/Hover-v0", vehicle="x500", randomize_init=True)
env.reset(seed=0)
env.step(env.unwrapped.hover_action)
misses = {}
for rel in kernel_cache.KERNEL_MODULES:
    module = importlib.import_module("arsquad." + rel[:-3].replace("/", "."))
    for name, f in vars(module).items():
        if hasattr(f, "stats") and hasattr(f, "signatures"):
            misses.update({f"{rel}:{name}{sig}": n for sig, n in f.stats.cache_misses.items()})
print(json.dumps(misses))
"""


def test_after_the_warm_up_training_eval_and_the_envs_compile_nothing(tmp_path):
    """What tools/setup.sh leaves (python -m arsquad.warmup) holds every signature that a
    training run, an evaluation and the envs then use: none of them misses numba's cache."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "NUMBA_NUM_THREADS": "2"}
    warm = subprocess.run([sys.executable, "-m", "arsquad.warmup"], env=env, capture_output=True, text=True, timeout=900)
    assert warm.returncode == 0, warm.stderr[-2000:]
    out = subprocess.run([sys.executable, "-c", AFTER_WARMUP], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {}
