"""The autopilot's pure parts, without sockets: parameter encoding, setpoint decoding, the
position controller, the battery, missions (the shared encoders: tests/bridge/test_shared.py)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import C, S
from arsquad.sim.vehicle import load_vehicle
from bridge import geo
from bridge.autopilot import mission_server as msn
from bridge.autopilot import position_control as pc
from bridge.autopilot.battery import BatterySpec, BatteryState, electrical_power_w, step_battery
from bridge.autopilot.params import ParamStore, decode_value, default_specs, encode_value
from bridge.autopilot.setpoints import (
    BadSetpoint,
    decode_actuator_control_target,
    decode_attitude_target,
    decode_position_target_global,
    decode_position_target_local,
    yaw_ned_to_enu,
)

NAN = float("nan")
X500 = load_vehicle("x500")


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
