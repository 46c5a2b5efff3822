"""Field-by-field pymavlink tests over real UDP sockets: a vehicle served by the Server loop in
this process, and pymavlink's mavutil as the ground station (an independent MAVLink 2 peer)."""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from conftest import NAN, GroundStation, SetpointStream, inprocess_vehicle
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.vehicle import load_vehicle
from bridge import geo
from bridge.modes import Mode, encode_custom_mode

X500 = load_vehicle("x500")
HOME = geo.Origin(47.397742, 8.545594, 488.0)
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


def held_state() -> np.ndarray:
    """A state with every field non-trivial; held (physics paused) so telemetry is constant."""
    q = frames.quat_from_euler(0.1, -0.05, math.radians(30.0))  # ENU heading 30 deg = NED 60 deg
    return dynamics.make_state(1, position_enu_m=(3.0, 4.0, 5.0), velocity_enu_m_s=(1.0, 2.0, 0.5), quaternion_wxyz=q,
                               body_rates_flu_rad_s=(0.1, 0.2, 0.3), rotor_speeds_rad_s=(500, 600, 700, 800))[0]  # fmt: skip


@pytest.fixture(scope="module")
def held():
    with inprocess_vehicle(initial_state=held_state(), hold_until_armed=True, origin=HOME) as v:
        yield v


def test_heartbeat_identity_and_rate(held):
    gcs = held.gcs
    beats = [gcs.wait("HEARTBEAT", 3.0) for _ in range(4)]
    for hb in beats:
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == (4 << 16) | (3 << 24)  # AUTO.LOITER
        assert hb.system_status == mavlink.MAV_STATE_STANDBY and hb.mavlink_version == 3
        assert hb.get_header().incompat_flags == 0 and hb._header is not None
    t = [hb._timestamp for hb in beats]
    assert np.diff(t).mean() == pytest.approx(1.0, rel=0.05)  # 1 Hz


def test_mavlink2_frames_only(held):
    raw = held.gcs.wait("ATTITUDE", 2.0).get_msgbuf()
    assert raw[0] == mavlink.PROTOCOL_MARKER_V2


