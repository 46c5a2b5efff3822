"""Who may import whom (DESIGN.md), checked in a fresh interpreter per layer.

gymnasium itself is loaded by `import arsquad`, which registers the environments (DESIGN.md);
the layers below the envs must not load the envs, the trainer, Rerun, matplotlib or MAVLink."""

import json
import subprocess
import sys

import pytest

CASES = [
    # module imported, modules that must not be loaded by it
    ("arsquad", ["arsquad.sim", "arsquad.envs", "arsquad.ars", "arsquad.viz", "numba", "rerun", "matplotlib", "pymavlink"]),
    ("arsquad.sim.dynamics", ["arsquad.tasks", "arsquad.envs", "arsquad.ars", "arsquad.viz", "rerun", "matplotlib", "pymavlink"]),
    ("arsquad.tasks.rollout", ["arsquad.envs", "arsquad.ars", "arsquad.viz", "rerun", "matplotlib", "pymavlink"]),
    ("arsquad.envs.vector", ["arsquad.ars", "arsquad.viz", "rerun", "matplotlib", "pymavlink"]),
    ("arsquad.cli", ["arsquad.viz", "rerun", "matplotlib", "pymavlink", "arsquad.envs", "numba"]),
    # bridge: sim, tasks and the policy module only; never the envs, the trainer or viz
    ("bridge.pilot", ["arsquad.envs", "arsquad.ars.trainer", "arsquad.ars.backend", "arsquad.viz", "rerun", "matplotlib"]),
    ("bridge.server", ["arsquad.envs", "arsquad.ars", "arsquad.viz", "rerun", "matplotlib"]),
]


@pytest.mark.parametrize("module,forbidden", CASES)
def test_layer_imports(module, forbidden):
    code = f"import json, sys; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    loaded = set(json.loads(out.stdout))
    bad = [m for m in forbidden if m in loaded]
    assert not bad, f"importing {module} loaded {bad}"
