"""The shared top level of bridge (pure): PX4 mode encoding, geodesy, the NED/FRD telemetry
encoders, MAVLink URLs and PX4 SITL's ports. No socket, no vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import S
from bridge import geo, messages
from bridge.endpoints import Endpoint, parse_endpoint, vehicle_endpoints
from bridge.modes import Mode, base_mode_flags, decode_custom_mode, encode_custom_mode, mode_from_set_mode_params, parse_mode_name

NAN = float("nan")


@pytest.fixture
def rng():
    return np.random.default_rng(0)


# ---- modes ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "mode,main,sub",
    [(Mode.MANUAL, 1, 0), (Mode.ALTCTL, 2, 0), (Mode.POSCTL, 3, 0), (Mode.AUTO_TAKEOFF, 4, 2), (Mode.AUTO_LOITER, 4, 3),
     (Mode.AUTO_MISSION, 4, 4), (Mode.AUTO_RTL, 4, 5), (Mode.AUTO_LAND, 4, 6), (Mode.ACRO, 5, 0),
     (Mode.OFFBOARD, 6, 0), (Mode.STABILIZED, 7, 0)],
)  # fmt: skip
def test_custom_mode_is_px4s_encoding(mode, main, sub):
    assert encode_custom_mode(mode) == (main << 16) | (sub << 24)
    assert decode_custom_mode(encode_custom_mode(mode)) is mode
    assert mode_from_set_mode_params(1.0, main, sub) is mode
    assert mode_from_set_mode_params(129.0, main, sub) is mode  # armed flag alongside


def test_known_custom_mode_values():
    assert encode_custom_mode(Mode.AUTO_LOITER) == 50593792  # PX4 "Hold", as QGC shows it
    assert encode_custom_mode(Mode.OFFBOARD) == 393216
    assert Mode.AUTO_LOITER.label == "AUTO.LOITER" and parse_mode_name("auto.rtl") is Mode.AUTO_RTL


def test_set_mode_params_refused():
    assert mode_from_set_mode_params(0.0, 4, 3) is None  # no CUSTOM_MODE_ENABLED
    assert mode_from_set_mode_params(1.0, 4, 9) is None  # no such AUTO sub mode here
    assert mode_from_set_mode_params(1.0, 8, 0) is None
    assert mode_from_set_mode_params(1.0, NAN, 0) is None
    assert mode_from_set_mode_params(1.0, 3.5, 0) is None
    with pytest.raises(ValueError, match="unknown flight mode"):
        parse_mode_name("SPORT")


def test_base_mode_flags():
    # as real PX4 1.16's heartbeats show them: AUTO modes 157 armed, 29 disarmed; OFFBOARD 145, 1
    assert base_mode_flags(Mode.AUTO_LOITER, armed=True) == 157 and base_mode_flags(Mode.AUTO_LOITER, armed=False) == 29
    assert base_mode_flags(Mode.OFFBOARD, armed=True) == 145 and base_mode_flags(Mode.OFFBOARD, armed=False) == 1
    f = base_mode_flags(Mode.AUTO_LOITER, armed=True)
    assert f & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and f & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert not base_mode_flags(Mode.AUTO_LOITER, armed=False) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert base_mode_flags(Mode.POSCTL, False) & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED


# ---- geodesy ----------------------------------------------------------------------------------
def test_geo_round_trip_and_scale():
    o = geo.Origin(47.397742, 8.545594, 488.0)
    for n, e, d in [(0, 0, 0), (100, 0, -10), (0, 100, 5), (-1234.5, 987.6, -50)]:
        lat, lon, alt = geo.to_global(o, n, e, d)
        assert np.allclose(geo.to_local(o, lat, lon, alt), (n, e, d), atol=1e-6)
        assert alt == pytest.approx(488.0 - d)
    lat, _, _ = geo.to_global(o, 1000.0, 0.0, 0.0)  # 1 km north is 1/111.2 deg of latitude
    assert (lat - o.lat_deg) * math.pi / 180 * geo.EARTH_RADIUS_M == pytest.approx(1000.0, rel=1e-9)
    _, lon, _ = geo.to_global(o, 0.0, 1000.0, 0.0)
    assert (lon - o.lon_deg) * math.pi / 180 * geo.EARTH_RADIUS_M * math.cos(math.radians(o.lat_deg)) == pytest.approx(1000.0, rel=1e-6)
    with pytest.raises(ValueError):
        geo.Origin(91.0, 0.0, 0.0)


# ---- telemetry encoding -----------------------------------------------------------------------
def known_state() -> tuple[np.ndarray, np.ndarray]:
    """Flying north-east-up with a 30 deg ENU heading (60 deg NED), pitched and rolled a little."""
    q = frames.quat_from_euler(0.1, -0.05, math.radians(30.0))
    s = dynamics.make_state(1, position_enu_m=(3.0, 4.0, 5.0), velocity_enu_m_s=(1.0, 2.0, 0.5), quaternion_wxyz=q,
                            body_rates_flu_rad_s=(0.1, 0.2, 0.3), rotor_speeds_rad_s=(500, 600, 700, 800))[0]  # fmt: skip
    return s, np.array([0.2, -0.1, 0.3])


def test_truth_and_messages_field_by_field():
    s, a_enu = known_state()
    t = messages.truth_ned_frd(1_234_567, s, a_enu, 9.81, 1000.0)
    # NED: north = ENU y, east = ENU x, down = -ENU z; FRD: y and z flipped
    assert np.allclose(t.p_ned_m, [4.0, 3.0, -5.0]) and np.allclose(t.v_ned_m_s, [2.0, 1.0, -0.5])
    assert np.allclose(t.rates_frd_rad_s, [0.1, -0.2, -0.3])
    assert np.allclose(t.q_ned_frd, frames.quat_enu_flu_to_ned_frd(s[S.QUAT]))
    roll, pitch, yaw = t.euler_frd_rad
    assert roll == pytest.approx(0.1) and pitch == pytest.approx(0.05) and yaw == pytest.approx(math.radians(60.0))
    m = messages.attitude(t)
    assert m.time_boot_ms == 1234 and m.roll == pytest.approx(0.1, abs=1e-6) and m.yaw == pytest.approx(math.radians(60), abs=1e-6)
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx((0.1, -0.2, -0.3), abs=1e-6)
    m = messages.attitude_quaternion(t)
    assert [m.q1, m.q2, m.q3, m.q4] == pytest.approx(list(t.q_ned_frd), abs=1e-6)
    m = messages.local_position_ned(t)
    assert (m.x, m.y, m.z, m.vx, m.vy, m.vz) == pytest.approx((4, 3, -5, 2, 1, -0.5), abs=1e-6)
    o = geo.Origin(47.0, 8.0, 400.0)
    m = messages.global_position_int(t, o, home_z_ned_m=0.0)
    lat, lon, alt = geo.to_global(o, 4.0, 3.0, -5.0)
    assert (m.lat, m.lon, m.alt, m.relative_alt) == (round(lat * 1e7), round(lon * 1e7), 405000, 5000)
    assert (m.vx, m.vy, m.vz, m.hdg) == (200, 100, -50, 6000)
    # the accelerometer: specific force a - g, in FRD; at rest level it reads (0, 0, -g)
    rest = messages.truth_ned_frd(0, dynamics.make_state(1)[0], np.zeros(3), 9.81, 1000.0)
    assert np.allclose(rest.specific_force_frd_m_s2, [0, 0, -9.81])
    f_flu = frames.quat_rotate(frames.quat_conjugate(s[S.QUAT]), a_enu + [0, 0, 9.81])
    assert np.allclose(t.specific_force_frd_m_s2, frames.flu_to_frd(f_flu))
    m = messages.highres_imu(t, o)
    assert (m.xacc, m.yacc, m.zacc) == pytest.approx(tuple(t.specific_force_frd_m_s2), abs=1e-5)
    assert (m.xgyro, m.ygyro, m.zgyro) == pytest.approx((0.1, -0.2, -0.3), abs=1e-6)
    assert m.pressure_alt == pytest.approx(405.0) and m.abs_pressure == pytest.approx(messages.pressure_hpa(405.0), rel=1e-6)
    assert m.time_usec == 1_234_567
    m = messages.servo_output_raw(t, armed=True)
    assert (m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw) == (1500, 1600, 1700, 1800)
    assert messages.servo_output_raw(t, armed=False).servo1_raw == 900
    m = messages.actuator_output_status(t)
    assert m.active == 0b1111 and m.actuator[:4] == pytest.approx([0.5, 0.6, 0.7, 0.8])


def test_frame_maps_equal_their_hamilton_product_definitions(rng):
    """frames' matrix forms of the attitude maps equal q_ned_enu (x) q (x) q_flu_frd and back."""
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        direct = frames.quat_canonical(frames.quat_multiply(frames.quat_multiply(frames.Q_NED_ENU, q), frames.Q_FLU_FRD))
        assert np.allclose(frames.quat_enu_flu_to_ned_frd(q), direct, atol=1e-15)
        back = frames.quat_canonical(frames.quat_multiply(frames.quat_multiply(frames.quat_conjugate(frames.Q_NED_ENU), direct),
                                                           frames.quat_conjugate(frames.Q_FLU_FRD)))  # fmt: skip
        assert np.allclose(frames.quat_ned_frd_to_enu_flu(direct), back, atol=1e-15)
        assert np.allclose(back, frames.quat_canonical(q), atol=1e-15)