def test_telemetry_field_by_field(held):
    gcs = held.gcs
    # NED = (ENU y, ENU x, -ENU z); FRD = (FLU x, -FLU y, -FLU z): computed here from the definitions
    p_ned, v_ned, rates_frd = (4.0, 3.0, -5.0), (2.0, 1.0, -0.5), (0.1, -0.2, -0.3)
    m = gcs.wait("ATTITUDE")
    assert (m.roll, m.pitch, m.yaw) == pytest.approx((0.1, 0.05, math.radians(60.0)), abs=1e-6)
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx(rates_frd, abs=1e-6)
    m = gcs.wait("ATTITUDE_QUATERNION")
    q = frames.quat_from_euler(0.1, 0.05, math.radians(60.0))  # NED/FRD roll, pitch, yaw
    assert [m.q1, m.q2, m.q3, m.q4] == pytest.approx(list(q), abs=1e-6)
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx(rates_frd, abs=1e-6)
    m = gcs.wait("LOCAL_POSITION_NED")
    assert (m.x, m.y, m.z) == pytest.approx(p_ned, abs=1e-6) and (m.vx, m.vy, m.vz) == pytest.approx(v_ned, abs=1e-6)
    m = gcs.wait("GLOBAL_POSITION_INT")
    lat, lon, alt = geo.to_global(HOME, *p_ned)
    assert (m.lat, m.lon) == (round(lat * 1e7), round(lon * 1e7)) and m.alt == 493000 and m.relative_alt == 5000
    assert (m.vx, m.vy, m.vz, m.hdg) == (200, 100, -50, 6000)
    m = gcs.wait("HIGHRES_IMU")
    # held: no acceleration, so the accelerometer reads -g along the world's down axis, in FRD
    g_frd = frames.quat_rotate(frames.quat_conjugate(q), np.array([0.0, 0.0, -9.81]))
    assert (m.xacc, m.yacc, m.zacc) == pytest.approx(tuple(g_frd), abs=1e-5)
    assert (m.xgyro, m.ygyro, m.zgyro) == pytest.approx(rates_frd, abs=1e-6)
    assert m.pressure_alt == pytest.approx(493.0) and 950 < m.abs_pressure < 960
    assert np.hypot(np.hypot(m.xmag, m.ymag), m.zmag) == pytest.approx(np.linalg.norm([0.21, 0.015, 0.42]), rel=1e-5)
    m = gcs.wait("SYS_STATUS")
    for bit in (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL, mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG,
                mavlink.MAV_SYS_STATUS_SENSOR_GPS, mavlink.MAV_SYS_STATUS_PREARM_CHECK):  # fmt: skip
        assert m.onboard_control_sensors_present & bit and m.onboard_control_sensors_health & bit
    assert m.voltage_battery > 14000 and m.battery_remaining == 100
    m = gcs.wait("EXTENDED_SYS_STATE")
    assert m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR and m.vtol_state == mavlink.MAV_VTOL_STATE_MC
    m = gcs.wait("HOME_POSITION", 4.0)
    assert (m.latitude, m.longitude, m.altitude) == (473977420, 85455940, 488000) and (m.x, m.y, m.z) == (0, 0, 0)
    m = gcs.wait("SERVO_OUTPUT_RAW")
    assert (m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw) == (900, 900, 900, 900)  # disarmed
    m = gcs.wait("ACTUATOR_OUTPUT_STATUS")
    assert m.active == 0b1111 and m.actuator[:4] == pytest.approx([0.5, 0.6, 0.7, 0.8], abs=1e-6)
    m = gcs.wait("BATTERY_STATUS", 4.0)
    cells = [c for c in m.voltages if c != 65535]
    assert len(cells) == 4 and all(3500 < c < 4100 for c in cells) and m.battery_remaining == 100
    assert m.type == mavlink.MAV_BATTERY_TYPE_LIPO and m.current_battery >= 0
    m = gcs.wait("SYSTEM_TIME", 3.0)
    assert abs(m.time_unix_usec / 1e6 - time.time()) < 5.0 and m.time_boot_ms > 0
    m = gcs.wait("GPS_RAW_INT")
    assert m.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX and (m.lat, m.lon) == (round(lat * 1e7), round(lon * 1e7))
    m = gcs.wait("TIMESYNC")
    assert m.tc1 == 0 and m.ts1 > 0  # the vehicle's own time-sync requests


def test_stream_rates_in_real_time(held):
    gcs = held.gcs
    gcs.drain()
    msgs = gcs.collect(2.0)
    counts = {t: sum(m.get_type() == t for m in msgs) for t in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "SYS_STATUS")}
    assert counts["ATTITUDE"] == pytest.approx(200, rel=0.1) and counts["ATTITUDE_QUATERNION"] == pytest.approx(100, rel=0.1)
    assert counts["LOCAL_POSITION_NED"] == pytest.approx(60, rel=0.1) and counts["SYS_STATUS"] == pytest.approx(10, abs=2)
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 200000) == ACCEPTED  # 5 Hz
    gcs.drain()
    n = len(gcs.collect(2.0, "LOCAL_POSITION_NED"))
    assert 9 <= n <= 11
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 0) == ACCEPTED


def test_timesync_and_ping_answered(held):
    gcs = held.gcs
    gcs.mav.timesync_send(0, 987654321)
    m = gcs.wait("TIMESYNC", 2.0, lambda m: m.ts1 == 987654321)
    assert m.tc1 > 0
    gcs.mav.ping_send(111, 5, 0, 0)
    m = gcs.wait("PING", 2.0)
    assert (m.time_usec, m.seq, m.target_system, m.target_component) == (111, 5, 255, 190)


