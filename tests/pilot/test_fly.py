"""The pilot against `arsquad sim` over real UDP sockets: lockstep equals pure sim, real time
succeeds, safety trips hand back, a lost link is detected. Every wait is bounded."""

import json
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from arsquad.ars.policy import act, load
from arsquad.sim.dynamics import make_state
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks import episode, rollout
from arsquad.tasks.config import load_task
from bridge.pilot.link import PilotError
from bridge.pilot.pilot import Pilot, PilotConfig
from bridge.pilot.safety import SafetyLimits
from tests.pilot.sim_helpers import ROOT, free_udp_port, sim_process

POLICIES = ROOT / "policies"


def quiet(*_):
    pass


LOSSY = ("--link-loss", "0.05", "--link-delay-ms", "5", "--link-jitter-ms", "2")


@pytest.mark.parametrize("link", [(), (*LOSSY, "--link-seed", "3"), (*LOSSY, "--link-seed", "11")],
                         ids=["lossless", "loss-5%-seed-3", "loss-5%-seed-11"])  # fmt: skip
def test_lockstep_flight_reproduces_the_pure_sim_rollout(link):
    """10 s under the x500 motors policy to a target 0.6 m off the start: every step within 1 cm,
    also through 5 % loss each way (5 +- 2 ms): lost setpoints and lost steps are sent again, and
    the vehicle steps once per setpoint however often it comes (issue 12, item 2)."""
    policy = load(POLICIES / "hover-x500-motors.yaml")
    params = load_vehicle("x500")
    task = load_task("hover", target_position_enu_m=(0.4, -0.3, 10.3), runtime_s=10.0)
    port = free_udp_port()
    t0 = time.monotonic()
    with sim_process(port, "--lockstep", *link) as proc:
        config = PilotConfig(connect=f"udpin:127.0.0.1:{port}", duration_s=10.0, land_after=False)
        result = Pilot(policy, params, task, config, log=quiet).fly()
    assert time.monotonic() - t0 < 120  # bounded: every wait in the pilot is
    sim_output = proc.stdout.read()
    assert result.reason == "duration" and result.lockstep and result.autopilot == "arsquad sim"
    assert result.autopilot_confirmed
    if link:  # the loss really happened, and was repaired by repeats the vehicle did not step on
        counts = re.search(r"sent (\d+) dropped, \d+ delayed; received (\d+) dropped", sim_output)
        assert counts and int(counts[1]) > 0 and int(counts[2]) > 0, sim_output[-500:]
        repeats = re.search(r"lockstep: (\d+) repeated setpoints not stepped again", sim_output)
        assert result.setpoint_resends > 0 and repeats and int(repeats[1]) > 0, sim_output[-500:]
    else:
        assert result.setpoint_resends == 0
    flown = result.trace
    assert len(flown) == 501
    np.testing.assert_allclose(np.diff(flown.time_s), 0.02, atol=1.5e-3)  # one control period a step
    # the pure-sim rollout of the same policy from the same initial state (as the telemetry gave it)
    spec = episode.EpisodeSpec(params, task, "motors")
    s0 = make_state(1, flown.position_enu_m[0], flown.velocity_enu_m_s[0], flown.quaternion_wxyz[0],
                    flown.body_rates_flu_rad_s[0], flown.rotor_speeds_rad_s[0])  # fmt: skip
    eps, obs = episode.start(spec, s0)
    ref = rollout.rollout(spec, lambda o, idx: act(policy, o), eps, obs, record=(0,)).traces[0]
    assert len(ref) == len(flown)
    err = np.linalg.norm(ref.position_enu_m - flown.position_enu_m, axis=1)
    assert err.max() < 0.01, f"max deviation {err.max():.4f} m at step {err.argmax()}"
    moved = np.linalg.norm(flown.position_enu_m[-1] - flown.position_enu_m[0])
    assert moved > 0.4  # it really flew to the offset target
    np.testing.assert_allclose(flown.reward[1:], ref.reward[1:], atol=0.05)  # the shared task reward
    assert result.success


def test_real_time_flight_meets_the_task_criterion_and_lands(tmp_path):
    """The ctbr policy (the level PX4 takes) at real speed, then hold, land and disarm."""
    port = free_udp_port()
    rrd = tmp_path / "flight.rrd"
    with sim_process(port):
        p = subprocess.run(
            [sys.executable, "-m", "arsquad.cli", "fly", str(POLICIES / "hover-x500-ctbr.yaml"),
             "--connect", f"udpin://127.0.0.1:{port}", "--duration", "5", "--json", "--rrd", str(rrd)],
            capture_output=True, text=True, timeout=150, cwd=ROOT,
        )  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads(p.stdout)
    assert s["autopilot"] == "arsquad sim" and s["lockstep"] is False
    assert s["success"] and s["end_reason"] == "duration"
    assert s["landed"] and s["disarmed"]
    assert 4.8 < s["duration_s"] < 5.2 and s["rms_position_error_m"] <= 0.10
    for key in ("duration_s", "rms_position_error_m", "max_position_error_m", "success", "landed", "disarmed", "end_reason"):
        assert key in s
    verify = subprocess.run([str(ROOT / ".venv/bin/rerun") if (ROOT / ".venv/bin/rerun").exists() else "rerun",
                             "rrd", "verify", str(rrd)], capture_output=True, timeout=60)  # fmt: skip
    assert verify.returncode == 0
    assert "OFFBOARD" in p.stderr and "armed" in p.stderr  # mode and arming events, logged


