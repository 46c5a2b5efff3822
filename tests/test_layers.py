"""Who may import whom (DESIGN.md), checked in a fresh interpreter per layer.

gymnasium itself is loaded by `import arsquad`, which registers the environments (DESIGN.md);
the layers below the envs must not load the envs, the trainer, Rerun, matplotlib or MAVLink."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

CASES = [
    # module imported, modules that must not be loaded by it
    ("arsquad", ["arsquad.sim", "arsquad.envs", "arsquad.ars", "arsquad.viz", "numba", "rerun", "matplotlib", "pymavlink"]),
    ("arsquad.sim.dynamics", ["arsquad.tasks", "arsquad.envs", "arsquad.ars", "arsquad.viz", "rerun", "matplotlib", "pymavlink"]),
    ("arsquad.tasks.rollout", ["arsquad.envs", "arsquad.ars", "arsquad.viz", "rerun", "matplotlib", "pymavlink"]),
    ("arsquad.envs.vector", ["arsquad.ars", "arsquad.viz", "rerun", "matplotlib", "pymavlink"]),
    ("arsquad.cli", ["arsquad.viz", "rerun", "matplotlib", "pymavlink", "arsquad.envs", "numba"]),
    # Ray is an optional extra: the trainer and the sweep never load it, nor does the Ray module until used
    ("arsquad.ars.trainer", ["ray"]),
    ("arsquad.ars.sweep", ["ray"]),
    ("arsquad.ars.ray_backend", ["ray"]),
    # bridge: sim, tasks and the policy module only; never the envs, the trainer or viz
    ("bridge.pilot.pilot", ["arsquad.envs", "arsquad.ars.trainer", "arsquad.ars.backend", "arsquad.viz", "rerun", "matplotlib"]),
    ("bridge.autopilot.server", ["arsquad.envs", "arsquad.ars", "arsquad.viz", "rerun", "matplotlib"]),
    # the shared top level of bridge loads none of its three roles
    ("bridge.messages", ["bridge.autopilot", "bridge.pilot", "bridge.sitl"]),
    ("bridge.links", ["bridge.autopilot", "bridge.pilot", "bridge.sitl"]),
]

# bridge's three roles import the shared top level, never each other (DESIGN.md): every module
# of each role's package, imported together, loads no module of the other two
BRIDGE = Path(__file__).resolve().parents[1] / "bridge"
ROLES = ("autopilot", "pilot", "sitl")
ROLE_CASES = [role for role in ROLES if (BRIDGE / role / "__init__.py").exists()]


@pytest.mark.parametrize("module,forbidden", CASES)
def test_layer_imports(module, forbidden):
    code = f"import json, sys; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    loaded = set(json.loads(out.stdout))
    bad = [m for m in forbidden if m in loaded]
    assert not bad, f"importing {module} loaded {bad}"


def role_modules(role: str) -> list[str]:
    return sorted(
        "bridge." + ".".join(p.relative_to(BRIDGE).with_suffix("").parts).removesuffix(".__init__")
        for p in (BRIDGE / role).rglob("*.py")
    )


@pytest.mark.parametrize("role", ROLE_CASES)
def test_bridge_roles_do_not_import_each_other(role):
    modules = role_modules(role)
    code = f"import importlib, json, sys; [importlib.import_module(m) for m in {modules!r}]; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    loaded = set(json.loads(out.stdout))
    others = [f"bridge.{r}" for r in ROLES if r != role]
    bad = sorted(m for m in loaded if any(m == o or m.startswith(o + ".") for o in others))
    assert not bad, f"bridge.{role} ({len(modules)} modules) loaded {bad}"