def test_commands_ack_the_sender_only(held):
    gcs = held.gcs
    assert gcs.command(31010) == mavlink.MAV_RESULT_UNSUPPORTED
    r = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, window_s=0.0)
    assert r == ACCEPTED
    av = gcs.wait("AUTOPILOT_VERSION", 2.0)
    assert bytes(av.flight_custom_version) == b"arsquad\x00" and av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242, window_s=0.0) == ACCEPTED
    gcs.wait("HOME_POSITION", 1.0)
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 65000) == mavlink.MAV_RESULT_DENIED
    # a second ground station (another system id) talks to the same vehicle port
    (vehicle_addr,) = gcs.conn.clients  # where the vehicle sends from (mavutil's udpin peers)
    vehicle_port = vehicle_addr[1]
    other = GroundStation.__new__(GroundStation)
    from pymavlink import mavutil

    other.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle_port}", source_system=201, source_component=158)
    other.source_system, other.source_component = 201, 158
    try:
        gcs.drain()
        assert other.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 30, window_s=0.0) == ACCEPTED
        assert [m for m in gcs.collect(0.3, "COMMAND_ACK")] == []  # the first station got no ACK
        other.mav.command_long_send(9, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)  # another sysid
        assert other.collect(0.5, "COMMAND_ACK") == []
    finally:
        other.conn.close()


def test_params_over_the_wire(held):
    gcs = held.gcs
    veh = held.vehicle
    gcs.mav.param_request_list_send(1, 1)
    got = {}
    end = time.monotonic() + 5.0
    while len(got) < len(veh.params) and time.monotonic() < end:
        m = gcs.wait("PARAM_VALUE", 2.0)
        assert m.param_count == len(veh.params)
        got[m.param_index] = m
    assert sorted(got) == list(range(len(veh.params)))
    by_name = {m.param_id: m for m in got.values()}
    act = by_name["COM_OBL_RC_ACT"]
    assert act.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", act.param_value))[0] == 0  # bytewise
    assert by_name["MIS_TAKEOFF_ALT"].param_type == mavlink.MAV_PARAM_TYPE_REAL32
    gcs.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    m = gcs.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OF_LOSS_T")
    assert m.param_value == pytest.approx(1.0) and m.param_index == veh.params.index("COM_OF_LOSS_T")
    gcs.mav.param_request_read_send(1, 1, b"", 0)
    assert gcs.wait("PARAM_VALUE", 2.0).param_index == 0
    value = struct.unpack("<f", struct.pack("<i", 5))[0]
    gcs.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", value, mavlink.MAV_PARAM_TYPE_INT32)
    m = gcs.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", m.param_value))[0] == 5 and veh.params["COM_OBL_RC_ACT"] == 5
    gcs.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 0))[0], mavlink.MAV_PARAM_TYPE_INT32)
    gcs.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OBL_RC_ACT")


def test_mission_handshakes_over_the_wire(held):
    gcs = held.gcs
    pts = [(10.0, 0.0, 5.0), (10.0, 10.0, 8.0)]
    items = []
    for i, (n, e, up) in enumerate(pts):
        lat, lon, _ = geo.to_global(HOME, n, e, 0.0)
        items.append((i, int(round(lat * 1e7)), int(round(lon * 1e7)), up))
    gcs.mav.mission_count_send(1, 1, len(items), 0)
    for seq, x, y, z in items:
        req = gcs.wait("MISSION_REQUEST_INT", 2.0)
        assert req.seq == seq and (req.target_system, req.target_component) == (255, 190)
        gcs.mav.mission_item_int_send(1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT,
                                      int(seq == 0), 1, 0, 1, 0, NAN, x, y, z, 0)  # fmt: skip
    ack = gcs.wait("MISSION_ACK", 2.0)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert gcs.wait("MISSION_COUNT", 2.0).count == 2
    for seq, x, y, z in items:
        gcs.mav.mission_request_int_send(1, 1, seq, 0)
        it = gcs.wait("MISSION_ITEM_INT", 2.0)
        assert (it.seq, it.x, it.y, it.z, it.command) == (seq, x, y, pytest.approx(z), mavlink.MAV_CMD_NAV_WAYPOINT)
    gcs.mav.mission_ack_send(1, 1, 0, 0)
    # a lost item is asked for again (the vehicle's retry), then the upload completes
    gcs.mav.mission_count_send(1, 1, 1, 0)
    first = gcs.wait("MISSION_REQUEST_INT", 2.0)
    again = gcs.wait("MISSION_REQUEST_INT", 2.0)
    assert first.seq == again.seq == 0
    gcs.mav.mission_item_int_send(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 1, 1, 0, 1, 0, NAN, *items[0][1:], 0)
    assert gcs.wait("MISSION_ACK", 2.0).type == 0
    gcs.mav.mission_clear_all_send(1, 1, 0)
    assert gcs.wait("MISSION_ACK", 2.0).type == 0 and held.vehicle.mission_server.plan == ()


