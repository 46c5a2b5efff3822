"""Linear policy files and the one `act`: a = clip(offset + M diag(1/std) (obs - mean), -1, 1).

This module imports only numpy and yaml (and arsquad's dependency-free errors), so a companion computer can load and run a policy
without the trainer, the simulator or gymnasium.

The offset is the hover action of the policy's vehicle and control level (ARS's linear map has no
bias of its own; expressing actions around hover lets a zero matrix hold a level vehicle). A
feature whose std is below STD_FLOOR counts as having infinite std: it contributes nothing.

File format (YAML, human readable, version 1): see `Policy` fields; floats are written with
full precision, so save -> load round-trips exactly.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from arsquad.errors import UserError

FORMAT = "arsquad-policy"
VERSION = 1
STD_FLOOR = 1e-8
CONTROL_LEVELS = ("motors", "ctbr")


class PolicyError(UserError):
    """A policy file that cannot be used; one line naming the file and the problem."""


@dataclass(frozen=True, eq=False)
class Policy:
    weights: np.ndarray  # (n_actions, n_obs): M
    obs_mean: np.ndarray  # (n_obs,)
    obs_std: np.ndarray  # (n_obs,)
    action_offset: np.ndarray  # (n_actions,): the hover action
    observation_names: tuple[str, ...]
    action_names: tuple[str, ...]
    control: str  # "motors" or "ctbr"
    vehicle: str
    task: str
    control_rate_hz: float
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def inv_std(self) -> np.ndarray:
        return inverse_std(self.obs_std)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Normalised actions for observations (n_obs,) or (N, n_obs)."""
        return act(self, obs)

    def equals(self, other: "Policy") -> bool:
        """Exact equality of every field (arrays bit for bit)."""
        arrays = ("weights", "obs_mean", "obs_std", "action_offset")
        same_arrays = all(np.array_equal(getattr(self, a), getattr(other, a)) for a in arrays)
        rest = ("observation_names", "action_names", "control", "vehicle", "task", "control_rate_hz", "provenance")
        return same_arrays and all(getattr(self, k) == getattr(other, k) for k in rest)


def inverse_std(std: np.ndarray) -> np.ndarray:
    """1/std, with 0 where std < STD_FLOOR (such a feature contributes nothing)."""
    std = np.asarray(std, dtype=np.float64)
    safe = np.where(std < STD_FLOOR, 1.0, std)
    return np.where(std < STD_FLOOR, 0.0, 1.0 / safe)


def linear_actions(
    weights: np.ndarray, offset: np.ndarray, mean: np.ndarray, inv_std: np.ndarray, obs: np.ndarray
) -> np.ndarray:
    """The linear map of every arsquad policy, batched: weights (4, n) shared, or (N, 4, n) one
    per observation row (ARS's perturbed policies). Returns actions clipped to [-1, 1]."""
    z = (np.asarray(obs, dtype=np.float64) - mean) * inv_std
    # summed term by term in feature order, the same order whatever the batch (a row's action
    # does not depend on which other rows were computed with it) and the order of the compiled
    # copy in ars.fused, which is tested equal to this bit for bit
    w = weights if weights.ndim == 3 else weights[None]
    a = w[..., 0] * z[:, None, 0]
    for j in range(1, z.shape[1]):
        a = a + w[..., j] * z[:, None, j]
    return np.clip(offset + a, -1.0, 1.0)


def act(policy: Policy, obs: np.ndarray) -> np.ndarray:
    """The one `act`: used by evaluation, the gymnasium wrapper and the MAVLink pilot."""
    obs = np.asarray(obs, dtype=np.float64)
    single = obs.ndim == 1
    a = linear_actions(policy.weights, policy.action_offset, policy.obs_mean, policy.inv_std, np.atleast_2d(obs))
    return a[0] if single else a


def as_gym_policy(policy: Policy):
    """A callable obs -> action (float32) for gymnasium loops: `env.step(pi(obs))`."""

    def pi(obs):
        return act(policy, obs).astype(np.float32)

    return pi


# ---- files ------------------------------------------------------------------------------------
def _floats(a: np.ndarray) -> list:
    return np.asarray(a, dtype=np.float64).tolist()


def to_dict(policy: Policy) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "version": VERSION,
        "control": policy.control,
        "vehicle": policy.vehicle,
        "task": policy.task,
        "control_rate_hz": float(policy.control_rate_hz),
        "observation": list(policy.observation_names),
        "action": list(policy.action_names),
        "action_offset": _floats(policy.action_offset),
        "obs_mean": _floats(policy.obs_mean),
        "obs_std": _floats(policy.obs_std),
        "weights": _floats(policy.weights),
        "provenance": policy.provenance,
    }


