"""The pure parts, without sockets: mode encoding, parameter encoding, geodesy, telemetry
encoding from a known state, setpoint decoding, the position controller, the battery, missions."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import C, S
from arsquad.sim.vehicle import load_vehicle
from bridge import geo, messages
from bridge import mission as msn
from bridge import position_control as pc
from bridge.battery import BatterySpec, BatteryState, electrical_power_w, step_battery
from bridge.modes import Mode, base_mode_flags, decode_custom_mode, encode_custom_mode, mode_from_set_mode_params, parse_mode_name
from bridge.params import ParamStore, decode_value, default_specs, encode_value
from bridge.setpoints import (
    BadSetpoint,
    decode_actuator_control_target,
    decode_attitude_target,
    decode_position_target_global,
    decode_position_target_local,
    yaw_ned_to_enu,
)

NAN = float("nan")
X500 = load_vehicle("x500")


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
    f = base_mode_flags(Mode.AUTO_LOITER, armed=True)
    assert f & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and f & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert not base_mode_flags(Mode.AUTO_LOITER, armed=False) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert base_mode_flags(Mode.POSCTL, False) & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED


# ---- parameters -------------------------------------------------------------------------------
def test_int32_bytewise_encoding():
    # PX4 puts the int32's bytes into the float: 1 is the denormal 1.4e-45, not 1.0
    assert struct.pack("<f", encode_value(1, "INT32")) == struct.pack("<i", 1)
    assert encode_value(4, "INT32") == struct.unpack("<f", b"\x04\x00\x00\x00")[0]
    for v in (0, 1, 7, 255, 65535, 123456, -1, -2**31):
        assert decode_value(encode_value(v, "INT32"), "INT32") == v
    assert encode_value(2.5, "REAL32") == 2.5
    assert decode_value(encode_value(0.1, "REAL32"), "REAL32") == pytest.approx(0.1, rel=1e-7)


def test_param_store_has_px4_names_and_checks():
    store = ParamStore(default_specs(X500))
    names = [s.name for s in store.specs]
    assert names == sorted(names)
    for needed in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "MIS_TAKEOFF_ALT", "MPC_XY_VEL_MAX",
                   "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D",
                   "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D", "MC_YAWRATE_P", "MC_YAWRATE_I",
                   "MC_YAWRATE_D", "SIM_SPEED_FACTOR", "SIM_LOCKSTEP", "SIM_CTRL_DT"):  # fmt: skip
        assert needed in store
    assert store["MC_ROLLRATE_P"] == X500.rate_controller.p_per_s[0]  # full precision, from the file
    assert store["MPC_THR_HOVER"] == pytest.approx(X500.hover_collective_thrust, abs=1e-4)
    assert store.spec("COM_OBL_RC_ACT").type == "INT32" and store["COM_OBL_RC_ACT"] == 0
    assert store.check("COM_OBL_RC_ACT", 8) is not None
    assert store.check("COM_OBL_RC_ACT", 2.5) is not None
    assert store.check("MIS_TAKEOFF_ALT", NAN) is not None
    assert store.check("NO_SUCH", 1) is not None
    v0 = store.version
    store.set("MIS_TAKEOFF_ALT", 5.0)
    assert store["MIS_TAKEOFF_ALT"] == 5.0 and store.version == v0 + 1
    value, ptype = store.wire("COM_OBL_RC_ACT")
    assert ptype == mavlink.MAV_PARAM_TYPE_INT32 and struct.pack("<f", value) == struct.pack("<i", 0)
    with pytest.raises(ValueError):
        store.set("MPC_XY_VEL_MAX", -1.0)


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


# ---- setpoint decoding ------------------------------------------------------------------------
def _local(mask, xyz=(0, 0, 0), vel=(0, 0, 0), acc=(0, 0, 0), yaw=0.0, yaw_rate=0.0, frame=mavlink.MAV_FRAME_LOCAL_NED):
    return mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *xyz, *vel, *acc, yaw, yaw_rate)


POS_ONLY = 0b100111111000  # velocity, acceleration and yaw rate ignored (MAVSDK set_position_ned)
VEL_ONLY = 0b100111000111


def test_decode_position_target_local():
    s = dynamics.make_state(1, position_enu_m=(1.0, 2.0, 3.0))[0]
    sp = decode_position_target_local(_local(POS_ONLY, (10.0, 20.0, -5.0), yaw=math.radians(90)), s)
    assert sp.kind == "position"
    assert sp.position.position_enu_m == pytest.approx((20.0, 10.0, 5.0))
    assert np.all(np.isnan(sp.position.velocity_enu_m_s)) and sp.position.yaw_rad == pytest.approx(0.0, abs=1e-12)  # east
    sp = decode_position_target_local(_local(VEL_ONLY, vel=(1.0, 2.0, -0.5), yaw=NAN), s)
    assert sp.position.velocity_enu_m_s == pytest.approx((2.0, 1.0, 0.5)) and np.all(np.isnan(sp.position.position_enu_m))
    both = decode_position_target_local(_local(0b100111000000, (10.0, 20.0, -5.0), vel=(1.0, 0.0, 0.0)), s)
    assert both.position.position_enu_m == pytest.approx((20.0, 10.0, 5.0)) and both.position.velocity_enu_m_s == pytest.approx((0.0, 1.0, 0.0))
    sp = decode_position_target_local(_local(POS_ONLY, (1.0, 0.0, 0.0), frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED), s)
    assert sp.position.position_enu_m == pytest.approx((1.0, 3.0, 3.0))  # one metre north of the vehicle
    # NaN only matters where the mask uses the field
    decode_position_target_local(_local(POS_ONLY, (1.0, 2.0, 3.0), vel=(NAN, NAN, NAN)), s)
    with pytest.raises(BadSetpoint) as e:
        decode_position_target_local(_local(POS_ONLY, (NAN, 0.0, 0.0)), s)
    assert e.value.kind == "nan_setpoint"
    with pytest.raises(BadSetpoint) as e:
        decode_position_target_local(_local(VEL_ONLY, vel=(1e4, 0, 0)), s)
    assert e.value.kind == "out_of_range_setpoint"
    with pytest.raises(BadSetpoint):
        decode_position_target_local(_local(POS_ONLY, frame=mavlink.MAV_FRAME_GLOBAL), s)
    with pytest.raises(BadSetpoint):
        decode_position_target_local(_local(0b111111111111), s)


def test_decode_position_target_global():
    o = geo.Origin(47.0, 8.0, 400.0)
    lat, lon, _ = geo.to_global(o, 30.0, -20.0, 0.0)
    msg = mavlink.MAVLink_set_position_target_global_int_message(
        0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY, int(round(lat * 1e7)), int(round(lon * 1e7)),
        12.0, 0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip
    sp = decode_position_target_global(msg, o, np.zeros(3))
    assert sp.position.position_enu_m == pytest.approx((-20.0, 30.0, 12.0), abs=0.02)


def test_decode_attitude_and_actuator_targets():
    ign = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    msg = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, ign, [1, 0, 0, 0], 0.5, -0.25, 1.0, 0.6)
    sp = decode_attitude_target(msg, 0.0)
    assert sp.kind == "rates" and sp.thrust == pytest.approx(0.6)
    assert np.array_equal(sp.rates_flu_rad_s, frames.frd_to_flu(np.array([0.5, -0.25, 1.0])))
    q = frames.quat_from_euler(0.1, 0.0, 0.0)
    sp = decode_attitude_target(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, list(q), 0, 0, 0, 0.5), 0.0)
    assert sp.kind == "attitude" and np.allclose(sp.q_enu_flu, frames.quat_ned_frd_to_enu_flu(np.asarray(q, dtype=np.float32)), atol=1e-7)
    for bad in ([1, 0, 0, 0, 0.5, 0, 0, 1.5], [1, 0, 0, 0, NAN, 0, 0, 0.5]):
        with pytest.raises(BadSetpoint):
            decode_attitude_target(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, ign, bad[:4], *bad[4:]), 0.0)
    with pytest.raises(BadSetpoint):  # not a unit quaternion
        decode_attitude_target(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, [2, 0, 0, 0], 0, 0, 0, 0.5), 0.0)
    sp = decode_actuator_control_target(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.1, 0.2, 0.3, 0.4, 0, 0, 0, 0]))
    assert sp.kind == "motors" and sp.motors == pytest.approx([0.1, 0.2, 0.3, 0.4])
    for controls, group in (([1.2, 0, 0, 0, 0, 0, 0, 0], 0), ([NAN, 0, 0, 0, 0, 0, 0, 0], 0), ([0.5] * 4 + [0] * 4, 1)):
        with pytest.raises(BadSetpoint):
            decode_actuator_control_target(mavlink.MAVLink_set_actuator_control_target_message(0, group, 1, 1, controls))


def test_yaw_conversion():
    assert yaw_ned_to_enu(0.0) == pytest.approx(math.pi / 2)  # north
    assert yaw_ned_to_enu(math.pi / 2) == pytest.approx(0.0, abs=1e-12)  # east


# ---- the position controller ------------------------------------------------------------------
def fly(sp: pc.Setpoint, seconds: float, gains: pc.Gains | None = None, state=None, vehicle=X500, dt=0.02):
    g = gains or pc.Gains(thr_hover=vehicle.hover_collective_thrust)
    s = dynamics.hover_state(vehicle) if state is None else state
    mem, k, trace = pc.Memory(), int(round(dt * vehicle.physics_rate_hz)), []
    for _ in range(int(seconds / dt)):
        cmd, mem = pc.control(s[0], sp, g, mem, dt)
        assert 0.0 <= cmd[C.THRUST] <= 1.0
        s = dynamics.step(s, cmd[None], vehicle, "ctbr", n_steps=k)
        trace.append(s[0].copy())
    return np.array(trace)


@pytest.mark.parametrize("name", ["x500", "crazyflie", "udacity"])
def test_position_control_reaches_and_holds(name):
    v = load_vehicle(name)
    tr = fly(pc.Setpoint(position_enu_m=(4.0, -3.0, 12.0), yaw_rad=1.0), 12.0, vehicle=v)
    assert np.allclose(tr[-1, S.POS], (4.0, -3.0, 12.0), atol=0.05)
    assert np.linalg.norm(tr[-1, S.VEL]) < 0.05
    assert abs(frames.euler_from_quat(tr[-1, S.QUAT])[2] - 1.0) < 0.01


def test_position_control_respects_px4_velocity_limits():
    g = pc.Gains(thr_hover=X500.hover_collective_thrust, xy_vel_max_m_s=2.0, z_vel_max_up_m_s=1.0, z_vel_max_dn_m_s=0.5)
    tr = fly(pc.Setpoint(position_enu_m=(50.0, 0.0, 10.0)), 8.0, g)
    # the setpoint never exceeds the limits; the vehicle settles on them (small transient overshoot)
    speed = np.hypot(tr[:, 3], tr[:, 4])
    assert speed.max() < 2.0 * 1.1 and speed[-100:].mean() == pytest.approx(2.0, rel=0.03)  # MPC_XY_VEL_MAX
    tr = fly(pc.Setpoint(position_enu_m=(0.0, 0.0, 30.0)), 8.0, g)
    assert tr[:, 5].max() < 1.0 * 1.12 and tr[-100:, 5].mean() == pytest.approx(1.0, rel=0.03)  # MPC_Z_VEL_MAX_UP
    tr = fly(pc.Setpoint(position_enu_m=(0.0, 0.0, 2.0)), 8.0, g)
    assert tr[:, 5].min() > -0.5 * 1.12 and tr[-100:, 5].mean() == pytest.approx(-0.5, rel=0.03)  # MPC_Z_VEL_MAX_DN
    for p in ([50.0, 0, 10], [0, 0, 30], [0, 0, 2], [-30, 40, -20]):
        v_sp = pc.velocity_setpoint(np.array([0.0, 0.0, 10.0]), pc.Setpoint(position_enu_m=tuple(p)), g)
        assert np.hypot(v_sp[0], v_sp[1]) <= 2.0 + 1e-12 and -0.5 - 1e-12 <= v_sp[2] <= 1.0 + 1e-12
    tilt = np.degrees(np.arccos(np.clip(frames.quat_to_matrix(fly(pc.Setpoint(velocity_enu_m_s=(10, 0, 0)), 3.0)[:, S.QUAT])[:, 2, 2], -1, 1)))
    assert tilt.max() < 46.0  # MPC_TILTMAX_AIR


def test_thrust_vector_limits():
    g = pc.Gains(thr_hover=0.5)
    thr, z_sat, xy_sat = pc.thrust_vector(np.zeros(3), g)
    assert np.allclose(thr, [0, 0, 0.5]) and not z_sat and not xy_sat
    thr, _, xy_sat = pc.thrust_vector(np.array([100.0, 0, 0]), g)
    assert xy_sat and math.degrees(math.atan2(thr[0], thr[2])) == pytest.approx(45.0)
    thr, z_sat, _ = pc.thrust_vector(np.array([0, 0, -100.0]), g)
    assert z_sat and thr[2] == pytest.approx(g.thr_min)


def test_attitude_rates_point_the_right_way():
    g = pc.Gains()
    q = np.array([1.0, 0, 0, 0])
    rates = pc.attitude_rates(q, frames.quat_from_euler(0.2, 0, 0), 0.0, g)
    assert rates[0] > 0 and abs(rates[1]) < 1e-9  # roll right (FLU +x) to reach +roll
    rates = pc.attitude_rates(q, frames.quat_from_euler(0, 0, 0.5), 0.0, g)
    assert rates[2] > 0 and rates[2] < 0.5 * g.att_p[0]  # yaw error weighted down


# ---- battery ----------------------------------------------------------------------------------
def test_battery_drains_with_rotor_power():
    spec = BatterySpec(4, 5000.0, 4.05, 3.5, 0.02)
    hover = dynamics.hover_state(X500)[0]
    p_hover = electrical_power_w(X500, hover)
    assert 100 < p_hover < 400  # a 2 kg quad hovers on a few hundred watts
    assert electrical_power_w(X500, dynamics.make_state(1)[0]) < 10  # rotors stopped: avionics only
    b = BatteryState()
    for _ in range(600):
        b = step_battery(spec, b, p_hover, 1.0)
    assert b.current_a == pytest.approx(p_hover / b.voltage_v, rel=0.02)
    assert 0.3 < b.remaining(spec) < 0.9  # ten minutes of hover on a 5 Ah 4S pack
    assert 4 * 3.5 < b.voltage_v < 4 * 4.05


# ---- missions ---------------------------------------------------------------------------------
def _item(cmd=msn.NAV_WAYPOINT, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, x=473977420, y=85455940, z=10.0, p=(0, 1, 0, NAN)):
    return msn.Item(0, frame, cmd, 0, 1, *p, x, y, z)


def test_mission_item_validation():
    assert msn.validate(_item()) == mavlink.MAV_MISSION_ACCEPTED
    assert msn.validate(_item(cmd=mavlink.MAV_CMD_DO_JUMP)) == mavlink.MAV_MISSION_UNSUPPORTED
    assert msn.validate(_item(frame=mavlink.MAV_FRAME_LOCAL_NED)) == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    assert msn.validate(_item(x=int(95e7))) == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert msn.validate(_item(z=NAN)) == mavlink.MAV_MISSION_INVALID_PARAM7
    assert msn.validate(_item(p=(-1, 0, 0, 0))) == mavlink.MAV_MISSION_INVALID_PARAM1
    assert msn.validate(_item(cmd=msn.NAV_LAND, x=0, y=0, z=NAN)) == mavlink.MAV_MISSION_ACCEPTED
    assert msn.validate(_item(cmd=msn.DO_CHANGE_SPEED, frame=mavlink.MAV_FRAME_MISSION, p=(1, 3.0, -1, 0), z=NAN)) == 0


def test_mission_item_target():
    o = geo.Origin(47.397742, 8.545594, 488.0)
    lat, lon, _ = geo.to_global(o, 10.0, 5.0, 0.0)
    it = _item(x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=7.0)
    home = np.array([0.0, 0.0, -1.0])  # home 1 m above the origin
    assert msn.item_target_ned(it, o, home, np.zeros(3)) == pytest.approx([10.0, 5.0, -8.0], abs=0.02)
    amsl = _item(frame=mavlink.MAV_FRAME_GLOBAL_INT, x=it.x, y=it.y, z=500.0)
    assert msn.item_target_ned(amsl, o, home, np.zeros(3))[2] == pytest.approx(-12.0)
    here = np.array([1.0, 2.0, -3.0])
    assert msn.item_target_ned(_item(cmd=msn.NAV_LAND, x=0, y=0, z=NAN), o, home, here) == pytest.approx(here)
