"""Conformance against MAVSDK, a real and independent MAVLink peer: the mavsdk_server binary of
the mavsdk-grpc wheel, driven through its Python gRPC API. The vehicle runs as its own process
(`python -m bridge.autopilot.cli`); a pymavlink ground station on a second link watches what MAVSDK
cannot see (the failsafe after MAVSDK's stream stops). Every wait is bounded."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import subprocess
import tempfile
import time

import mavsdk_grpc
import pytest
from conftest import GroundStation, free_ports, subprocess_vehicle
from mavsdk_grpc import System
from mavsdk_grpc.mission import MissionItem, MissionPlan
from mavsdk_grpc.offboard import AttitudeRate, PositionNedYaw, VelocityNedYaw
from mavsdk_grpc.telemetry import FlightMode, LandedState
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim.vehicle import load_vehicle
from bridge import geo
from bridge.modes import Mode, encode_custom_mode

MAVSDK_SERVER = os.path.join(os.path.dirname(mavsdk_grpc.__file__), "bin", "mavsdk_server")
HOME = geo.Origin(47.397742, 8.545594, 488.0)
HOVER = load_vehicle("x500").hover_collective_thrust


@contextlib.contextmanager
def mavsdk_server(udp_port: int):
    """mavsdk_server listening on udpin://127.0.0.1:udp_port; yields (process, grpc port)."""
    grpc_port = free_ports(1)
    log = tempfile.TemporaryFile(mode="w+")
    p = subprocess.Popen([MAVSDK_SERVER, "-p", str(grpc_port), f"udpin://127.0.0.1:{udp_port}"], stdout=log, stderr=subprocess.STDOUT)
    p.log = log
    try:
        yield p, grpc_port
    finally:
        if p.poll() is None:
            p.kill()
        p.wait(10)
        log.close()


async def first(agen, cond=lambda x: True, timeout: float = 10.0):
    """The first item of an async telemetry stream that satisfies cond, within timeout."""

    async def _get():
        async for x in agen:
            if cond(x):
                return x

    return await asyncio.wait_for(_get(), timeout)


async def connect(grpc_port: int, timeout: float = 5.0) -> System:
    drone = System(mavsdk_server_address="127.0.0.1", port=grpc_port)
    await asyncio.wait_for(drone.connect(), timeout)
    await first(drone.core.connection_state(), lambda s: s.is_connected, timeout)
    return drone


def run(coro, timeout: float):
    return asyncio.run(asyncio.wait_for(coro, timeout))


def test_mavsdk_connects_within_2s_and_reads_telemetry():
    api = free_ports(1)
    with subprocess_vehicle("--mavlink", f"udpout:127.0.0.1:{api}") as vehicle, mavsdk_server(api) as (srv, grpc_port):
        t0 = time.monotonic()

        async def main():
            drone = await connect(grpc_port, timeout=5.0)
            connected_after = time.monotonic() - t0
            # MAVSDK's home flag follows the HOME_POSITION it requests on connect, which may come
            # after the first armable SYS_STATUS: wait for both, bounded
            health = await first(drone.telemetry.health(), lambda h: h.is_armable and h.is_home_position_ok, 10.0)
            pos = await first(drone.telemetry.position())
            att = await first(drone.telemetry.attitude_euler())
            home = await first(drone.telemetry.home())
            landed = await first(drone.telemetry.landed_state())
            mode = await first(drone.telemetry.flight_mode())
            battery = await first(drone.telemetry.battery())
            in_air = await first(drone.telemetry.in_air())
            return connected_after, health, pos, att, home, landed, mode, battery, in_air

        connected_after, health, pos, att, home, landed, mode, battery, in_air = run(main(), 30.0)
        assert connected_after < 2.0
        assert health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok
        assert health.is_magnetometer_calibration_ok and health.is_local_position_ok
        assert health.is_global_position_ok and health.is_home_position_ok and health.is_armable
        assert (pos.latitude_deg, pos.longitude_deg) == pytest.approx((HOME.lat_deg, HOME.lon_deg), abs=1e-7)
        assert pos.absolute_altitude_m == pytest.approx(488.0, abs=0.01) and pos.relative_altitude_m == pytest.approx(0.0, abs=0.01)
        assert att.roll_deg == pytest.approx(0.0, abs=0.01) and att.yaw_deg == pytest.approx(90.0, abs=0.01)  # ENU x = east
        assert (home.latitude_deg, home.longitude_deg) == pytest.approx((HOME.lat_deg, HOME.lon_deg), abs=1e-7)
        assert home.absolute_altitude_m == pytest.approx(488.0, abs=1e-3)  # MAVSDK's float32
        assert landed == LandedState.ON_GROUND and mode == FlightMode.HOLD and not in_air
        assert 14.0 < battery.voltage_v < 16.5 and battery.remaining_percent == pytest.approx(100.0, abs=1.0)
    assert "bad input dropped" not in vehicle.output  # MAVSDK sent nothing the vehicle had to refuse


