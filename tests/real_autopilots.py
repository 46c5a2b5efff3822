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


def free_px4_instance(first: int = 20, last: int = 60) -> int:
    """A PX4 instance number (`px4 -i N`) whose lock file is absent and whose ports are free:
    simulator TCP 4560+N, API UDP 14540+N and 14580+N, GCS UDP 14550+N and 18570+N. Never 0."""
    for n in range(first, last):
        if Path(f"/tmp/px4_lock-{n}").exists():
            continue
        if _ports_free([4560 + n, 14540 + n, 14580 + n, 14550 + n, 18570 + n]):
            return n
    raise RuntimeError(f"no free PX4 instance in {first}..{last - 1}")


def free_ardupilot_instance(first: int = 20, last: int = 40) -> int:
    """An ArduCopter instance number (`arducopter -I N`) whose ports (TCP 5760..5763 + 10 N and
    the JSON physics UDP 9002 + 10 N) are free. Never 0."""
    for n in range(first, last):
        if _ports_free([5760 + 10 * n + i for i in range(4)] + [9002 + 10 * n]):
            return n
    raise RuntimeError(f"no free ArduCopter instance in {first}..{last - 1}")
