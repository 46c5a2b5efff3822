"""Links (URLs, udpin/udpout/tcp/tcpin), the `sim` command line, `--count N`, lockstep over the
wire, and the layering rule (the bridge never loads the envs or the trainer)."""

from __future__ import annotations

import argparse
import json
import subprocess
import time

import numpy as np
import pytest
from conftest import PYTHON, ROOT, GroundStation, free_ports, make_vehicle, subprocess_vehicle
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics
from arsquad.sim.vehicle import load_vehicle
from bridge.autopilot import cli as sim_cli
from bridge.autopilot.server import Server, VehicleRunner
from bridge.links import Endpoint


def _serve(endpoint: Endpoint):
    veh = make_vehicle()
    server = Server([VehicleRunner(veh, [endpoint])])
    server.open()
    return veh, server, server.run_in_thread()


@pytest.mark.parametrize("kind", ["tcpin", "tcp", "udpin"])
def test_other_transports(kind):
    port = free_ports(1)
    client_url = {"tcpin": f"tcp:127.0.0.1:{port}", "tcp": f"tcpin:127.0.0.1:{port}", "udpin": f"udpout:127.0.0.1:{port}"}[kind]
    conn = mavutil.mavlink_connection(client_url, source_system=255, source_component=190) if kind == "tcp" else None
    veh, server, thread = _serve(Endpoint(kind, "127.0.0.1", port))
    try:
        if conn is None:
            conn = mavutil.mavlink_connection(client_url, source_system=255, source_component=190)
        if kind == "udpin":
            conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # a udpin vehicle answers whoever talks to it
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert hb is not None and hb.get_srcSystem() == 1 and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED and veh.armed
    finally:
        server.stop()
        thread.join(10)
        server.close()
        if conn is not None:
            conn.close()


def test_sim_verb_registers_on_a_parent_parser():
    parser = argparse.ArgumentParser(prog="arsquad")
    sub = parser.add_subparsers(dest="verb")
    sim_cli.add_parser(sub)
    args = parser.parse_args(["sim", "--count", "2", "--mavlink", "udpout::30000", "--mavlink", "tcpin::31000", "--lockstep"])
    assert args.func is sim_cli.cmd_sim and args.count == 2 and args.lockstep and args.mavlink == ["udpout::30000", "tcpin::31000"]
    assert (args.sysid, args.speed, args.vehicle, args.control_period) == (1, 1.0, "x500", 0.02)
    assert (args.home_lat, args.home_lon, args.home_alt) == (47.397742, 8.545594, 488.0)
    runners = sim_cli.build_vehicles(args)
    assert [r.vehicle.sysid for r in runners] == [1, 2]
    assert [[l.endpoint.url for l in r.links] for r in runners] == [
        ["udpout:127.0.0.1:30000", "tcpin:127.0.0.1:31000"], ["udpout:127.0.0.1:30001", "tcpin:127.0.0.1:31001"]]
    assert all(r.vehicle.params["SIM_LOCKSTEP"] == 1 for r in runners)


