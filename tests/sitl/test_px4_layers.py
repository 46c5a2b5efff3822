"""bridge.sitl imports the shared top level of bridge and arsquad.sim, never the other roles
(DESIGN.md), and its CLI module builds its parser without pymavlink (checked in a fresh interpreter)."""

import json
import subprocess
import sys

import pytest

CASES = [
    ("bridge.sitl.px4_server", ["bridge.autopilot", "bridge.pilot", "arsquad.envs", "arsquad.ars", "arsquad.viz", "rerun", "matplotlib"]),
    ("bridge.sitl.px4_process", ["bridge.autopilot", "bridge.pilot", "pymavlink", "arsquad.envs"]),
    # building the whole `arsquad` parser, `sitl` verbs included
    ("arsquad.cli; arsquad.cli.build_parser()", ["pymavlink", "numba", "bridge.sitl.px4_server", "arsquad.sim.dynamics"]),
]


@pytest.mark.parametrize("module,forbidden", CASES)
def test_sitl_layer_imports(module, forbidden):
    code = f"import json, sys; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    loaded = set(json.loads(out.stdout))
    assert not [m for m in forbidden if m in loaded or any(x.startswith(m + ".") for x in loaded)]