def test_heartbeat_and_version_fields():
    hb = messages.heartbeat(Mode.OFFBOARD, armed=True)
    assert (hb.type, hb.autopilot, hb.system_status) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_STATE_ACTIVE)
    assert hb.custom_mode == 6 << 16 and hb.base_mode & 129 == 129
    assert messages.heartbeat(Mode.POSCTL, armed=False).system_status == mavlink.MAV_STATE_STANDBY
    av = messages.autopilot_version(3)
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert bytes(av.flight_custom_version) == b"arsquad\x00" and (av.vendor_id, av.product_id) == (0x4152, 0x5351)
    assert av.uid & 0xFF == 3


def test_urls_and_px4_sitl_ports():
    assert parse_endpoint("udpout:127.0.0.1:14540") == Endpoint("udpout", "127.0.0.1", 14540)
    assert parse_endpoint("udpin://:14550") == Endpoint("udpin", "127.0.0.1", 14550)  # loopback by default
    assert parse_endpoint("udp:0.0.0.0:1234") == Endpoint("udpin", "0.0.0.0", 1234)  # only when named
    assert parse_endpoint("tcpin:5760").kind == "tcpin" and parse_endpoint("tcp://10.0.0.2:5760").host == "10.0.0.2"
    for bad in ("serial:/dev/ttyUSB0", "udpout:127.0.0.1", "udpout:host:99999", "nonsense"):
        with pytest.raises(ValueError):
            parse_endpoint(bad)
    assert [e.url for e in vehicle_endpoints(None, 0)] == ["udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550"]
    # instance i: the API port + i; the ground-station port is shared, as in PX4 SITL
    assert [e.url for e in vehicle_endpoints(None, 2)] == ["udpout:127.0.0.1:14542", "udpout:127.0.0.1:14550"]
    assert [e.url for e in vehicle_endpoints(["udpout::30000", "tcpin::31000"], 3)] == ["udpout:127.0.0.1:30003", "tcpin:127.0.0.1:31003"]