@pytest.mark.parametrize(
    "argv,message",
    [(["--mavlink", "serial:/dev/ttyS0"], "bad MAVLink URL"), (["--vehicle", "nosuch"], "nosuch"),
     (["--param", "NO_SUCH=1"], "unknown parameter"), (["--param", "COM_OBL_RC_ACT=9"], "outside"),
     (["--control-period", "0.015"], "multiple"), (["--count", "0"], "--count"), (["--mode", "SPORT"], "unknown flight mode"),
     (["--sysid", "255", "--count", "2"], "sysids"),
     # the world (tests/autopilot/test_world.py)
     (["--wind-m-s", "-1"], "--wind-m-s"), (["--wind-m-s", "31"], "--wind-m-s"), (["--wind-dir-deg", "nan"], "direction"),
     (["--mass-scale", "0.2"], "--mass-scale"), (["--mass-scale", "inf"], "--mass-scale"), (["--mass-scale", "1.9"], "thrust")],
)  # fmt: skip
def test_sim_cli_usage_errors_exit_2(argv, message):
    p = subprocess.run([PYTHON, "-m", "bridge.autopilot.cli", *argv], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and message in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_sim_cli_runs_for_a_duration_and_reports():
    port = free_ports(1)
    t0 = time.monotonic()
    p = subprocess.run([PYTHON, "-m", "bridge.autopilot.cli", "--mavlink", f"udpout:127.0.0.1:{port}", "--duration", "1.5"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 0 and time.monotonic() - t0 < 30
    assert f"sysid 1 x500 on udpout:127.0.0.1:{port}" in p.stdout and "no bad input" in p.stdout


def test_count_runs_n_vehicles_with_sysids_and_ports():
    base = free_ports(3)
    with subprocess_vehicle("--count", "3", "--mavlink", f"udpout:127.0.0.1:{base}", count=3) as p:
        assert len(p.ready_lines) == 3
        stations = [GroundStation(base + i) for i in range(3)]
        try:
            for i, gcs in enumerate(stations):
                hb = gcs.wait("HEARTBEAT", 5.0)
                assert hb.get_srcSystem() == i + 1
            assert stations[1].command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=2) == mavlink.MAV_RESULT_ACCEPTED
            for i, gcs in enumerate(stations):
                gcs.drain()
                hb = gcs.wait("HEARTBEAT", 3.0)
                assert hb.get_srcSystem() == i + 1 and bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) == (i == 1)
        finally:
            for gcs in stations:
                gcs.close()


def test_lockstep_over_the_wire_follows_setpoints_only():
    """`--lockstep --start-task hover`: each SET_ATTITUDE_TARGET advances exactly one control
    period; nothing is sent while the pilot is silent; the result is the pure-sim rollout's."""
    port = free_ports(1)
    x500 = load_vehicle("x500")
    thrust = 0.5 + 0.0625  # float32-exact
    with subprocess_vehicle("--mavlink", f"udpout:127.0.0.1:{port}", "--lockstep", "--control-period", "0.01", "--start-task", "hover"):
        gcs = GroundStation(port)
        try:
            gcs.wait("HEARTBEAT", 10.0)
            assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 10000) == mavlink.MAV_RESULT_ACCEPTED  # every step
            sp = lambda t: gcs.mav.set_attitude_target_send(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, t)  # noqa: E731
            sp(thrust), time.sleep(0.05), sp(thrust)
            assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_ACCEPTED
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
            gcs.drain()
            assert gcs.collect(1.2) == []  # time stands still: not even a heartbeat
            times = []
            for _ in range(250):
                sp(thrust)
                lpn = gcs.wait("LOCAL_POSITION_NED", 2.0)  # sent, with the rest of the step's telemetry, before it waits
                times.append(lpn.time_boot_ms)
        finally:
            gcs.close()
    assert np.all(np.diff(times) == 10)  # one control period (10 ms) per setpoint
    s = dynamics.hover_state(x500)
    for _ in range(250):
        s = dynamics.step(s, np.array([[thrust, 0, 0, 0]]), x500, "ctbr", n_steps=1)
    assert lpn.time_boot_ms == times[-1]
    assert lpn.z == pytest.approx(-s[0, 2], abs=1e-4) and lpn.vz == pytest.approx(-s[0, 5], abs=1e-5)  # float32 fields


def test_bridge_imports_no_envs_trainer_or_viewers():
    code = ("import json, sys; import bridge.autopilot.cli, bridge.autopilot.server, bridge.autopilot.vehicle; "
            "bridge.autopilot.cli.build_vehicles; print(json.dumps(sorted(sys.modules)))")  # fmt: skip
    out = subprocess.run([PYTHON, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120, check=True)
    loaded = set(json.loads(out.stdout))
    bad = [m for m in ("arsquad.envs", "arsquad.ars", "arsquad.viz", "rerun", "matplotlib", "mavsdk_grpc") if m in loaded]
    assert not bad, f"the bridge loaded {bad}"
    assert "pymavlink.dialects.v20.common" in loaded


def test_sim_verb_loads_no_mavlink_until_it_runs():
    """`arsquad` builds every verb's parser: registering `sim` must stay light (no pymavlink)."""
    code = ("import argparse, json, sys; import bridge.autopilot.cli as c; p = argparse.ArgumentParser(); "
            "c.add_parser(p.add_subparsers()); print(json.dumps(sorted(sys.modules)))")  # fmt: skip
    out = subprocess.run([PYTHON, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120, check=True)
    loaded = set(json.loads(out.stdout))
    assert not [m for m in loaded if m.startswith(("pymavlink", "numba", "arsquad.sim"))], sorted(loaded)
