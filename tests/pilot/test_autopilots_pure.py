"""The pilot's pure parts for flying real autopilots: the task frame turned with the vehicle's
heading, thrust scaled to the autopilot's hover thrust, parameter encodings, who is at the other
end, and ArduCopter's readiness and GUID_OPTIONS."""

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import S
from arsquad.sim.vehicle import load_vehicle
from bridge.pilot.ardupilot import CopterMode, decode_copter_mode, not_ready_reason, with_thrust_as_thrust
from bridge.pilot.identify import WHY_NO_MOTORS, autopilot_name, supported_controls
from bridge.pilot.link import PilotError
from bridge.pilot.setpoint import setpoint_message, thrust_scale
from bridge.pilot.telemetry import heading_aligned, param_value, yaw_enu_rad


def tilted_state(yaw_deg: float) -> np.ndarray:
    q = frames.quat_from_euler(0.2, -0.1, math.radians(yaw_deg))
    return dynamics.make_state(1, position_enu_m=[1.0, -0.5, 10.3], velocity_enu_m_s=[0.4, 0.2, -0.1],
                               quaternion_wxyz=q, body_rates_flu_rad_s=[0.3, -0.2, 0.1])  # fmt: skip


def test_heading_aligned_turns_the_vehicle_to_the_task_heading_about_the_target():
    pivot = np.array([0.0, 0.0, 10.0])
    s = tilted_state(137.0)
    a = heading_aligned(s, yaw_enu_rad(s), pivot)
    assert yaw_enu_rad(a) == pytest.approx(0.0, abs=1e-12)
    # roll and pitch (body quantities) are kept, as are the body rates
    np.testing.assert_allclose(frames.euler_from_quat(a[0, S.QUAT])[:2], [0.2, -0.1], atol=1e-12)
    np.testing.assert_array_equal(a[0, S.RATES], s[0, S.RATES])
    # distance to the target, height and speed are kept; the horizontal offset turned by -137 deg
    np.testing.assert_allclose(np.linalg.norm(a[0, S.POS] - pivot), np.linalg.norm(s[0, S.POS] - pivot))
    assert a[0, 2] == s[0, 2] and a[0, 5] == s[0, 5]
    c, sn = math.cos(math.radians(-137.0)), math.sin(math.radians(-137.0))
    np.testing.assert_allclose(a[0, 0:2], [c * 1.0 - sn * -0.5, sn * 1.0 + c * -0.5], atol=1e-12)
    # the identity where the vehicle already faces the task's heading
    np.testing.assert_allclose(heading_aligned(s, 0.0, pivot), s, atol=1e-15)


def test_the_turned_flight_is_the_same_flight():
    """The dynamics commute with a turn about the vertical: step-then-turn == turn-then-step."""
    params = load_vehicle("x500")
    s = tilted_state(60.0)
    command = np.array([[0.6, 0.4, -0.3, 0.2]])
    offset = math.radians(60.0)
    pivot = [0.0, 0.0, 10.0]
    stepped_then_turned = heading_aligned(dynamics.step(s, command, params, "ctbr", n_steps=20), offset, pivot)
    turned_then_stepped = dynamics.step(heading_aligned(s, offset, pivot), command, params, "ctbr", n_steps=20)
    np.testing.assert_allclose(stepped_then_turned, turned_then_stepped, atol=1e-9)


def test_thrust_scale_is_the_ratio_of_hover_thrusts():
    assert thrust_scale(None, 0.574) == 1.0  # the autopilot does not say
    assert thrust_scale(0.5740004, 0.574) == 1.0  # one vehicle, its parameter rounded
    assert thrust_scale(0.5, 0.574) == pytest.approx(0.5 / 0.574)
    with pytest.raises(PilotError, match="not in"):
        thrust_scale(1.2, 0.574)


def test_setpoint_thrust_scaled_and_kept_within_range():
    params = load_vehicle("x500")
    hover = np.array([2 * params.hover_collective_thrust - 1, 0.5, 0.0, 0.0])
    msg = setpoint_message(hover, "ctbr", params, 1000, 1, 1, thrust_scale=0.5 / params.hover_collective_thrust)
    assert msg.thrust == pytest.approx(0.5)
    assert msg.type_mask == 128 and msg.body_roll_rate == pytest.approx(0.5 * params.rate_controller.max_rate_rad_s[0])
    full = setpoint_message(np.array([1.0, 0, 0, 0]), "ctbr", params, 1000, 1, 1, thrust_scale=1.5)
    assert full.thrust == 1.0


def test_integer_parameters_bytewise_or_cast():
    bytewise = struct.unpack("<f", struct.pack("<i", 8))[0]
    px4 = mavlink.MAVLink_param_value_message(b"GUID_OPTIONS", bytewise, mavlink.MAV_PARAM_TYPE_INT32, 1, 0)
    ardupilot = mavlink.MAVLink_param_value_message(b"GUID_OPTIONS", 8.0, mavlink.MAV_PARAM_TYPE_INT32, 1, 0)
    assert param_value(px4) == 8.0
    assert param_value(ardupilot, bytewise=False) == 8.0
    real = mavlink.MAVLink_param_value_message(b"MOT_THST_HOVER", 0.39, mavlink.MAV_PARAM_TYPE_REAL32, 1, 0)
    assert param_value(real, bytewise=False) == pytest.approx(0.39)


def heartbeat(autopilot: int):
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 0, 3)