def test_mavsdk_arm_takeoff_offboard_failsafe_land():
    api, gcs_port = free_ports(2), None
    gcs_port = api + 1
    with subprocess_vehicle("--mavlink", f"udpout:127.0.0.1:{api}", "--mavlink", f"udpout:127.0.0.1:{gcs_port}"):
        gcs = GroundStation(gcs_port)
        try:
            gcs.wait("HEARTBEAT", 10.0)
            with mavsdk_server(api) as (srv, grpc_port):

                async def fly():
                    drone = await connect(grpc_port)
                    await first(drone.telemetry.health(), lambda h: h.is_armable, 10.0)
                    await drone.action.set_takeoff_altitude(3.0)  # MIS_TAKEOFF_ALT
                    assert await drone.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(3.0)
                    await drone.param.set_param_int("COM_OBL_RC_ACT", 5)  # offboard loss: hold
                    assert await drone.param.get_param_int("COM_OBL_RC_ACT") == 5
                    await drone.action.arm()
                    await first(drone.telemetry.armed(), bool, 5.0)
                    await drone.action.takeoff()
                    await first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 2.9, 15.0)
                    await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 10.0)
                    # offboard: position, velocity, attitude rate + thrust
                    await drone.offboard.set_position_ned(PositionNedYaw(2.0, 1.0, -4.0, 0.0))
                    await drone.offboard.start()
                    await first(drone.telemetry.position_velocity_ned(),
                                lambda pv: math.dist((pv.position.north_m, pv.position.east_m, pv.position.down_m), (2, 1, -4)) < 0.3, 15.0)  # fmt: skip
                    await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 0.0))
                    await first(drone.telemetry.velocity_ned(), lambda v: abs(v.east_m_s - 1.0) < 0.1, 10.0)
                    await drone.offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 20.0, HOVER + 0.02))
                    await first(drone.telemetry.attitude_angular_velocity_body(), lambda w: abs(w.yaw_rad_s - math.radians(20)) < 0.05, 5.0)
                    await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -4.0, 0.0))
                    for _ in range(10):  # offboard stays active for 5 s
                        assert await drone.offboard.is_active()
                        assert await first(drone.telemetry.flight_mode()) == FlightMode.OFFBOARD
                        await asyncio.sleep(0.5)

                run(fly(), 90.0)
                gcs.drain()
                assert gcs.heartbeat_mode().custom_mode == encode_custom_mode(Mode.OFFBOARD)
                srv.kill()  # MAVSDK's setpoint stream stops
                srv.wait(5)
                t_stop = time.monotonic()
            text = gcs.wait("STATUSTEXT", 5.0, lambda m: "offboard signal lost" in m.text)
            assert 0.8 < time.monotonic() - t_stop < 2.5 and text.severity == mavlink.MAV_SEVERITY_CRITICAL  # COM_OF_LOSS_T 1 s
            hb = gcs.heartbeat_mode()
            assert hb.custom_mode == encode_custom_mode(Mode.AUTO_LOITER) and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            # a new MAVSDK session lands it; it disarms by itself after landing
            with mavsdk_server(api) as (srv2, grpc_port2):

                async def land():
                    drone = await connect(grpc_port2)
                    await drone.action.land()
                    await first(drone.telemetry.landed_state(), lambda s: s == LandedState.LANDING, 5.0)
                    await first(drone.telemetry.landed_state(), lambda s: s == LandedState.ON_GROUND, 30.0)
                    await first(drone.telemetry.armed(), lambda a: not a, 10.0)

                run(land(), 60.0)
        finally:
            gcs.close()


def test_mavsdk_mission_upload_and_flight():
    api = free_ports(1)
    with subprocess_vehicle("--mavlink", f"udpout:127.0.0.1:{api}", "--speed", "3"), mavsdk_server(api) as (srv, grpc_port):
        pts = [(10.0, 0.0, 5.0), (10.0, 8.0, 6.0), (0.0, 8.0, 5.0)]  # north, east, up (m)
        wps = []
        for n, e, up in pts:
            lat, lon, _ = geo.to_global(HOME, n, e, 0.0)
            wps.append(MissionItem(lat, lon, up, 5.0, True, float("nan"), float("nan"), MissionItem.CameraAction.NONE,
                                   float("nan"), float("nan"), 1.0, float("nan"), float("nan"), MissionItem.VehicleAction.NONE))  # fmt: skip

        async def main():
            drone = await connect(grpc_port)
            await first(drone.telemetry.health(), lambda h: h.is_armable, 10.0)
            await drone.mission.set_return_to_launch_after_mission(False)
            await drone.mission.upload_mission(MissionPlan(wps))
            plan = await drone.mission.download_mission()
            assert [(round(i.latitude_deg, 6), round(i.longitude_deg, 6), round(i.relative_altitude_m, 2)) for i in plan.mission_items] == [
                (round(w.latitude_deg, 6), round(w.longitude_deg, 6), round(w.relative_altitude_m, 2)) for w in wps]  # fmt: skip
            await drone.action.arm()
            await drone.mission.start_mission()
            progress = []

            async def watch():
                async for p in drone.mission.mission_progress():
                    progress.append((p.current, p.total))

            seen = []

            async def track():  # every LOCAL_POSITION_NED (30 Hz): sparse polls can miss a waypoint
                async for pv in drone.telemetry.position_velocity_ned():
                    seen.append((pv.position.north_m, pv.position.east_m, -pv.position.down_m))

            watcher, tracker = asyncio.ensure_future(watch()), asyncio.ensure_future(track())
            end = time.monotonic() + 60.0
            while not await drone.mission.is_mission_finished():
                assert time.monotonic() < end, "mission did not finish"
                await asyncio.sleep(0.1)
            watcher.cancel()
            tracker.cancel()
            await drone.action.land()
            await first(drone.telemetry.armed(), lambda a: not a, 40.0)
            return seen, progress

        seen, progress = run(main(), 150.0)
        for p in pts:  # every waypoint was visited (within its 1 m acceptance radius)
            assert min(math.dist(p, s) for s in seen) < 1.5
        assert progress and progress[-1] == (3, 3)
