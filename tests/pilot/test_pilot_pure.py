"""The pilot's pure parts, checked against the vehicle's own encoders and decoders."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.control import action_to_command
from arsquad.sim.layout import C, S
from arsquad.sim.vehicle import load_vehicle
from bridge import messages
from bridge.autopilot import setpoints
from bridge.pilot.identify import is_arsquad_autopilot, supported_controls
from bridge.pilot.link import PilotError, pymavlink_url
from bridge.pilot.safety import SafetyLimits, safety_trip, tilt_and_rate_deg
from bridge.pilot.setpoint import checked_action, setpoint_message
from bridge.pilot.telemetry import param_value, state_from_telemetry


def wire(msg, src=(1, 1)):
    """Pack as MAVLink 2 and decode with pymavlink's own parser."""
    mav = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return mavlink.MAVLink(None).parse_char(msg.pack(mav))


@pytest.mark.parametrize(
    "url,expected",
    [
        ("udpin://0.0.0.0:14540", "udpin:0.0.0.0:14540"),
        ("udp://:14540", "udpin:0.0.0.0:14540"),
        ("udpin:127.0.0.1:14540", "udpin:127.0.0.1:14540"),
        ("tcp://127.0.0.1:5760", "tcp:127.0.0.1:5760"),
        ("udpout://10.0.0.2:14550", "udpout:10.0.0.2:14550"),
    ],
)
def test_connection_urls(url, expected):
    assert pymavlink_url(url) == expected


@pytest.mark.parametrize("bad", ["serial", "http://x:1", "udpin://host", "udpin:14540"])
def test_bad_connection_urls_are_clear_errors(bad):
    with pytest.raises(PilotError, match="bad connection URL"):
        pymavlink_url(bad)


def test_telemetry_round_trip_through_the_vehicles_encoders():
    """The vehicle encodes its truth in NED/FRD; the pilot decodes back to ENU/FLU (float32)."""
    x500 = load_vehicle("x500")
    rng = np.random.default_rng(0)
    q = frames.quat_from_euler(0.3, -0.2, 2.0)
    s = dynamics.make_state(1, (1.5, -2.0, 12.0), (0.3, -0.1, 0.7), q, (0.2, -0.4, 0.9), rng.uniform(300, 900, 4))
    truth = messages.truth_ned_frd(1_234_000, s[0], np.zeros(3), 9.81, x500.max_rotor_speed_rad_s)
    lpn = wire(messages.local_position_ned(truth))
    aq = wire(messages.attitude_quaternion(truth))
    act = wire(messages.actuator_output_status(truth))
    back = state_from_telemetry(lpn, aq, act, x500.max_rotor_speed_rad_s)
    np.testing.assert_allclose(back[0, S.POS], s[0, S.POS], atol=1e-5)
    np.testing.assert_allclose(back[0, S.VEL], s[0, S.VEL], atol=1e-6)
    np.testing.assert_allclose(frames.quat_canonical(back[0, S.QUAT]), frames.quat_canonical(s[0, S.QUAT]), atol=1e-6)
    np.testing.assert_allclose(back[0, S.RATES], s[0, S.RATES], atol=1e-6)
    np.testing.assert_allclose(back[0, S.ROTORS], s[0, S.ROTORS], rtol=1e-6)
    # PX4 and ArduCopter send no rotor speeds: unknown (NaN), never a made-up zero
    unknown = state_from_telemetry(lpn, aq)
    assert np.isnan(unknown[0, S.ROTORS]).all()
    np.testing.assert_array_equal(unknown[0, S.POS], back[0, S.POS])


@pytest.mark.parametrize("control", ["ctbr", "motors"])
def test_setpoints_decode_to_the_same_command_on_the_vehicle(control):
    """The pilot encodes an action; the vehicle's decoder gives the command pure sim would use."""
    x500 = load_vehicle("x500")
    action = np.array([0.3, -0.2, 0.5, -0.7])
    msg = wire(setpoint_message(action, control, x500, 5000, 1, 1), src=(245, 191))
    expected = action_to_command(action[None], x500, control)[0]
    if control == "ctbr":
        assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg.type_mask == 128
        np.testing.assert_allclose([msg.body_roll_rate, -msg.body_pitch_rate, -msg.body_yaw_rate],
                                   expected[C.RATES], rtol=1e-6)  # FRD on the wire  # fmt: skip
        sp = setpoints.decode_attitude_target(msg, last_thrust=0.0)
        assert sp.kind == "rates"
        np.testing.assert_allclose(sp.rates_flu_rad_s, expected[C.RATES], rtol=1e-6)
        assert sp.thrust == pytest.approx(expected[C.THRUST], rel=1e-6)
    else:
        assert msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET" and msg.group_mlx == 0
        assert list(msg.controls[4:]) == [0.0] * 4
        sp = setpoints.decode_actuator_control_target(msg)
        assert sp.kind == "motors"
        np.testing.assert_allclose(sp.motors, expected[C.MOTORS], rtol=1e-6)


