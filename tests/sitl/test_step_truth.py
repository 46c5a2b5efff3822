"""The lockstep servers' float path: StepTruth is Truth, NormalStream is the generator's own
sequence, and the sims' messages and replies are the reference path's (Truth, direct draws)."""

import math

import numpy as np
import pytest

from arsquad.sim import dynamics
from arsquad.sim.vehicle import load_vehicle
from bridge.messages import truth_ned_frd
from bridge.sitl import ardupilot as ap
from bridge.sitl import px4_messages as pm
from bridge.sitl.px4_airframe import vehicle_motor_map
from bridge.sitl.px4_sensors import NormalStream, gps_fix, imu_baro
from bridge.sitl.px4_server import GPS_EVERY, MAG_BARO_EVERY, Px4Sim
from bridge.sitl.step_truth import StepTruth

X500 = load_vehicle("x500")
PERMUTED = ("p_ned_m", "v_ned_m_s", "a_ned_m_s2", "rates_frd_rad_s", "q_ned_frd")  # sign flips and frames' own call
ROTATED = ("specific_force_frd_m_s2", "mag_frd_gauss")  # a 3x3 product, in floats


def _random_state(rng, still: bool):
    q = rng.normal(size=4)
    s = dynamics.make_state(1, position_enu_m=rng.normal(size=3) * 20, velocity_enu_m_s=rng.normal(size=3) * 3,
                            quaternion_wxyz=q / np.linalg.norm(q), body_rates_flu_rad_s=rng.normal(size=3))  # fmt: skip
    accel = rng.normal(size=3) * 5
    if still:
        s[0, 3:6] = 0.0
        s[0, 10:13] = 0.0
        accel[:] = 0.0
    return s, accel


def test_step_truth_is_truth():
    rng = np.random.default_rng(11)
    for k in range(500):
        s, accel = _random_state(rng, still=k % 5 == 0)
        ref = truth_ned_frd(4000 * k, s[0], accel, 9.81, 1000.0)
        got = StepTruth(4000 * k, s[0], tuple(accel.tolist()), 9.81)
        assert got.time_us == ref.time_us
        for name in PERMUTED:
            assert np.array_equal(np.array(getattr(got, name)), getattr(ref, name)), name
        for name in ROTATED:
            np.testing.assert_allclose(np.array(getattr(got, name)), getattr(ref, name), rtol=0, atol=1e-12, err_msg=name)


def test_step_truth_at_rest_level_reads_one_g_up_and_the_field():
    t = StepTruth(0, dynamics.make_state(1)[0], (0.0, 0.0, 0.0), 9.81)
    assert t.specific_force_frd_m_s2 == pytest.approx((0.0, 0.0, -9.81), abs=1e-12)
    assert t.q_ned_frd[0] >= 0.0 and abs(abs(t.q_ned_frd[0]) + abs(t.q_ned_frd[3]) - math.sqrt(2)) < 1e-12  # ENU->NED: yaw 90


@pytest.mark.parametrize("block", [1, 7, 4096])
def test_normal_stream_hands_out_the_generators_own_sequence(block):
    direct = np.random.default_rng(5)
    stream = NormalStream(np.random.default_rng(5), block=block)
    r = np.random.default_rng(0)
    for _ in range(300):
        k = int(r.choice([1, 6, 10, 13]))
        if r.random() < 0.5:
            assert stream.take(k) == direct.standard_normal(k).tolist()
        else:
            assert np.array_equal(stream.standard_normal(k), direct.standard_normal(k))


def test_normal_stream_block_must_be_positive():
    with pytest.raises(ValueError, match="block must be >= 1"):
        NormalStream(np.random.default_rng(0), block=0)


def test_px4_sim_sends_the_reference_sensors():
    """Px4Sim's messages (StepTruth, block draws) against the reference: truth() and the sensor
    functions drawing straight from a generator of the same seed, field by field."""
    sim = Px4Sim(X500, vehicle_motor_map(X500))
    sim.hil_state_interval_us = 5000
    rng = np.random.default_rng(sim.config.seed)
    cfg = sim.config
    u0 = X500.hover_motor_command
    for k in range(300):
        truth = sim.truth()  # the reference conversion of the same state
        fresh = k % MAG_BARO_EVERY == 0
        expected = [pm.hil_sensor(imu_baro(truth, cfg.origin, cfg.noise, rng), mag=fresh, baro=fresh)]
        if k % GPS_EVERY == 0:
            expected.append(pm.hil_gps(gps_fix(truth, cfg.origin, cfg.noise, rng), cfg.utc_start_us + sim.t_us))
        got = sim.outgoing()
        if any(m.get_type() == "HIL_STATE_QUATERNION" for m in got):
            expected.append(pm.hil_state_quaternion(truth, cfg.origin))
        assert [m.get_type() for m in got] == [m.get_type() for m in expected]
        for g, e in zip(got, expected):
            for name in e.fieldnames:
                a, b = getattr(g, name), getattr(e, name)
                assert np.allclose(a, b, rtol=1e-12, atol=1e-12) if isinstance(b, float) else a == b, (k, g.get_type(), name)
        sim.receive_controls(sim.t_us, [u0 * (1.05 + 0.02 * math.sin(0.1 * k + i)) for i in range(4)] + [0.0] * 12, True)
        sim.advance()
    assert sim.position_enu_m[2] > 0.1


def test_json_replies_are_the_reference_text():
    physics = ap.JsonPhysics(X500)
    u0 = X500.hover_motor_command
    for k in range(600):
        pwm = tuple(int(1000 + 1000 * u0 * (1.08 + 0.01 * math.sin(0.01 * k * (i + 1)))) for i in range(4)) + (0,) * 12
        reply = physics.answer(ap.ServoPacket(1200, k, pwm))
        assert reply == ap.encode_state_reply(physics.time_s, physics.truth())  # Truth, numpy arrays
    assert physics.state[0, 2] > 0.1
