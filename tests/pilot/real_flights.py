"""The four real-autopilot flights of the shipped ctbr policies, for tests/pilot/test_real_autopilots.py
and tools/bench_sitl.py (`bench_policies`): each case starts its autopilot (a free instance, its own
temporary folder, stopped by its pid) and `arsquad fly` flies the matching policy 10 s through it.

  px4-x500       PX4 on arsquad's x500 (`arsquad sitl px4 --px4`)      hover-x500-ctbr
  px4-sih        PX4 SIH (airframe 10040, PX4's own physics)            hover-px4-sih-ctbr
  ardupilot-x500 ArduCopter on arsquad's x500 (`arsquad sitl ardupilot`) hover-x500-ctbr
  ardupilot-quad ArduCopter's built-in quad (--model quad, copter.parm)  hover-ardupilot-quad-ctbr

The binaries come from tests/real_autopilots.py (which skips where one is absent).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from arsquad.sim.vehicle import load_vehicle
from bridge.sitl.px4_process import Px4Process
from tests.pilot.sim_helpers import ROOT
from tests.real_autopilots import arducopter_binary, free_ardupilot_instance, free_px4_instance, px4_binary
from tests.sitl.test_px4_real import _stop  # SIGTERM by pid, bounded waits, SIGKILL last

FLY_TIMEOUT_S = 240  # wall s for a whole flight: ArduCopter alone needs 41 s simulated to pre-arm


@contextlib.contextmanager
def running(cmd: list[str], cwd: Path, env: dict | None = None, child_pid_pattern: str | None = None):
    """A process started in cwd, stopped (by its pid) on exit; any child it names on its output
    by child_pid_pattern (an autopilot it started) is stopped by its pid too if still there."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield proc
    finally:
        out = _stop(proc)
        if child_pid_pattern:
            for pid in {int(m) for m in re.findall(child_pid_pattern, out)}:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


class Px4Sih(Px4Process):
    """PX4 with its own SIH physics (airframe 10040, quadrotor X) in the private runtime folder
    `arsquad sitl px4` lays out (its API link on 14540 + instance for every instance)."""

    def environment(self) -> dict[str, str]:
        env = super().environment()
        env.update(PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx")
        return env


@contextlib.contextmanager
def px4_x500(folder: Path, speed: float):
    n = free_px4_instance()
    cmd = [sys.executable, "-m", "arsquad.cli", "sitl", "px4", "--vehicle", "x500", "--px4", str(px4_binary()),
           "--instance", str(n), "--speed", f"{speed:g}"]  # fmt: skip
    with running(cmd, ROOT, child_pid_pattern=r"started PX4 \(pid (\d+)"):
        yield f"udpin:127.0.0.1:{14540 + n}"


@contextlib.contextmanager
def px4_sih(folder: Path, speed: float):
    with Px4Sih(px4_binary(), load_vehicle("px4-sih"), free_px4_instance(), speed_factor=speed) as px4:
        yield f"udpin:127.0.0.1:{px4.api_port}"


@contextlib.contextmanager
def ardupilot_x500(folder: Path, speed: float):
    n = free_ardupilot_instance()
    cmd = [sys.executable, "-m", "arsquad.cli", "sitl", "ardupilot", "--vehicle", "x500", "--arducopter",
           str(arducopter_binary()), "--instance", str(n), "--speedup", f"{speed:g}"]  # fmt: skip
    with running(cmd, ROOT, child_pid_pattern=r"ArduCopter started \(pid (\d+)"):
        yield f"tcp:127.0.0.1:{5760 + 10 * n}"


@contextlib.contextmanager
def ardupilot_quad(folder: Path, speed: float):
    binary = arducopter_binary()
    n = free_ardupilot_instance()
    cmd = [str(binary), "--model", "quad", "--speedup", f"{speed:g}", "--defaults", str(binary.parent / "copter.parm"),
           "-I", str(n), "-w"]  # fmt: skip
    with running(cmd, folder):
        yield f"tcp:127.0.0.1:{5760 + 10 * n}"


@dataclass(frozen=True)
class Case:
    name: str
    policy: str
    start: object  # start(folder, speed) -> context manager yielding the pilot's connection URL
    speed: float  # the autopilot's speed-up the pilot keeps up with on this 2-core machine
    fly_args: tuple = field(default=())


CASES = {
    "px4-x500": Case("px4-x500", "hover-x500-ctbr", px4_x500, 3.0),
    # the px4-sih policy flies its own yaw (its preset models SIH's yaw; measured at 3x: RMS 0.20 m
    # with its yaw, 0.25 m and worse with the heading held), in real time, on the velocity of PX4's
    # own positions: on SIH, EKF2's velocity is biased by up to 0.5 m/s (bridge/pilot/README.md,
    # "PX4 SIH"; 0.18-0.46 m RMS on it, 0.07-0.24 m on the slope)
    "px4-sih": Case("px4-sih", "hover-px4-sih-ctbr", px4_sih, 1.0, ("--yaw", "policy", "--velocity", "position")),
    # 2x: ArduCopter, arsquad's physics and the pilot share two cores (at 3x the pilot missed about
    # one telemetry sample in seven)
    "ardupilot-x500": Case("ardupilot-x500", "hover-x500-ctbr", ardupilot_x500, 2.0),
    "ardupilot-quad": Case("ardupilot-quad", "hover-ardupilot-quad-ctbr", ardupilot_quad, 3.0),
}


def fly(policy: str, connect: str, rrd: Path, *extra: str) -> dict:
    """`arsquad fly` for 10 s; its JSON summary, with its log under "log"."""
    cmd = [sys.executable, "-m", "arsquad.cli", "fly", policy, "--connect", connect, "--duration", "10",
           "--json", "--rrd", str(rrd), "--heartbeat-wait", "60", *extra]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=FLY_TIMEOUT_S)
    lines = [line for line in p.stdout.splitlines() if line.startswith("{")]
    if not lines:
        raise RuntimeError(f"no summary (exit {p.returncode}):\n{p.stderr[-3000:]}")
    summary = json.loads(lines[-1])
    summary["log"] = p.stderr
    return summary


def fly_case(case: Case, folder: Path, speed: float | None = None) -> dict:
    """One case's flight, its recording in folder/flight.rrd."""
    with case.start(folder, case.speed if speed is None else speed) as connect:
        return fly(case.policy, connect, folder / "flight.rrd", *case.fly_args)
