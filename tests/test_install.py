"""The installed package carries the shipped policies: a wheel built from the checkout, installed
into a fresh virtual environment, evaluates a shipped policy by name from another folder.

The new environment borrows the test environment's third-party packages through a path file
(so nothing is downloaded), but not its editable arsquad: a path added by a .pth file is not a
site directory, so the editable install's own .pth hook there is not run."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd: list[str], cwd: Path, timeout_s: float, env: dict | None = None) -> subprocess.CompletedProcess:
    out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout_s, env=env)
    assert out.returncode == 0, f"{' '.join(map(str, cmd))} failed ({out.returncode}):\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}"
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """bin/ of a fresh venv with arsquad installed from a wheel of the checkout (tracked files)."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=30).stdout
    for rel in filter(None, files.decode().split("\0")):
        s, d = ROOT / rel, src / rel
        d.parent.mkdir(parents=True, exist_ok=True)
        if s.is_symlink():
            d.symlink_to(os.readlink(s))
        elif s.is_file():
            shutil.copy2(s, d)
    wheels = tmp / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels), str(src)],
         tmp, 300)
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp, 120)
    site = Path(subprocess.run([str(venv / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True, timeout=60).stdout.strip())
    (site / "borrowed-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    wheel = next(wheels.glob("arsquad-*.whl"))
    _run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "--no-deps", "-q", str(wheel)],
         tmp, 300)
    return venv / "bin"


def test_wheel_carries_every_shipped_policy(installed):
    code = ("import arsquad, pathlib; from arsquad.ars import policy; "
            "print(pathlib.Path(arsquad.__file__).parent); print(' '.join(policy.shipped_names()))")
    out = _run([str(installed / "python"), "-c", code], installed.parent.parent, 120).stdout.split("\n")
    package_dir, names = Path(out[0]), out[1].split()
    assert ROOT not in package_dir.parents, f"imported the checkout's arsquad, not the installed one: {package_dir}"
    assert not (package_dir / "policies").is_symlink()
    assert sorted(names) == sorted(p.stem for p in (ROOT / "policies").glob("*.yaml"))


def test_installed_eval_by_name_from_another_folder(installed, tmp_path):
    env = dict(os.environ, MAVLINK20="1")
    out = _run([str(installed / "arsquad"), "eval", "hover-x500-motors", "--episodes", "8", "--json"],
               tmp_path, 300, env=env)
    summary = json.loads(out.stdout)
    assert summary["policy"] == "hover-x500-motors"
    assert summary["success_rate"] == 1.0


def test_unknown_policy_name_is_one_line_naming_the_shipped_ones(installed, tmp_path):
    out = subprocess.run([str(installed / "arsquad"), "eval", "no-such-policy"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "no-such-policy: no such policy" in lines[0] and "hover-x500-motors" in lines[0]