def test_modes_and_takeoff_land_over_the_wire():
    with inprocess_vehicle(speed_factor=4.0) as v:
        gcs = v.gcs
        assert gcs.set_mode(Mode.POSCTL) == ACCEPTED
        assert gcs.heartbeat_mode().custom_mode == encode_custom_mode(Mode.POSCTL)
        gcs.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, encode_custom_mode(Mode.AUTO_LOITER))  # legacy SET_MODE
        assert gcs.wait("COMMAND_ACK", 2.0, lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE).result == ACCEPTED
        assert gcs.heartbeat_mode().custom_mode == encode_custom_mode(Mode.AUTO_LOITER)
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        hb = gcs.heartbeat_mode()
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE
        assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
        assert gcs.wait("EXTENDED_SYS_STATE", 3.0, lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF)
        gcs.wait("GLOBAL_POSITION_INT", 15.0, lambda m: m.relative_alt > 2400)
        gcs.wait("HEARTBEAT", 10.0, lambda m: m.custom_mode == encode_custom_mode(Mode.AUTO_LOITER))
        assert gcs.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
        gcs.wait("EXTENDED_SYS_STATE", 3.0, lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_LANDING)
        gcs.wait("EXTENDED_SYS_STATE", 20.0, lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)
        gcs.wait("HEARTBEAT", 10.0, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def test_offboard_over_the_wire_and_the_stream_loss_failsafe():
    with inprocess_vehicle(speed_factor=2.0) as v:
        gcs = v.gcs
        gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
        gcs.wait("GLOBAL_POSITION_INT", 15.0, lambda m: m.relative_alt > 2300)
        assert gcs.set_mode(Mode.OFFBOARD) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # no stream yet
        sp = lambda: v.gcs.mav.set_position_target_local_ned_encode(  # noqa: E731
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b100111111000, 3.0, 2.0, -4.0, 0, 0, 0, 0, 0, 0, 0.0, 0)
        with SetpointStream(gcs, sp, rate_hz=20.0):
            time.sleep(0.3)
            assert gcs.set_mode(Mode.OFFBOARD) == ACCEPTED
            gcs.wait("LOCAL_POSITION_NED", 15.0, lambda m: abs(m.x - 3) < 0.2 and abs(m.y - 2) < 0.2 and abs(m.z + 4) < 0.2)
            assert gcs.heartbeat_mode().custom_mode == encode_custom_mode(Mode.OFFBOARD)
        t_stop = time.monotonic()
        text = gcs.wait("STATUSTEXT", 5.0, lambda m: "offboard signal lost" in m.text)
        assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
        assert 0.8 < (time.monotonic() - t_stop) * 2.0 < 1.6  # after COM_OF_LOSS_T = 1 s of simulated time
        hb = gcs.wait("HEARTBEAT", 3.0)
        assert hb.custom_mode == encode_custom_mode(Mode.POSCTL)  # COM_OBL_RC_ACT 0: position mode
        assert v.vehicle.armed