def save(policy: Policy, path: str | Path) -> None:
    """Write the policy file atomically (temporary file, then rename)."""
    path = Path(path)
    text = "# arsquad linear policy: a = clip(action_offset + weights @ ((obs - obs_mean) / obs_std), -1, 1)\n"
    text += yaml.safe_dump(to_dict(policy), sort_keys=False, width=100)
    atomic_write_text(path, text)


def atomic_write_text(path: Path, text: str) -> None:
    """Write a text file so that readers see the old or the new file, never half of one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def from_dict(data: Any, where: str = "policy") -> Policy:
    """Build a Policy from parsed YAML, checking every field; errors are one line."""

    def fail(msg: str):
        raise PolicyError(f"{where}: {msg}")

    if not isinstance(data, dict):
        fail("not a policy file (expected a mapping)")
    if data.get("format") != FORMAT:
        fail(f"not an arsquad policy file (format: {data.get('format')!r})")
    if data.get("version") != VERSION:
        fail(f"unknown policy version {data.get('version')!r} (this arsquad reads version {VERSION})")
    keys = {"format", "version", "control", "vehicle", "task", "control_rate_hz", "observation", "action",
            "action_offset", "obs_mean", "obs_std", "weights", "provenance"}  # fmt: skip
    unknown = sorted(set(data) - keys)
    if unknown:
        fail(f"{unknown[0]}: unknown key")
    missing = sorted(keys - set(data) - {"provenance"})
    if missing:
        fail(f"{missing[0]}: missing key")
    if data["control"] not in CONTROL_LEVELS:
        fail(f"control: must be one of {', '.join(CONTROL_LEVELS)}, got {data['control']!r}")
    for key in ("vehicle", "task"):
        if not isinstance(data[key], str):
            fail(f"{key}: expected a string")
    names = {}
    for key in ("observation", "action"):
        v = data[key]
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v) or not v:
            fail(f"{key}: expected a list of names")
        names[key] = tuple(v)
    n_obs, n_act = len(names["observation"]), len(names["action"])

    def array(key: str, shape: tuple[int, ...]) -> np.ndarray:
        try:
            a = np.array(data[key], dtype=np.float64)
        except (TypeError, ValueError):
            fail(f"{key}: expected numbers")
        if a.shape != shape:
            fail(f"{key}: expected shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            fail(f"{key}: contains a non-finite number")
        return a

    rate = data["control_rate_hz"]
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        fail(f"control_rate_hz: expected a positive number, got {rate!r}")
    std = array("obs_std", (n_obs,))
    if np.any(std < 0):
        fail("obs_std: must be >= 0")
    provenance = data.get("provenance") or {}
    if not isinstance(provenance, dict):
        fail("provenance: expected a mapping")
    return Policy(
        weights=array("weights", (n_act, n_obs)),
        obs_mean=array("obs_mean", (n_obs,)),
        obs_std=std,
        action_offset=array("action_offset", (n_act,)),
        observation_names=names["observation"],
        action_names=names["action"],
        control=data["control"],
        vehicle=data["vehicle"],
        task=data["task"],
        control_rate_hz=float(rate),
        provenance=provenance,
    )


SHIPPED_DIR = Path(__file__).resolve().parent.parent / "policies"  # the top-level policies/ (a link)


def shipped_names() -> list[str]:
    """Names of the shipped policies (files of the top-level policies/ folder, which the installed
    package carries as arsquad/policies/)."""
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.yaml"))


def resolve(name_or_path: str | Path) -> Path:
    """A shipped policy by name (`hover-x500-motors`), or else the path given."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or len(path.parts) != 1 or path.exists():
        return path
    shipped = SHIPPED_DIR / f"{path}.yaml"
    if not shipped.is_file():
        names = ", ".join(shipped_names())
        raise PolicyError(f"{path}: no such policy (shipped: {names}; or give a policy file's path)")
    return shipped


def load(path: str | Path, controls: tuple[str, ...] | None = None) -> Policy:
    """Read a policy file, or a shipped policy by name. `controls`: the control levels the caller
    can fly; another is an error."""
    path = resolve(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise PolicyError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        raise PolicyError(f"{path}: not valid YAML") from None
    policy = from_dict(data, str(path))
    if controls is not None and policy.control not in controls:
        raise PolicyError(
            f"{path}: control level {policy.control!r} cannot be flown here (supported: {', '.join(controls)})"
        )
    return policy
