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
