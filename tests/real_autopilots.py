"""Where the tests find the real autopilot binaries (PX4 SITL, ArduCopter SITL), and free
instance numbers for them.

Each binary comes from an environment variable (ARSQUAD_PX4: the `px4` binary, its `etc/` beside
its `bin/`; ARSQUAD_ARDUCOPTER: the `arducopter` binary), else from `../shared/autopilots/` beside
the checkout, where CI has them. Where neither is there the tests skip, saying which variable to
set; CI does not skip them, because shared/ lies beside its clone.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_AUTOPILOTS = ROOT.parent / "shared" / "autopilots"


def _binary(env_var: str, default: Path, what: str) -> Path:
    given = os.environ.get(env_var)
    path = Path(given) if given else default
    if not path.is_file() or not os.access(path, os.X_OK):
        where = f"{env_var}={given}" if given else f"{default} (set {env_var} to the binary)"
        pytest.skip(f"{what} not found: {where}")
    return path.resolve()


def px4_binary() -> Path:
    """The PX4 SITL `px4` binary (its ROMFS `etc/` in the folder above `bin/`), or skip."""
    path = _binary("ARSQUAD_PX4", SHARED_AUTOPILOTS / "px4" / "bin" / "px4", "PX4 SITL binary")
    if not (path.parent.parent / "etc").is_dir():
        pytest.skip(f"PX4 SITL binary {path} has no etc/ beside its bin/ folder")
    return path


def arducopter_binary() -> Path:
    """The ArduCopter SITL `arducopter` binary (its `copter.parm` beside it), or skip."""
    return _binary("ARSQUAD_ARDUCOPTER", SHARED_AUTOPILOTS / "ardupilot" / "arducopter", "ArduCopter SITL binary")


def _ports_free(ports: list[int]) -> bool:
    for port in ports:
        for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
            with socket.socket(socket.AF_INET, kind) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    return False
    return True


def _xdist_worker() -> tuple[int, int] | None:
    """(this pytest-xdist worker's index, the number of workers), or None outside xdist."""
    worker, count = os.environ.get("PYTEST_XDIST_WORKER", ""), os.environ.get("PYTEST_XDIST_WORKER_COUNT", "")
    if not (worker.startswith("gw") and worker[2:].isdigit() and count.isdigit()):
        return None
    return int(worker[2:]), int(count)


def _instances(first: int, last: int, block: int) -> range:
    """The instance numbers this process may take from first..last-1: all of them outside xdist;
    under xdist, worker k takes every n-th of the first `block` (k, k + n, ...), so that two
    workers never pick the same number (their free-port checks would race)."""
    worker = _xdist_worker()
    if worker is None:
        return range(first, last)
    k, n = worker
    if k >= n or n > block:
        raise RuntimeError(f"xdist worker {k} of {n}: at most {block} workers share instances {first}..{first + block - 1}")
    return range(first + k, min(first + block, last), n)


def free_px4_instance(first: int = 20, last: int = 60) -> int:
    """A PX4 instance number (`px4 -i N`) whose lock file is absent and whose ports are free:
    simulator TCP 4560+N, API UDP 14540+N and 14580+N, GCS UDP 14550+N and 18570+N. Never 0.
    Under xdist only first..first+9, split between the workers: two instances 10, 30 or 40 apart
    share a port (instance N's 14550+N is instance N+10's API port 14540+N+10)."""
    for n in _instances(first, last, 10):
        if Path(f"/tmp/px4_lock-{n}").exists():
            continue
        if _ports_free([4560 + n, 14540 + n, 14580 + n, 14550 + n, 18570 + n]):
            return n
    raise RuntimeError(f"no free PX4 instance in {first}..{last - 1}")


def free_ardupilot_instance(first: int = 20, last: int = 40) -> int:
    """An ArduCopter instance number (`arducopter -I N`) whose ports (TCP 5760..5763 + 10 N and
    the JSON physics UDP 9002 + 10 N) are free. Never 0. Under xdist split between the workers."""
    for n in _instances(first, last, last - first):
        if _ports_free([5760 + 10 * n + i for i in range(4)] + [9002 + 10 * n]):
            return n
    raise RuntimeError(f"no free ArduCopter instance in {first}..{last - 1}")
