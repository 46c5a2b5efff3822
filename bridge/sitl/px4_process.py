"""Run the real PX4 SITL binary in a private temporary folder, with arsquad's airframe.

The binary's folder may be read-only (../shared/autopilots/px4), so, as its lay-out.sh does, the
runtime is laid out in a temporary folder: bin/px4 (a link to the binary) with the px4-<command>
links PX4's start-up scripts call, a copy of its etc/ (the ROMFS, < 1 MB) with the vehicle's
airframe added to etc/init.d-posix/airframes, and a scratch working folder where PX4 writes
parameters, dataman and logs. `stop()` sends SIGTERM to PX4's pid, then SIGKILL after a grace
period, removes PX4's lock and socket of its instance, and the folder.

PX4's logger is off (SDLOG_MODE -1) unless `keep_logs` names a folder: its .ulg logs would go
with the temporary folder, and it costs PX4 about a fifth of its time per lockstep step. With
`keep_logs`, PX4 logs as its rcS sets it (from boot until disarm) and `stop()` copies log/ and
px4.log (PX4's console) there.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

from arsquad.sim.vehicle import VehicleParams
from bridge.sitl.px4_airframe import airframe_id, write_airframe

API_PORT = 14540  # PX4's onboard (API) link: it sends to 127.0.0.1:14540 + instance
STOP_GRACE_S = 5.0


def check_binary(binary: str | Path) -> Path:
    """The `px4` binary, its ROMFS `etc/` beside its `bin/` folder; ValueError otherwise."""
    path = Path(binary).expanduser().resolve()
    if not path.is_file() or not os.access(path, os.X_OK):
        raise ValueError(f"PX4 binary {binary} is not an executable file")
    if not (path.parent.parent / "etc" / "init.d-posix" / "rcS").is_file():
        raise ValueError(f"PX4 binary {binary} has no etc/init.d-posix/rcS in {path.parent.parent}")
    return path


def _command_names(bin_dir: Path) -> list[str]:
    """The px4-<command> names: the links beside the binary, else its commands.txt."""
    names = {p.name[4:] for p in bin_dir.glob("px4-*") if p.name != "px4-alias.sh"}
    listing = bin_dir.parent / "commands.txt"
    if listing.is_file():
        names |= {line.strip() for line in listing.read_text().splitlines() if line.strip()}
    return sorted(names)


def _keep_api_port_per_instance(rc_mavlink: Path) -> None:
    """PX4's px4-rc.mavlink sends the API link of every instance above 9 to one shared port,
    14549; in this private copy each instance N keeps its own 14540 + N, as instances 0-9 do."""
    if rc_mavlink.is_file():
        text = rc_mavlink.read_text()
        shared = re.compile(r"^\[ \"\$px4_instance\" -gt 9 \] && udp_offboard_port_remote=14549.*$", re.M)
        rc_mavlink.write_text(shared.sub("# (arsquad: the API link stays on 14540 + instance for every instance)", text))


class Px4Process:
    """PX4 SITL instance `instance` flying `params` with arsquad's physics (simulator TCP 4560 +
    instance, API link UDP 14540 + instance). Nothing happens until `start()`."""

    def __init__(
        self,
        binary: str | Path,
        params: VehicleParams,
        instance: int,
        extra_params: dict[str, float | int] | None = None,
        speed_factor: float | None = None,
        source: str = "",
        keep_logs: str | Path | None = None,
    ) -> None:
        if not 0 <= instance <= 255:
            raise ValueError(f"PX4 instance must be in 0..255, got {instance}")
        self.binary = check_binary(binary)
        self.params = params
        self.instance = instance
        self.extra_params = dict(extra_params or {})
        self.speed_factor = speed_factor
        self.source = source
        self.keep_logs = Path(keep_logs) if keep_logs is not None else None
        if self.keep_logs is None:
            self.extra_params.setdefault("SDLOG_MODE", -1)
        self.root: Path | None = None
        self.proc: subprocess.Popen | None = None
        self.airframe_path: Path | None = None
        self._ours: list[Path] = []

    @property
    def api_port(self) -> int:
        return API_PORT + self.instance

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def log_path(self) -> Path | None:
        return self.root / "work" / "px4.log" if self.root is not None else None

    def lay_out(self) -> Path:
        """Make the private runtime folder; returns it."""
        root = Path(tempfile.mkdtemp(prefix=f"arsquad-px4-{self.instance}-"))
        self.root = root
        bin_dir = root / "bin"
        bin_dir.mkdir()
        (bin_dir / "px4").symlink_to(self.binary)
        shutil.copy(self.binary.parent / "px4-alias.sh", bin_dir / "px4-alias.sh")
        for name in _command_names(self.binary.parent):
            (bin_dir / f"px4-{name}").symlink_to("px4")
        shutil.copytree(self.binary.parent.parent / "etc", root / "etc", symlinks=True)
        airframes = root / "etc" / "init.d-posix" / "airframes"
        for p in (root / "etc").rglob("*"):  # the copy keeps the source's read-only modes
            p.chmod(p.stat().st_mode | 0o200)
        (root / "etc").chmod(0o755)
        self.airframe_path = write_airframe(self.params, airframes, source=self.source)
        _keep_api_port_per_instance(root / "etc" / "init.d-posix" / "px4-rc.mavlink")
        (root / "work").mkdir()
        return root

    def environment(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_")}
        env["PX4_SYS_AUTOSTART"] = str(airframe_id(self.params))
        if self.speed_factor is not None:
            env["PX4_SIM_SPEED_FACTOR"] = f"{self.speed_factor:g}"  # rcS stretches its loss timeouts by it
        for name, value in self.extra_params.items():
            env[f"PX4_PARAM_{name}"] = str(value)
        return env

    def _leftovers(self) -> list[Path]:
        return [Path(f"/tmp/px4_lock-{self.instance}"), Path(f"/tmp/px4-sock-{self.instance}")]

    def start(self) -> None:
        root = self.lay_out() if self.root is None else self.root
        self._ours = [p for p in self._leftovers() if not p.exists()]  # removed at stop: PX4 made them
        log = open(root / "work" / "px4.log", "wb")
        try:
            self.proc = subprocess.Popen(
                [str(root / "bin" / "px4"), "-d", "-i", str(self.instance), str(root / "etc")],
                cwd=root / "work", env=self.environment(), stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            )  # fmt: skip
        finally:
            log.close()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def log_tail(self, lines: int = 20) -> str:
        path = self.log_path
        if path is None or not path.is_file():
            return ""
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])

    def stop(self) -> int | None:
        """SIGTERM, then SIGKILL after STOP_GRACE_S; clean up. Returns PX4's exit code."""
        code = None
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
                try:
                    self.proc.wait(STOP_GRACE_S)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(STOP_GRACE_S)
            code = self.proc.returncode
            for leftover in self._ours:
                leftover.unlink(missing_ok=True)
            self.proc = None
        if self.root is not None:
            if self.keep_logs is not None:
                self.keep_logs.mkdir(parents=True, exist_ok=True)
                if (self.root / "work" / "log").is_dir():
                    shutil.copytree(self.root / "work" / "log", self.keep_logs / "log", dirs_exist_ok=True)
                if self.log_path.is_file():
                    shutil.copy(self.log_path, self.keep_logs / "px4.log")
            shutil.rmtree(self.root, ignore_errors=True)
            self.root = None
        return code

    def __enter__(self) -> Px4Process:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
