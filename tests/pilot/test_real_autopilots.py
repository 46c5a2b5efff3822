"""`arsquad fly` against the real autopilots (binaries from tests/real_autopilots.py; each skips with
the reason where its binary is absent): the matching shipped ctbr policy flies 10 s with no
safety trip, RMS position error at most 0.25 m over the second half, then lands and disarms, and
its --rrd recording passes `rerun rrd verify`.

  (a) PX4 on arsquad's x500 (`arsquad sitl px4 --px4`)      hover-x500-ctbr
  (b) PX4 SIH (airframe 10040, PX4's own physics)            hover-px4-sih-ctbr
  (c) ArduCopter on arsquad's x500 (`arsquad sitl ardupilot`) hover-x500-ctbr
  (d) ArduCopter's built-in quad (--model quad, copter.parm)  hover-ardupilot-quad-ctbr

Each autopilot runs at its case's speed-up (tests/pilot/real_flights.py) in its own temporary
folder, on a free instance number, and is stopped by its pid. The pilot's loop runs on the
autopilot's clock (one step per new telemetry), so it follows the speed-up.
"""

from __future__ import annotations

import subprocess
import sys

from tests.pilot.real_flights import CASES, ROOT, fly_case, running
from tests.real_autopilots import arducopter_binary, free_ardupilot_instance

RMS_LIMIT_M = 0.25


def check_flight(summary: dict, rrd, rms_limit_m: float = RMS_LIMIT_M) -> None:
    log = summary["log"][-3000:]
    print(f"{summary['autopilot']}: RMS {summary['rms_position_error_m']:.3f} m, max {summary['max_position_error_m']:.3f} m, "
          f"thrust scale {summary['thrust_scale']:.4f}, {summary['steps']} steps in {summary['duration_s']:.2f} s, "
          f"end {summary['end_reason']}")  # fmt: skip
    assert summary["end_reason"] == "duration", log
    # 10 s at 50 Hz in the autopilot's time: the pilot kept up (a missed sample makes a step longer)
    assert summary["steps"] >= 490 and 9.5 <= summary["duration_s"] <= 11.5, log
    assert summary["rms_position_error_m"] <= rms_limit_m, log
    assert summary["landed"] and summary["disarmed"], log
    rerun = ROOT / ".venv" / "bin" / "rerun"
    verify = subprocess.run([str(rerun) if rerun.exists() else "rerun", "rrd", "verify", str(rrd)],
                            capture_output=True, text=True, timeout=60)  # fmt: skip
    assert verify.returncode == 0, verify.stderr[-1000:]


def test_x500_ctbr_flies_px4_on_arsquads_x500(tmp_path):
    summary = fly_case(CASES["px4-x500"], tmp_path)
    assert summary["autopilot"] == "PX4"
    check_flight(summary, tmp_path / "flight.rrd")


def test_px4_sih_ctbr_flies_px4_sih(tmp_path):
    summary = fly_case(CASES["px4-sih"], tmp_path)
    assert summary["autopilot"] == "PX4"
    check_flight(summary, tmp_path / "flight.rrd")


def test_x500_ctbr_flies_arducopter_on_arsquads_x500(tmp_path):
    summary = fly_case(CASES["ardupilot-x500"], tmp_path)
    assert summary["autopilot"] == "ArduCopter"
    assert "GUID_OPTIONS restored" in summary["log"]
    check_flight(summary, tmp_path / "flight.rrd")


def test_ardupilot_quad_ctbr_flies_arducopters_quad(tmp_path):
    summary = fly_case(CASES["ardupilot-quad"], tmp_path)
    assert summary["autopilot"] == "ArduCopter"
    assert "GUID_OPTIONS 0 -> 8" in summary["log"] and "GUID_OPTIONS restored to 0" in summary["log"]
    check_flight(summary, tmp_path / "flight.rrd")


def test_motors_policy_is_refused_by_arducopter(tmp_path):
    binary = arducopter_binary()
    n = free_ardupilot_instance()
    cmd = [str(binary), "--model", "quad", "--speedup", "3", "--defaults", str(binary.parent / "copter.parm"),
           "-I", str(n), "-w"]  # fmt: skip
    with running(cmd, tmp_path):
        p = subprocess.run([sys.executable, "-m", "arsquad.cli", "fly", "hover-x500-motors", "--connect",
                            f"tcp:127.0.0.1:{5760 + 10 * n}"], cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2
    assert "'motors' cannot be flown on ArduCopter" in p.stderr and "no per-motor setpoints" in p.stderr
    assert "Arming motors" not in p.stderr  # refused before arming
