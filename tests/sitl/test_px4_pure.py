"""PX4 SITL bridge, pure parts: sensor model against the truth, motor order, airframes, messages."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import S
from arsquad.sim.vehicle import load_vehicle
from bridge import geo
from bridge.messages import EARTH_FIELD_NED_GAUSS, truth_ned_frd
from bridge.sitl import px4_airframe as af
from bridge.sitl import px4_messages as pm
from bridge.sitl.px4_sensors import SensorNoise, gps_fix, imu_baro
from bridge.sitl.px4_server import GPS_EVERY, MAG_BARO_EVERY, STEP_US, Px4Sim

ORIGIN = geo.Origin(47.397742, 8.545594, 488.0)
QUIET = SensorNoise().scaled(0.0)
X500 = load_vehicle("x500")


def _truth(q_ned_frd=(1.0, 0, 0, 0), p_enu=(0.0, 0.0, 0.0), rates_flu=(0.0, 0.0, 0.0), accel_enu=(0.0, 0.0, 0.0)):
    s = dynamics.make_state(1, position_enu_m=p_enu, quaternion_wxyz=frames.quat_ned_frd_to_enu_flu(np.asarray(q_ned_frd)),
                            body_rates_flu_rad_s=rates_flu)  # fmt: skip
    return truth_ned_frd(4000, s[0], np.asarray(accel_enu), 9.81, 1000.0)


def _rng(seed=0):
    return np.random.default_rng(seed)


# ---- sensors ----------------------------------------------------------------------------------
def test_at_rest_level_the_accelerometer_reads_one_g_up_and_the_gyro_zero():
    r = imu_baro(_truth(), ORIGIN, QUIET, _rng())
    np.testing.assert_allclose(r.accel_frd_m_s2, [0.0, 0.0, -9.81], atol=1e-12)
    np.testing.assert_allclose(r.gyro_frd_rad_s, 0.0, atol=1e-12)
    np.testing.assert_allclose(r.mag_frd_gauss, EARTH_FIELD_NED_GAUSS, atol=1e-12)  # facing north, level: body = NED


def test_the_magnetometer_reads_the_field_rotated_into_the_body():
    fn, fe, fd = EARTH_FIELD_NED_GAUSS
    yaw = math.radians(90.0)  # facing east: body x = east, body y = south
    r = imu_baro(_truth(frames.quat_from_euler(0.0, 0.0, yaw)), ORIGIN, QUIET, _rng())
    np.testing.assert_allclose(r.mag_frd_gauss, [fe, -fn, fd], atol=1e-12)
    roll = math.radians(90.0)  # right wing down: body y = down, body z = west
    r = imu_baro(_truth(frames.quat_from_euler(roll, 0.0, 0.0)), ORIGIN, QUIET, _rng())
    np.testing.assert_allclose(r.mag_frd_gauss, [fn, fd, -fe], atol=1e-12)
    np.testing.assert_allclose(r.accel_frd_m_s2, [0.0, -9.81, 0.0], atol=1e-12)  # gravity's reaction along -y


def test_body_rates_are_reported_in_frd():
    r = imu_baro(_truth(rates_flu=(0.1, 0.2, 0.3)), ORIGIN, QUIET, _rng())
    np.testing.assert_allclose(r.gyro_frd_rad_s, [0.1, -0.2, -0.3])


@pytest.mark.parametrize("height_m", [0.0, 150.0, 1000.0])
def test_the_barometer_follows_the_standard_atmosphere(height_m):
    r = imu_baro(_truth(p_enu=(3.0, -2.0, height_m)), ORIGIN, QUIET, _rng())
    alt = ORIGIN.alt_amsl_m + height_m
    assert r.abs_pressure_hpa == pytest.approx(1013.25 * (1 - 2.25577e-5 * alt) ** 5.25588, rel=1e-12)
    assert r.pressure_alt_m == pytest.approx(alt, abs=1e-6)
    assert r.temperature_c == pytest.approx(15.0 - 0.0065 * alt)


def test_gps_is_the_true_position_through_geo():
    fix = gps_fix(_truth(p_enu=(30.0, 40.0, 12.0)), ORIGIN, QUIET, _rng())  # 30 m east, 40 m north
    north, east, down = geo.to_local(ORIGIN, fix.lat_deg, fix.lon_deg, fix.alt_amsl_m)
    assert (north, east, down) == pytest.approx((40.0, 30.0, -12.0), abs=1e-6)


def test_noise_has_the_stated_sigma_and_a_seed_reproduces_it():
    noise = SensorNoise()
    t = _truth()
    first = imu_baro(t, ORIGIN, noise, _rng(7))
    rng = _rng(1)
    reads = [imu_baro(t, ORIGIN, noise, rng) for _ in range(20000)]
    accel = np.array([r.accel_frd_m_s2 for r in reads]) - [0.0, 0.0, -9.81]
    gyro = np.array([r.gyro_frd_rad_s for r in reads])
    mag = np.array([r.mag_frd_gauss for r in reads]) - EARTH_FIELD_NED_GAUSS
    baro = np.array([r.abs_pressure_hpa for r in reads]) - imu_baro(t, ORIGIN, QUIET, rng).abs_pressure_hpa
    for err, sigma in ((accel, noise.accel_m_s2), (gyro, noise.gyro_rad_s), (mag, noise.mag_gauss), (baro, noise.baro_hpa)):
        np.testing.assert_allclose(err.std(axis=0), sigma, rtol=0.03)
        np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=4 * sigma / math.sqrt(len(err)))
    again = imu_baro(t, ORIGIN, noise, _rng(7))
    np.testing.assert_array_equal(again.accel_frd_m_s2, first.accel_frd_m_s2)
    assert not np.array_equal(imu_baro(t, ORIGIN, noise, _rng(8)).accel_frd_m_s2, first.accel_frd_m_s2)


def test_noise_sigmas_must_be_non_negative():
    with pytest.raises(ValueError, match="gyro_rad_s"):
        SensorNoise(gyro_rad_s=-1.0)


# ---- motor order ------------------------------------------------------------------------------
# airframe 10016 (none_iris): PX4's quad-x order, positions FRD, KM > 0 counter-clockwise
IRIS_ROTORS_FRD = [(0.1515, 0.245), (-0.1515, -0.1875), (0.1515, -0.245), (-0.1515, 0.1875)]
IRIS_KM = [0.05, 0.05, -0.05, -0.05]


def _rates_frd_after_motor_kick(vehicle, mmap, motor):
    """FRD body rates after 10 ms with PX4 motor `motor` 0.1 above hover and the rest at hover."""
    controls = [vehicle.hover_motor_command] * 4
    controls[motor] += 0.1
    cmd = mmap.motor_commands(controls)[None, :]
    s = dynamics.hover_state(vehicle)
    s = dynamics.step(s, cmd, vehicle, "motors", 0.001, 10)
    return frames.flu_to_frd(s[0, S.RATES])


@pytest.mark.parametrize("order", [[0, 1, 2, 3], [2, 0, 3, 1], [3, 2, 1, 0]])
def test_px4_motor_i_drives_the_rotor_at_ca_rotor_i(order):
    rotors = [IRIS_ROTORS_FRD[i] for i in order]
    km = [IRIS_KM[i] for i in order]
    mmap = af.motor_map(X500, rotors, km)
    for motor, ((px, py), k) in enumerate(zip(rotors, km)):
        roll, pitch, yaw = _rates_frd_after_motor_kick(X500, mmap, motor)
        # more thrust at (px, py) (FRD, thrust along -z): torque (-py T, px T, KM T)
        assert np.sign(roll) == -np.sign(py) and np.sign(pitch) == np.sign(px) and np.sign(yaw) == np.sign(k)


def test_the_plus_frame_maps_by_arm_direction():
    udacity = load_vehicle("udacity")
    mmap = af.vehicle_motor_map(udacity)
    assert mmap.vehicle_rotor == (0, 1, 2, 3)
    front, rear, left, right = (0.4, 0.0), (-0.4, 0.0), (0.0, -0.4), (0.0, 0.4)  # FRD
    mmap = af.motor_map(udacity, [right, left, front, rear], [-0.0066, -0.0066, 0.0066, 0.0066])
    assert mmap.vehicle_rotor == (3, 2, 0, 1)


def test_a_rotor_spinning_the_wrong_way_or_off_any_arm_is_an_error():
    with pytest.raises(ValueError, match="spins the other way"):
        af.motor_map(X500, IRIS_ROTORS_FRD, [-k for k in IRIS_KM])
    with pytest.raises(ValueError, match="no vehicle rotor on its arm"):
        af.motor_map(X500, [(0.2, 0.0), (-0.2, 0.0), (0.0, 0.2), (0.0, -0.2)], IRIS_KM)


def test_motor_commands_clip_and_treat_nan_as_off():
    mmap = af.MotorMap((1, 0, 3, 2))
    np.testing.assert_array_equal(mmap.motor_commands([0.2, float("nan"), 1.5, -0.1] + [0.0] * 12), [0.0, 0.2, 0.0, 1.0])


# ---- airframes --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", af.shipped_vehicle_names())
def test_shipped_airframes_are_the_generator_output(name):
    vehicle = load_vehicle(name)
    shipped = af.AIRFRAMES_DIR / af.airframe_file_name(vehicle)
    assert shipped.read_text() == af.airframe_text(vehicle, f"arsquad/configs/vehicles/{name}.yaml"), (
        "regenerate with python -m bridge.sitl.px4_airframe --write"
    )


@pytest.mark.parametrize("name", ["x500", "udacity", "crazyflie"])
def test_airframe_hover_thrust_and_rate_gains_match_the_vehicle(name):
    v = load_vehicle(name)
    values = {k: val for k, val, _ in af.airframe_params(v)}
    alloc = af.allocation(v)
    # PX4's hover: every motor at thrust MPC_THR_HOVER of its maximum, which with THR_MDL_FAC 1
    # is the motor command sqrt(MPC_THR_HOVER): our hover command, carrying the weight
    per_motor = alloc.mix @ [0.0, 0.0, 0.0, values["MPC_THR_HOVER"]]
    np.testing.assert_allclose(per_motor, values["MPC_THR_HOVER"])
    assert values["THR_MDL_FAC"] == 1.0
    assert math.sqrt(values["MPC_THR_HOVER"]) == pytest.approx(v.hover_motor_command)
    assert 4 * values["MPC_THR_HOVER"] * alloc.max_thrust_n == pytest.approx(v.weight_n)
    # one unit of normalised torque, mixed and pushed through the vehicle's own allocation
    # (FLU), is the torque `allocation` says; so PX4's rate P makes the vehicle's angular acceleration
    for axis, rate in enumerate(("ROLLRATE", "PITCHRATE", "YAWRATE")):
        thrusts = alloc.max_thrust_n * alloc.mix[:, axis]
        torque_frd = frames.flu_to_frd(v.allocation_matrix[1:] @ thrusts)
        expected = np.zeros(3)
        expected[axis] = alloc.torque_per_unit_n_m[axis]
        np.testing.assert_allclose(torque_frd, expected, atol=1e-9 * alloc.max_thrust_n)
        accel_per_rate_error = values[f"MC_{rate}_P"] * alloc.torque_per_unit_n_m[axis] / v.inertia_kg_m2[axis]
        assert accel_per_rate_error == pytest.approx(v.rate_controller.p_per_s[axis])
    # rotors listed in the vehicle's order: the generated airframe's motor map is the identity
    assert af.vehicle_motor_map(v).vehicle_rotor == (0, 1, 2, 3)


def test_airframe_text_sets_what_px4_needs():
    text = af.airframe_text(X500)
    for line in ("param set-default CA_ROTOR_COUNT 4", "param set-default PWM_MAIN_FUNC1 101", "param set-default COM_RCL_EXCEPT 4",
                 "param set-default NAV_DLL_ACT 0", "param set-default EKF2_MULTI_IMU 3", ". ${R}etc/init.d/rc.mc_defaults"):  # fmt: skip
        assert line in text
    assert "." not in af.airframe_file_name(X500) and af.airframe_file_name(X500).startswith("22101_")


# ---- messages ---------------------------------------------------------------------------------
def _roundtrip(msg):
    packer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    (out,) = parser.parse_buffer(msg.pack(packer))
    return out


def test_hil_sensor_fields_and_update_bits():
    r = imu_baro(_truth(rates_flu=(0.1, 0.0, 0.0)), ORIGIN, QUIET, _rng())
    m = _roundtrip(pm.hil_sensor(r, mag=True, baro=True))
    assert m.get_type() == "HIL_SENSOR" and m.id == 0 and m.time_usec == 4000
    assert (m.xacc, m.yacc, m.zacc) == pytest.approx((0.0, 0.0, -9.81), abs=1e-6)
    assert (m.xgyro, m.ygyro, m.zgyro) == pytest.approx((0.1, 0.0, 0.0), abs=1e-7)
    assert (m.xmag, m.ymag, m.zmag) == pytest.approx(tuple(EARTH_FIELD_NED_GAUSS), abs=1e-7)
    assert m.abs_pressure == pytest.approx(r.abs_pressure_hpa, rel=1e-6) and m.pressure_alt == pytest.approx(488.0, abs=1e-3)
    assert m.fields_updated == 0b1101111111111
    assert _roundtrip(pm.hil_sensor(r, mag=False, baro=False)).fields_updated == 0b111111


def test_hil_gps_and_ground_truth_units():
    north = frames.quat_ned_frd_to_enu_flu(np.array([1.0, 0.0, 0.0, 0.0]))
    s = dynamics.make_state(1, position_enu_m=(0.0, 0.0, 10.0), velocity_enu_m_s=(1.0, 2.0, -0.5), quaternion_wxyz=north)
    t = truth_ned_frd(8000, s[0], np.zeros(3), 9.81, 1000.0)
    g = _roundtrip(pm.hil_gps(gps_fix(t, ORIGIN, QUIET, _rng()), utc_us=123))
    assert (g.fix_type, g.time_usec) == (3, 123)
    assert (g.lat, g.lon, g.alt) == (473_977_420, 85_455_940, 498_000)
    assert (g.vn, g.ve, g.vd, g.vel) == (200, 100, 50, 224)  # 2 m/s north, 1 east, 0.5 down
    assert g.cog == round(math.degrees(math.atan2(1.0, 2.0)) * 100)
    h = _roundtrip(pm.hil_state_quaternion(t, ORIGIN))
    assert list(h.attitude_quaternion) == pytest.approx([1.0, 0.0, 0.0, 0.0])  # level, facing north
    assert (h.vx, h.vy, h.vz, h.alt) == (200, 100, 50, 498_000)


# ---- the session core -------------------------------------------------------------------------
def test_px4_sim_sends_gps_mag_baro_at_their_rates_and_ground_truth_once_asked():
    sim = Px4Sim(X500, af.vehicle_motor_map(X500))
    kinds = []
    for step in range(50):
        if step == 10:
            ask = mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, 8000, 0, 0, 0, 0, 0)
            (ack,) = sim.receive(_roundtrip(ask))
            assert (ack.command, ack.result) == (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED)
        msgs = sim.outgoing()
        kinds.append([m.get_type() for m in msgs])
        assert msgs[0].get_type() == "HIL_SENSOR" and msgs[0].time_usec == STEP_US * (step + 1)
        assert (msgs[0].fields_updated & pm.MAG_FIELDS == pm.MAG_FIELDS) == (step % MAG_BARO_EVERY == 0)
        assert all(getattr(m, "time_usec", STEP_US * (step + 1)) == STEP_US * (step + 1) for m in msgs[1:] if m.get_type() != "HIL_GPS")
        sim.advance()
    assert [i for i, k in enumerate(kinds) if "HIL_GPS" in k] == list(range(0, 50, GPS_EVERY))
    assert [i for i, k in enumerate(kinds) if "HIL_STATE_QUATERNION" in k] == list(range(10, 50, 2))


def test_px4_sim_holds_px4s_motors_over_the_step():
    sim = Px4Sim(X500, af.vehicle_motor_map(X500))
    sim.outgoing()
    assert not sim.answered()
    u = X500.hover_motor_command * 1.2
    msg = mavlink.MAVLink_hil_actuator_controls_message(sim.t_us, [u] * 4 + [0.0] * 12, 129, 1)
    assert sim.receive(_roundtrip(msg)) == [] and sim.answered() and sim.armed
    for _ in range(250):  # 1 s
        sim.advance()
    # 1.44x hover thrust: climbs at 0.44 g, less the motor lag's and drag's share
    z = sim.position_enu_m[2]
    assert 0.6 * 0.5 * 0.44 * 9.81 < z < 0.5 * 0.44 * 9.81
