"""Real PX4 SITL on arsquad's x500 through `arsquad sitl px4 --px4` (lockstep, --speed 0): the EKF
initialises (pre-arm checks pass), PX4 arms, takes off (AUTO.TAKEOFF), holds (AUTO.LOITER) within
0.5 m for 10 s of simulated time, lands and disarms; the verb prints its lines and stops PX4."""

import math
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from bridge.sitl.px4_client import EKF_SOLUTION, Px4Api, fly_takeoff_hold_land
from tests.real_autopilots import free_px4_instance, px4_binary

TAKEOFF_ALT_M = 5.0
SUMMARY = re.compile(
    r"(?P<steps>\d+) steps, (?P<sim>[\d.]+) s simulated in (?P<wall>[\d.]+) s wall .* (?P<timeouts>\d+) lockstep timeouts, .*"
    r"final position ENU \((?P<x>[-\d.]+), (?P<y>[-\d.]+), (?P<z>[-\d.]+)\) m"
)


def _start(binary, instance: int, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "arsquad.cli", "sitl", "px4", "--vehicle", "x500", "--px4", str(binary),
           "--instance", str(instance), "--speed", "0", *extra]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate(timeout=10)
    return out


def test_px4_flies_takeoff_hold_land_on_arsquads_x500():
    binary = px4_binary()
    instance = free_px4_instance()
    t0 = time.monotonic()
    proc = _start(binary, instance, "--param", f"MIS_TAKEOFF_ALT={TAKEOFF_ALT_M}")
    api = Px4Api(14540 + instance)
    try:
        api.open(timeout_s=60)
        report = fly_takeoff_hold_land(api, t0, hold_s=10.0, climb_to_m=0.9 * TAKEOFF_ALT_M, timeout_s=90)
        landed_ned = api.position_ned_m()
    finally:
        api.close()
        out = _stop(proc)
    assert proc.returncode == 0, out
    lines = out.splitlines()
    assert any(line.startswith("arsquad sitl px4: PX4 connected") for line in lines), out
    # PX4 stopped and its instance released
    pid = int(re.search(r"started PX4 \(pid (\d+),", out)[1])
    assert not os.path.exists(f"/proc/{pid}") and not os.path.exists(f"/tmp/px4_lock-{instance}")
    assert report.ekf_flags & EKF_SOLUTION == EKF_SOLUTION, f"EKF flags {report.ekf_flags:#x}"
    assert report.hold_sim_s >= 10.0
    assert -report.hold_start_ned_m[2] == pytest.approx(TAKEOFF_ALT_M, abs=0.5)
    assert report.hold_max_deviation_m < 0.5, report
    assert not math.isnan(report.disarmed_wall_s)
    summary = SUMMARY.search(out)
    assert summary, out
    assert int(summary["timeouts"]) <= 2, out
    assert float(summary["sim"]) >= report.sim_time_s - 1.0
    # PX4's estimate and arsquad's truth agree where it landed (frames and geodesy line up)
    east, north, up = (float(summary[k]) for k in ("x", "y", "z"))
    assert up == 0.0
    assert math.hypot(north - landed_ned[0], east - landed_ned[1]) < 0.3, (out, landed_ned)
    print(f"\nPX4 on x500: armable {report.armable_wall_s:.1f} s wall, hold max deviation {report.hold_max_deviation_m:.3f} m, "
          f"disarmed {report.disarmed_wall_s:.1f} s wall; {summary.group(0)}")  # fmt: skip


def test_the_verb_reports_when_px4_cannot_start(tmp_path):
    fake = tmp_path / "bin" / "px4"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\nexit 3\n")
    fake.chmod(0o755)
    (tmp_path / "etc" / "init.d-posix").mkdir(parents=True)
    (tmp_path / "etc" / "init.d-posix" / "rcS").write_text("")
    (tmp_path / "etc" / "init.d-posix" / "airframes").mkdir()
    (fake.parent / "px4-alias.sh").write_text("")
    proc = _start(fake, free_px4_instance(), "--connect-timeout", "10")
    try:
        out = proc.communicate(timeout=30)[0]
    finally:
        _stop(proc)
    assert proc.returncode == 1 and "PX4 did not connect" in out, out


def test_bad_arguments_are_one_line_errors():
    for args, message in ((["--vehicle", "nope"], "nope"), (["--param", "X=1"], "need --px4"),
                          (["--px4", "/nonexistent/px4"], "not an executable file")):  # fmt: skip
        out = subprocess.run([sys.executable, "-m", "arsquad.cli", "sitl", "px4", *args], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and message in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr

