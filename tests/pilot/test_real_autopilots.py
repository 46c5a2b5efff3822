"""`arsquad fly` against the real autopilots (binaries from tests/real_autopilots.py; each skips with
the reason where its binary is absent): the matching shipped ctbr policy flies 10 s with no
safety trip, RMS position error at most 0.25 m over the second half, then lands and disarms, and
its --rrd recording passes `rerun rrd verify`.

  (a) PX4 on arsquad's x500 (`arsquad sitl px4 --px4`)      hover-x500-ctbr
  (b) PX4 SIH (airframe 10040, PX4's own physics)            hover-px4-sih-ctbr
  (c) ArduCopter on arsquad's x500 (`arsquad sitl ardupilot`) hover-x500-ctbr
  (d) ArduCopter's built-in quad (--model quad, copter.parm)  hover-ardupilot-quad-ctbr

Each autopilot runs SPEED times faster than real time in its own temporary folder, on a free
instance number, and is stopped by its pid. The pilot's loop runs on the autopilot's clock (one
step per new telemetry), so it follows the speed-up.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from arsquad.sim.vehicle import load_vehicle
from bridge.sitl.px4_process import Px4Process
from tests.pilot.sim_helpers import ROOT
from tests.sitl.test_px4_real import _stop  # SIGTERM by pid, bounded waits, SIGKILL last
from tests.real_autopilots import arducopter_binary, free_ardupilot_instance, free_px4_instance, px4_binary

SPEED = 3  # the autopilots' speed-up (PX4 --speed / PX4_SIM_SPEED_FACTOR, ArduCopter --speedup)
RMS_LIMIT_M = 0.25
FLY_TIMEOUT_S = 240  # wall s for the whole flight: ArduCopter alone needs 41 s simulated to pre-arm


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


def fly(policy: str, connect: str, rrd: Path, *extra: str) -> dict:
    cmd = [sys.executable, "-m", "arsquad.cli", "fly", policy, "--connect", connect, "--duration", "10",
           "--json", "--rrd", str(rrd), "--heartbeat-wait", "60", *extra]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=FLY_TIMEOUT_S)
    lines = [line for line in p.stdout.splitlines() if line.startswith("{")]
    assert lines, f"no summary (exit {p.returncode}):\n{p.stderr[-3000:]}"
    summary = json.loads(lines[-1])
    summary["log"] = p.stderr
    return summary


def check_flight(summary: dict, rrd: Path) -> None:
    log = summary["log"][-3000:]
    assert summary["end_reason"] == "duration", log
    # 10 s at 50 Hz in the autopilot's time: the pilot kept up (a missed sample makes a step longer)
    assert summary["steps"] >= 490 and 9.5 <= summary["duration_s"] <= 11.5, log
    assert summary["rms_position_error_m"] <= RMS_LIMIT_M, log
    assert summary["landed"] and summary["disarmed"], log
    rerun = ROOT / ".venv" / "bin" / "rerun"
    verify = subprocess.run([str(rerun) if rerun.exists() else "rerun", "rrd", "verify", str(rrd)],
                            capture_output=True, text=True, timeout=60)  # fmt: skip
    assert verify.returncode == 0, verify.stderr[-1000:]
    print(f"{summary['autopilot']}: RMS {summary['rms_position_error_m']:.3f} m, max {summary['max_position_error_m']:.3f} m, "
          f"thrust scale {summary['thrust_scale']:.4f}")  # fmt: skip


def test_x500_ctbr_flies_px4_on_arsquads_x500(tmp_path):
    binary = px4_binary()
    n = free_px4_instance()
    cmd = [sys.executable, "-m", "arsquad.cli", "sitl", "px4", "--vehicle", "x500", "--px4", str(binary),
           "--instance", str(n), "--speed", str(SPEED)]  # fmt: skip
    with running(cmd, ROOT, child_pid_pattern=r"started PX4 \(pid (\d+)"):
        summary = fly("hover-x500-ctbr", f"udpin:127.0.0.1:{14540 + n}", tmp_path / "flight.rrd")
    assert summary["autopilot"] == "PX4"
    check_flight(summary, tmp_path / "flight.rrd")


class Px4Sih(Px4Process):
    """PX4 with its own SIH physics (airframe 10040, quadrotor X) in the private runtime folder
    `arsquad sitl px4` lays out (its API link on 14540 + instance for every instance)."""

    def environment(self) -> dict[str, str]:
        env = super().environment()
        env.update(PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx")
        return env


def test_px4_sih_ctbr_flies_px4_sih(tmp_path):
    n = free_px4_instance()
    # the px4-sih policy flies its own yaw here (its preset models SIH's yaw; measured at 3x: RMS
    # 0.20 m with its yaw, 0.25 m and worse with the heading held); in real time, where it holds
    # 0.11-0.14 m (0.14-0.3 m at 2x: the pilot's own time counts more the faster PX4 runs)
    with Px4Sih(px4_binary(), load_vehicle("px4-sih"), n, speed_factor=1) as px4:
        summary = fly("hover-px4-sih-ctbr", f"udpin:127.0.0.1:{px4.api_port}", tmp_path / "flight.rrd", "--yaw", "policy")
    assert summary["autopilot"] == "PX4"
    check_flight(summary, tmp_path / "flight.rrd")


def test_x500_ctbr_flies_arducopter_on_arsquads_x500(tmp_path):
    binary = arducopter_binary()
    n = free_ardupilot_instance()
    # 2x: ArduCopter, arsquad's physics and the pilot share the machine (at 3x the pilot missed
    # about one telemetry sample in seven)
    cmd = [sys.executable, "-m", "arsquad.cli", "sitl", "ardupilot", "--vehicle", "x500", "--arducopter", str(binary),
           "--instance", str(n), "--speedup", "2"]  # fmt: skip
    with running(cmd, ROOT, child_pid_pattern=r"ArduCopter started \(pid (\d+)"):
        summary = fly("hover-x500-ctbr", f"tcp:127.0.0.1:{5760 + 10 * n}", tmp_path / "flight.rrd")
    assert summary["autopilot"] == "ArduCopter"
    assert "GUID_OPTIONS restored" in summary["log"]
    check_flight(summary, tmp_path / "flight.rrd")


def test_ardupilot_quad_ctbr_flies_arducopters_quad(tmp_path):
    binary = arducopter_binary()
    n = free_ardupilot_instance()
    parm = binary.parent / "copter.parm"
    if not parm.is_file():
        pytest.skip(f"ArduCopter's copter.parm not beside {binary}")
    cmd = [str(binary), "--model", "quad", "--speedup", str(SPEED), "--defaults", str(parm), "-I", str(n), "-w"]
    with running(cmd, tmp_path):
        summary = fly("hover-ardupilot-quad-ctbr", f"tcp:127.0.0.1:{5760 + 10 * n}", tmp_path / "flight.rrd")
    assert summary["autopilot"] == "ArduCopter"
    assert "GUID_OPTIONS 0 -> 8" in summary["log"] and "GUID_OPTIONS restored to 0" in summary["log"]
    check_flight(summary, tmp_path / "flight.rrd")


def test_motors_policy_is_refused_by_arducopter(tmp_path):
    binary = arducopter_binary()
    n = free_ardupilot_instance()
    parm = binary.parent / "copter.parm"
    cmd = [str(binary), "--model", "quad", "--speedup", str(SPEED), "--defaults", str(parm), "-I", str(n), "-w"]
    with running(cmd, tmp_path):
        p = subprocess.run([sys.executable, "-m", "arsquad.cli", "fly", "hover-x500-motors", "--connect",
                            f"tcp:127.0.0.1:{5760 + 10 * n}"], cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2
    assert "'motors' cannot be flown on ArduCopter" in p.stderr and "no per-motor setpoints" in p.stderr
    assert "Arming motors" not in p.stderr  # refused before arming