def test_who_is_at_the_other_end():
    assert autopilot_name(heartbeat(mavlink.MAV_AUTOPILOT_PX4), None) == "PX4"
    assert autopilot_name(heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), None) == "ArduCopter"
    assert autopilot_name(heartbeat(mavlink.MAV_AUTOPILOT_GENERIC), None) == "autopilot 0"
    assert supported_controls(None) == ("ctbr",)
    assert "ArduCopter" in WHY_NO_MOTORS and "PX4" in WHY_NO_MOTORS


def test_copter_modes_decode_from_custom_mode():
    assert decode_copter_mode(4) is CopterMode.GUIDED and CopterMode.GUIDED.label == "GUIDED"
    assert decode_copter_mode(9) is CopterMode.LAND
    assert decode_copter_mode(250) is None


def test_arducopter_readiness_needs_gps_ekf_and_prearm():
    gps = mavlink.MAVLink_gps_raw_int_message(0, 3, 0, 0, 0, 0, 0, 0, 0, 10)
    no_fix = mavlink.MAVLink_gps_raw_int_message(0, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    ekf_ok = apm.MAVLink_ekf_status_report_message(apm.EKF_PRED_POS_HORIZ_ABS | apm.EKF_ATTITUDE, 0, 0, 0, 0, 0)
    ekf_const = apm.MAVLink_ekf_status_report_message(apm.EKF_PRED_POS_HORIZ_ABS | apm.EKF_CONST_POS_MODE, 0, 0, 0, 0, 0)
    ekf_none = apm.MAVLink_ekf_status_report_message(apm.EKF_ATTITUDE, 0, 0, 0, 0, 0)
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    healthy = mavlink.MAVLink_sys_status_message(prearm, prearm, prearm, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0)
    unhealthy = mavlink.MAVLink_sys_status_message(prearm, prearm, 0, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0)
    assert not_ready_reason(gps, ekf_ok, healthy) is None
    assert not_ready_reason(None, ekf_ok, healthy) == "no 3D GPS fix"
    assert not_ready_reason(no_fix, ekf_ok, healthy) == "no 3D GPS fix"
    assert "EKF" in not_ready_reason(gps, ekf_const, healthy)
    assert "EKF" in not_ready_reason(gps, ekf_none, healthy)
    assert "EKF" in not_ready_reason(gps, None, healthy)
    assert not_ready_reason(gps, ekf_ok, unhealthy) == "pre-arm checks not passed"


def test_guid_options_bit_3_set_others_kept():
    assert with_thrust_as_thrust(0) == 8
    assert with_thrust_as_thrust(8) == 8
    assert with_thrust_as_thrust(0b10101) == 0b11101


def test_yaw_mode_is_checked_and_auto_holds_on_real_autopilots():
    from arsquad.ars.policy import load
    from arsquad.tasks.config import load_task
    from bridge.pilot.pilot import Pilot, PilotConfig
    from tests.pilot.sim_helpers import ROOT

    policy = load(ROOT / "policies" / "hover-x500-ctbr.yaml")
    params, task = load_vehicle("x500"), load_task("hover")
    with pytest.raises(PilotError, match="yaw must be"):
        Pilot(policy, params, task, PilotConfig(yaw="spin"))
    pilot = Pilot(policy, params, task, PilotConfig())
    for autopilot, holds in (("PX4", True), ("ArduCopter", True), ("arsquad sim", False)):
        pilot.autopilot = autopilot
        assert pilot.yaw_hold is holds
    assert Pilot(policy, params, task, PilotConfig(yaw="hold")).yaw_hold


def test_velocity_position_flies_the_slope_of_the_positions_once_the_policy_has_control():
    """--velocity position: under the policy the state's velocity is the slope of the recent
    LOCAL_POSITION_NED positions, not the message's own (biased) velocity; before it, the
    message's; a bad value is refused by name."""
    from types import SimpleNamespace

    from arsquad.ars.policy import load
    from arsquad.sim.layout import S
    from arsquad.tasks.config import load_task
    from bridge.pilot.pilot import Pilot, PilotConfig
    from tests.pilot.sim_helpers import ROOT

    policy = load(ROOT / "policies" / "hover-x500-ctbr.yaml")
    params, task = load_vehicle("x500"), load_task("hover")
    with pytest.raises(PilotError, match="velocity must be"):
        Pilot(policy, params, task, PilotConfig(velocity="guess"))
    pilot = Pilot(policy, params, task, PilotConfig(velocity="position"))
    pilot.link = SimpleNamespace(latest={})
    aq = mavlink.MAVLink_attitude_quaternion_message(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4)
    true_ned = np.array([0.4, -0.2, -0.1])  # m/s; the message claims +0.5 m/s east more
    for i in range(8):
        t_ms = 1000 + 20 * i
        p = np.array([1.0, 2.0, -10.0]) + true_ned * (t_ms - 1000) / 1000.0
        lpn = mavlink.MAVLink_local_position_ned_message(t_ms, *p, *(true_ned + [0.0, 0.5, 0.0]))
        pilot.link.latest = {"LOCAL_POSITION_NED": lpn, "ATTITUDE_QUATERNION": aq}
        if i == 4:
            before = pilot.state()  # still in the takeoff: the message's velocity (ENU: east first)
            np.testing.assert_allclose(before[0, S.VEL], [0.5 - 0.2, 0.4, 0.1], atol=1e-12)
            pilot.heading_offset_rad = 0.0  # the policy has control from here
        else:
            s = pilot.state()
    np.testing.assert_allclose(s[0, S.VEL], [-0.2, 0.4, 0.1], atol=1e-9)  # the slope, in ENU