def test_geofence_trip_hands_back_to_hold():
    policy = load(POLICIES / "hover-x500-motors.yaml")
    params = load_vehicle("x500")
    # the target lies outside the fence: the policy flies towards it until the fence trips (the
    # tilt limit is out of the way: a 3 m step is far outside the hover training's starts)
    task = load_task("hover", target_position_enu_m=(3.0, 0.0, 10.0), runtime_s=10.0)
    limits = SafetyLimits(geofence_min_enu_m=(-1.0, -1.0, 0.5), geofence_max_enu_m=(1.0, 1.0, 50.0), max_tilt_deg=89.0,
                          tilt_lookahead_s=0.0)  # fmt: skip
    port = free_udp_port()
    with sim_process(port, "--lockstep"):
        config = PilotConfig(connect=f"udpin:127.0.0.1:{port}", duration_s=10.0, limits=limits, land_after=False)
        pilot = Pilot(policy, params, task, config, log=quiet)
        result = pilot.fly()
    assert result.reason.startswith("geofence")
    assert 1.0 < result.trace.position_enu_m[-1, 0] < 1.3
    assert not result.success
    assert any("safety: geofence" in text for _, text, _ in result.events)
    assert any(text.startswith("mode AUTO.LOITER") for _, text, _ in result.events)


def test_motors_policy_is_refused_where_only_ctbr_flies(monkeypatch):
    """On an autopilot that is not arsquad's (here: its AUTOPILOT_VERSION hidden), a motors
    policy is refused before arming with a clear reason."""
    import bridge.pilot.identify as identify

    monkeypatch.setattr(identify, "is_arsquad_autopilot", lambda version: False)
    policy = load(POLICIES / "hover-x500-motors.yaml")
    port = free_udp_port()
    with sim_process(port):
        config = PilotConfig(connect=f"udpin:127.0.0.1:{port}", duration_s=1.0)
        with pytest.raises(PilotError, match="'motors' cannot be flown"):
            Pilot(policy, load_vehicle("x500"), load_task("hover"), config, log=quiet).fly()


def test_no_autopilot_is_a_bounded_clear_error():
    port = free_udp_port()
    config = PilotConfig(connect=f"udpin:127.0.0.1:{port}", heartbeat_wait_s=1.0)
    t0 = time.monotonic()
    with pytest.raises(PilotError, match="no autopilot heartbeat"):
        Pilot(load(POLICIES / "hover-x500-ctbr.yaml"), load_vehicle("x500"), load_task("hover"), config, log=quiet).fly()
    assert time.monotonic() - t0 < 5


@pytest.mark.parametrize("link", [(), ("--link-loss", "0.1", "--link-delay-ms", "20", "--link-jitter-ms", "10", "--link-seed", "4")],
                         ids=["clean", "lossy"])  # fmt: skip
def test_link_loss_mid_flight_is_detected_within_3_s(link):
    """The vehicle killed mid-flight: the pilot stops within 3 s, also through a lossy link."""
    policy = load(POLICIES / "hover-x500-ctbr.yaml")
    params = load_vehicle("x500")
    port = free_udp_port()
    with sim_process(port, *link) as proc:
        config = PilotConfig(connect=f"udpin:127.0.0.1:{port}", duration_s=30.0, land_after=False, heartbeat_wait_s=30.0)
        killed_at = []

        def kill_once_flying(*_):  # 0.5 s into the policy's control, whatever the set-up took
            if not killed_at and len(pilot.link.events) and pilot.mode is not None:
                killed_at.append(None)
                threading.Timer(0.5, lambda: (killed_at.__setitem__(0, time.monotonic()), proc.kill())).start()

        pilot = Pilot(policy, params, load_task("hover", runtime_s=30.0), config, log=quiet, on_step=kill_once_flying)
        pilot.open()
        try:
            pilot.connect_and_check()
            pilot.arm_and_take_off()
            reason, _ = pilot.fly_policy()
            stopped_at = time.monotonic()
        finally:
            pilot.close()
    assert "stale telemetry" in reason or "heartbeat lost" in reason
    assert killed_at[0] is not None and stopped_at - killed_at[0] < 3.0
