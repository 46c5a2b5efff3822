"""telemetry.position_velocity_ned: the velocity the recent positions show (least-squares slope),
and state_from_telemetry taking it in place of LOCAL_POSITION_NED's own velocity."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import frames
from arsquad.sim.layout import S
from bridge.pilot.telemetry import MIN_POSITION_SAMPLES, position_velocity_ned, state_from_telemetry


def test_constant_velocity_is_recovered_exactly_whatever_the_sample_times():
    v = np.array([0.7, -0.3, 0.25])
    t_ms = np.array([1000, 1018, 1041, 1060, 1079, 1101])  # PX4's 4 ms ticks: uneven 20 ms steps
    p = np.array([2.0, -1.0, -10.0]) + np.outer((t_ms - 1000) / 1000.0, v)
    np.testing.assert_allclose(position_velocity_ned(t_ms, p), v, atol=1e-12)
    order = np.random.default_rng(3).permutation(len(t_ms))  # arrival order does not matter
    np.testing.assert_allclose(position_velocity_ned(t_ms[order], p[order]), v, atol=1e-12)


def test_only_the_span_before_the_newest_sample_counts():
    """An older segment moving at another velocity is outside the window and changes nothing."""
    t_old = np.arange(0, 500, 20)
    t_new = np.arange(500, 620, 20)
    p_old = np.outer(t_old / 1000.0, [5.0, 0.0, 0.0])
    p_new = p_old[-1] + np.outer((t_new - t_old[-1]) / 1000.0, [-1.0, 2.0, 0.0])
    t, p = np.concatenate([t_old, t_new]), np.vstack([p_old, p_new])
    np.testing.assert_allclose(position_velocity_ned(t, p, span_s=0.1), [-1.0, 2.0, 0.0], atol=1e-12)
    # with a longer window the old segment pulls the slope towards its own 5 m/s
    assert position_velocity_ned(t, p, span_s=0.4)[0] > 0.0


def test_least_squares_slope_of_noisy_positions_matches_numpy_polyfit():
    rng = np.random.default_rng(7)
    t_ms = np.arange(0, 120, 20)
    p = rng.normal(0.0, 0.05, (len(t_ms), 3))
    expected = [np.polyfit(t_ms / 1000.0, p[:, i], 1)[0] for i in range(3)]
    np.testing.assert_allclose(position_velocity_ned(t_ms, p, span_s=0.1), expected, rtol=1e-10)


def test_repeated_time_stamps_count_once_and_too_few_samples_give_none():
    t_ms = np.array([0, 20, 20, 20])  # the same LOCAL_POSITION_NED read three times
    p = np.array([[0.0, 0, 0], [0.02, 0, 0], [0.02, 0, 0], [0.02, 0, 0]])
    assert MIN_POSITION_SAMPLES == 3
    assert position_velocity_ned(t_ms, p) is None
    assert position_velocity_ned([], np.zeros((0, 3))) is None
    np.testing.assert_allclose(position_velocity_ned([0, 20, 40], [[0, 0, 0], [0.02, 0, 0], [0.04, 0, 0]]), [1.0, 0, 0])


@pytest.mark.parametrize(
    "args", [([0, 20, 40], np.zeros((3, 2))), ([[0, 20]], np.zeros((2, 3))), ([0, 20, 40], np.zeros((2, 3)))]
)
def test_bad_shapes_are_clear_errors(args):
    with pytest.raises(ValueError, match="need n times and"):
        position_velocity_ned(*args)


def test_bad_span_is_a_clear_error():
    with pytest.raises(ValueError, match="span_s must be > 0"):
        position_velocity_ned([0, 20, 40], np.zeros((3, 3)), span_s=0.0)


def test_state_takes_the_given_velocity_in_place_of_the_messages():
    lpn = mavlink.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -10.0, 0.5, 0.4, -0.3)
    q_ned_frd = frames.quat_from_euler(0.0, 0.0, 0.3)
    aq = mavlink.MAVLink_attitude_quaternion_message(1000, *q_ned_frd, 0.0, 0.0, 0.0, [0, 0, 0, 0])
    own = state_from_telemetry(lpn, aq)
    np.testing.assert_allclose(own[0, S.VEL], frames.ned_to_enu(np.array([0.5, 0.4, -0.3])), rtol=1e-6)
    given = state_from_telemetry(lpn, aq, velocity_ned_m_s=[0.1, -0.2, 0.05])
    np.testing.assert_allclose(given[0, S.VEL], frames.ned_to_enu(np.array([0.1, -0.2, 0.05])))
    np.testing.assert_array_equal(given[0, S.POS], own[0, S.POS])  # only the velocity changes
    np.testing.assert_array_equal(given[0, S.QUAT], own[0, S.QUAT])
    with pytest.raises(ValueError, match="3 components"):
        state_from_telemetry(lpn, aq, velocity_ned_m_s=[0.1, 0.2])