def test_autopilot_identification_and_control_levels():
    ours = wire(messages.autopilot_version(1))
    assert is_arsquad_autopilot(ours) and supported_controls(ours) == ("ctbr", "motors")
    px4 = mavlink.MAVLink_autopilot_version_message(0, 0, 0, 0, 0, list(b"a1b2c3d4"), [0] * 8, [0] * 8,
                                                    0x26AC, 0x0011, 0, [0] * 18)  # fmt: skip
    assert not is_arsquad_autopilot(wire(px4)) and supported_controls(wire(px4)) == ("ctbr",)
    assert supported_controls(None) == ("ctbr",)


def test_int32_parameters_are_decoded_bytewise():
    import struct

    raw = struct.unpack("<f", struct.pack("<i", 1))[0]
    msg = wire(mavlink.MAVLink_param_value_message(b"SIM_LOCKSTEP", raw, mavlink.MAV_PARAM_TYPE_INT32, 10, 3))
    assert param_value(msg) == 1.0
    msg = wire(mavlink.MAVLink_param_value_message(b"MPC_XY_VEL_MAX", 12.0, mavlink.MAV_PARAM_TYPE_REAL32, 10, 4))
    assert param_value(msg) == 12.0


def test_safety_limits():
    lim = SafetyLimits(geofence_min_enu_m=(-5, -5, 1), geofence_max_enu_m=(5, 5, 20), max_tilt_deg=30, max_speed_m_s=3)
    ok = dynamics.make_state(1, (0, 0, 10))
    assert safety_trip(ok, lim) is None
    assert "geofence" in safety_trip(dynamics.make_state(1, (6, 0, 10)), lim)
    assert "geofence" in safety_trip(dynamics.make_state(1, (0, 0, 0.5)), lim)
    tilted = dynamics.make_state(1, (0, 0, 10), quaternion_wxyz=frames.quat_from_euler(0.0, np.radians(40), 0.0))
    assert "tilt" in safety_trip(tilted, lim)
    assert "speed" in safety_trip(dynamics.make_state(1, (0, 0, 10), (3, 1, 0)), lim)


def _tilt_deg(q):
    return np.degrees(np.arccos(np.clip(1 - 2 * (q[1] ** 2 + q[2] ** 2), -1, 1)))


def test_tilt_rate_is_the_tilts_derivative_under_body_rates():
    """Against a finite difference: the attitude turned for 1 us by the body rates (q (x)
    exp(w dt / 2), in the body frame), at random attitudes and rates."""
    rng = np.random.default_rng(5)
    dt = 1e-6
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w_flu = rng.normal(scale=3.0, size=3)
        half = 0.5 * dt * w_flu
        turn = np.array([np.cos(np.linalg.norm(half)), *np.sinc(np.linalg.norm(half) / np.pi) * half])
        a, b = q, turn
        q_next = np.array([a[0] * b[0] - a[1:] @ b[1:], *(a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:]))])
        tilt, rate = tilt_and_rate_deg(q, w_flu)
        assert tilt == pytest.approx(_tilt_deg(q), abs=1e-9)
        if 1.0 < tilt < 179.0:
            assert rate == pytest.approx((_tilt_deg(q_next) - _tilt_deg(q)) / dt, rel=1e-3, abs=1e-2)
    level = tilt_and_rate_deg(np.array([1.0, 0, 0, 0]), np.array([0.3, -0.4, 2.0]))
    assert level == (0.0, pytest.approx(np.degrees(0.5)))  # from level, every roll/pitch rate tilts


def test_a_tilt_rising_fast_trips_before_the_limit_a_recovering_one_does_not():
    lim = SafetyLimits(max_tilt_deg=60.0, tilt_lookahead_s=0.1)
    pitched = frames.quat_from_euler(0.0, np.radians(40), 0.0)  # pitched 40 deg

    def state(pitch_rate_rad_s):
        return dynamics.make_state(1, (0, 0, 10), quaternion_wxyz=pitched, body_rates_flu_rad_s=(0, pitch_rate_rad_s, 0))

    _, rate = tilt_and_rate_deg(pitched, np.array([0.0, 1.0, 0.0]))
    sign = np.sign(rate)  # the pitch rate's sign that tilts further
    reason = safety_trip(state(sign * np.radians(300)), lim)  # 40 + 30 deg in 0.1 s
    assert reason is not None and "rising at 300 deg/s" in reason and "70.0 deg in 0.1 s" in reason
    assert safety_trip(state(-sign * np.radians(300)), lim) is None  # coming back
    assert safety_trip(state(sign * np.radians(150)), lim) is None  # 55 deg in 0.1 s: inside
    assert safety_trip(state(sign * np.radians(300)), SafetyLimits(max_tilt_deg=60.0, tilt_lookahead_s=0.0)) is None
    steady = dynamics.make_state(1, (0, 0, 10), quaternion_wxyz=frames.quat_from_euler(0.0, np.radians(59), 0.0))
    assert safety_trip(steady, lim) is None


@pytest.mark.parametrize("bad", [[np.nan, 0, 0, 0], [0, 1.5, 0, 0], [0, 0, np.inf, 0], [0, 0, 0]])
def test_non_finite_or_out_of_range_actions_are_never_sent(bad):
    with pytest.raises(PilotError, match="not sent"):
        checked_action(np.array(bad, dtype=float))
