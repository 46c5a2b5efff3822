"""The vehicle's state machine without sockets or wall clock: decoded MAVLink messages in,
simulated time stepped by hand, outbox inspected. Commands and ACKs, arming, every flight mode,
PX4's offboard rules and failsafe actions, auto-disarm, parameters changing behaviour, missions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import NAN, command, make_vehicle, run_sim, send, set_mode_params
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import S
from arsquad.sim.vehicle import load_vehicle
from bridge import geo
from bridge.modes import Mode, encode_custom_mode
from bridge.autopilot.commander import FAILSAFE_ACTIONS

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED = (
    mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED,
)  # fmt: skip
ARM, SET_MODE, TAKEOFF, LAND, RTL = (
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
)  # fmt: skip
RATES_ONLY = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
POS_YAW = 0b100111111000
VEL_YAW = 0b100111000111


def alt(veh) -> float:
    return float(veh.state[S.POS][2])


def hovering(name="x500", z=10.0, **config):
    """A vehicle in the air at rest, armed in AUTO.LOITER (as after a takeoff)."""
    v = load_vehicle(name)
    veh = make_vehicle(name, initial_state=dynamics.hover_state(v, position_enu_m=(0.0, 0.0, z))[0], **config)
    assert command(veh, ARM, 1)[0] == ACCEPTED
    return veh


def rates_sp(thrust, r=(0.0, 0.0, 0.0)):
    return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, RATES_ONLY, [1, 0, 0, 0], *r, thrust)


def pos_sp(n, e, d, yaw=NAN):
    return mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POS_YAW, n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0)


def vel_sp(vn, ve, vd):
    return mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VEL_YAW, 0, 0, 0, vn, ve, vd, 0, 0, 0, NAN, 0)


def into_offboard(veh, sp):
    """Start a setpoint stream (twice, 0.1 s apart) and switch to OFFBOARD."""
    send(veh, sp)
    run_sim(veh, 0.1)
    send(veh, sp)
    assert command(veh, SET_MODE, *set_mode_params(Mode.OFFBOARD))[0] == ACCEPTED
    assert veh.mode is Mode.OFFBOARD


def stream(veh, sp, seconds, rate_hz=20.0):
    """Send `sp` at rate_hz (simulated time) for `seconds`."""
    for _ in range(int(seconds * rate_hz)):
        send(veh, sp)
        run_sim(veh, 1.0 / rate_hz)


def param_set(veh, name, value, ptype=None):
    spec = veh.params.spec(name)
    from bridge.autopilot.params import MAV_TYPE_OF, encode_value

    ptype = MAV_TYPE_OF[spec.type] if ptype is None else ptype
    out = send(veh, mavlink.MAVLink_param_set_message(1, 1, name.encode(), encode_value(value, spec.type), ptype))
    return [m for m in out if m.get_type() == "PARAM_VALUE"]


# ---- identity and commands ----------------------------------------------------------------------
def test_boots_disarmed_in_hold_on_the_ground():
    veh = make_vehicle()
    hb = veh.telemetry.builders[mavlink.MAVLINK_MSG_ID_HEARTBEAT]()
    assert hb.custom_mode == encode_custom_mode(Mode.AUTO_LOITER) and hb.system_status == mavlink.MAV_STATE_STANDBY
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and veh.landed
    assert veh.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_every_command_gets_one_ack_addressed_to_its_sender():
    veh = make_vehicle()
    assert command(veh, 31010, src=(200, 191))[0] == UNSUPPORTED  # MAV_CMD_USER_1: not ours
    assert command(veh, mavlink.MAV_CMD_DO_REPOSITION, src=(7, 8))[0] == UNSUPPORTED
    assert command(veh, SET_MODE, NAN, 4, 3)[0] == DENIED
    assert command(veh, SET_MODE, 1, 9, 0)[0] == DENIED
    assert command(veh, ARM, 2.0)[0] == DENIED
    assert command(veh, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, NAN, 1000)[0] == DENIED
    assert command(veh, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -5)[0] == DENIED
    assert command(veh, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)[0] == DENIED
    assert command(veh, TAKEOFF, 0, 0, 0, NAN, NAN, NAN, math.inf)[0] == DENIED
    assert veh.bad_input["bad_command_param"] == 7  # each refusal counted


def test_commands_for_other_systems_are_dropped_without_ack():
    veh = make_vehicle(sysid=3)
    for target in ((1, 1), (3, 2)):
        out = send(veh, mavlink.MAVLink_command_long_message(*target, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
        assert out == [] and not veh.armed
    assert veh.bad_input["other_sysid"] == 1 and veh.bad_input["other_component"] == 1
    out = send(veh, mavlink.MAVLink_command_long_message(0, 0, ARM, 0, 1, 0, 0, 0, 0, 0, 0))  # broadcast
    assert [m.result for m in out if m.get_type() == "COMMAND_ACK"] == [ACCEPTED] and veh.armed


def test_command_int_with_global_position():
    veh = hovering()
    lat, lon, _ = geo.to_global(veh.origin, 6.0, -4.0, 0.0)
    out = send(veh, mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_GLOBAL_INT, LAND, 0, 0, 0, 0, 0, NAN,
                                                        int(round(lat * 1e7)), int(round(lon * 1e7)), NAN))  # fmt: skip
    assert [m.result for m in out if m.get_type() == "COMMAND_ACK"] == [ACCEPTED] and veh.mode is Mode.AUTO_LAND
    assert run_sim(veh, 40.0, lambda v: not v.armed)
    assert frames.enu_to_ned(veh.state[S.POS])[:2] == pytest.approx([6.0, -4.0], abs=0.3)  # landed there


def test_request_message_and_capabilities():
    veh = make_vehicle()
    for msg_id, mtype in ((148, "AUTOPILOT_VERSION"), (242, "HOME_POSITION"), (30, "ATTITUDE"), (245, "EXTENDED_SYS_STATE")):
        result, replies = command(veh, mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id)
        assert result == ACCEPTED and [m.get_type() for m in replies] == [mtype]
    assert command(veh, mavlink.MAV_CMD_REQUEST_MESSAGE, 397)[0] == DENIED  # COMPONENT_METADATA: not here
    result, replies = command(veh, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert result == ACCEPTED and replies[0].get_type() == "AUTOPILOT_VERSION"
    result, replies = command(veh, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 31)
    assert result == ACCEPTED and (replies[0].message_id, replies[0].interval_us) == (31, 20000)


def count_sent(veh, seconds, mtype):
    n = 0
    for _ in range(int(round(seconds / veh.physics_dt_s))):
        veh.tick()
        n += sum(m.get_type() == mtype for m, _ in veh.outbox)
        veh.outbox.clear()
    return n


def test_stream_rates_follow_simulated_time_and_set_message_interval():
    veh = make_vehicle()
    assert count_sent(veh, 2.0, "ATTITUDE") == 200 and count_sent(veh, 2.0, "LOCAL_POSITION_NED") == 60
    assert count_sent(veh, 4.0, "HEARTBEAT") == 4 and count_sent(veh, 4.0, "HOME_POSITION") == 2
    assert command(veh, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 100000)[0] == ACCEPTED
    assert count_sent(veh, 2.0, "ATTITUDE") == 20 + 1  # the first goes out at once
    assert command(veh, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1)[0] == ACCEPTED
    assert count_sent(veh, 1.0, "ATTITUDE") == 0
    assert command(veh, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0)[0] == ACCEPTED  # back to the default
    assert count_sent(veh, 1.0, "ATTITUDE") == 100  # every physics step


def test_timesync_and_ping():
    veh = make_vehicle()
    run_sim(veh, 1.5)
    (reply,) = send(veh, mavlink.MAVLink_timesync_message(0, 123456789))
    assert (reply.tc1, reply.ts1) == (veh.t_us * 1000, 123456789)
    assert send(veh, mavlink.MAVLink_timesync_message(5, 123)) == []  # an answer, not a request
    (pong,) = send(veh, mavlink.MAVLink_ping_message(42, 7, 0, 0), 200, 191)
    assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (42, 7, 200, 191)


# ---- arming -----------------------------------------------------------------------------------
def test_arming_rules():
    veh = make_vehicle()
    assert command(veh, SET_MODE, *set_mode_params(Mode.AUTO_LAND))[0] == ACCEPTED
    assert command(veh, ARM, 1)[0] == TEMP_REJECTED and not veh.armed  # PX4 cannot arm in Land
    assert command(veh, ARM, 1, 21196)[0] == ACCEPTED and veh.armed  # forced
    veh = hovering()
    assert command(veh, ARM, 0)[0] == TEMP_REJECTED and veh.armed  # not landed: refused
    assert command(veh, ARM, 0, 21196)[0] == ACCEPTED and not veh.armed  # kill switch


def test_a_crash_blocks_arming():
    v = load_vehicle("x500")
    veh = make_vehicle(initial_state=dynamics.hover_state(v, position_enu_m=(0, 0, 5.0))[0])  # disarmed in the air
    assert run_sim(veh, 5.0, lambda v: v.state[S.CRASHED] > 0.5)
    run_sim(veh, 0.1)
    assert veh.commander.crash_reported and command(veh, ARM, 1)[0] == TEMP_REJECTED


def test_held_start_is_frozen_until_armed():
    v = load_vehicle("x500")
    s0 = dynamics.hover_state(v, position_enu_m=(1.0, 2.0, 10.0))[0]
    veh = make_vehicle(initial_state=s0, hold_until_armed=True)
    run_sim(veh, 2.0)
    assert np.array_equal(veh.state, s0) and veh.t_s == pytest.approx(2.0)
    assert command(veh, ARM, 1)[0] == ACCEPTED
    run_sim(veh, 1.0)
    assert np.allclose(veh.state[S.POS], s0[S.POS], atol=0.05)  # LOITER holds it


# ---- takeoff, hold, land, auto-disarm ---------------------------------------------------------------
@pytest.mark.parametrize("takeoff_alt", [2.5, 6.0])
def test_takeoff_to_mis_takeoff_alt_then_hold(takeoff_alt):
    veh = make_vehicle()
    if takeoff_alt != 2.5:
        assert param_set(veh, "MIS_TAKEOFF_ALT", takeoff_alt)[0].param_value == takeoff_alt
    assert command(veh, ARM, 1)[0] == ACCEPTED
    assert command(veh, TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)[0] == ACCEPTED and veh.mode is Mode.AUTO_TAKEOFF
    run_sim(veh, 0.5)
    assert veh.landed_state() == mavlink.MAV_LANDED_STATE_TAKEOFF
    assert run_sim(veh, 20.0, lambda v: v.mode is Mode.AUTO_LOITER)
    run_sim(veh, 3.0)
    assert alt(veh) == pytest.approx(takeoff_alt, abs=0.1) and veh.landed_state() == mavlink.MAV_LANDED_STATE_IN_AIR
    climb = veh.params["MPC_TKO_SPEED"]
    veh2 = make_vehicle()
    command(veh2, ARM, 1), command(veh2, TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    speeds = []
    for _ in range(100):
        run_sim(veh2, 0.02)
        speeds.append(veh2.state[S.VEL][2])
    assert max(speeds) < climb * 1.1  # MPC_TKO_SPEED


def test_takeoff_to_commanded_amsl_altitude():
    veh = make_vehicle()
    command(veh, ARM, 1)
    assert command(veh, TAKEOFF, 0, 0, 0, NAN, NAN, NAN, veh.origin.alt_amsl_m + 4.0)[0] == ACCEPTED
    assert run_sim(veh, 20.0, lambda v: v.mode is Mode.AUTO_LOITER)
    assert alt(veh) == pytest.approx(4.0, abs=0.15)


def test_land_then_auto_disarm_after_com_disarm_land():
    veh = hovering(z=6.0)
    assert command(veh, LAND, 0, 0, 0, NAN, NAN, NAN, NAN)[0] == ACCEPTED
    run_sim(veh, 1.0)
    assert veh.landed_state() == mavlink.MAV_LANDED_STATE_LANDING
    assert run_sim(veh, 30.0, lambda v: v.landed)
    t_landed = veh.t_s
    assert veh.armed and veh.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert run_sim(veh, 5.0, lambda v: not v.armed)
    assert veh.t_s - t_landed == pytest.approx(veh.params["COM_DISARM_LAND"], abs=0.05)
    assert veh.state[S.CRASHED] == 0.0


def test_com_disarm_land_disabled_keeps_it_armed():
    veh = hovering(z=2.0)
    param_set(veh, "COM_DISARM_LAND", -1.0)
    command(veh, LAND, 0, 0, 0, NAN, NAN, NAN, NAN)
    assert run_sim(veh, 20.0, lambda v: v.landed)
    run_sim(veh, 5.0)
    assert veh.armed


def test_preflight_auto_disarm():
    veh = make_vehicle()
    command(veh, ARM, 1)
    assert run_sim(veh, 12.0, lambda v: not v.armed)
    assert veh.t_s == pytest.approx(veh.params["COM_DISARM_PRFLT"], abs=0.05)


def test_posctl_and_altctl_hold_without_rc():
    v = load_vehicle("x500")
    s = dynamics.hover_state(v, position_enu_m=(0, 0, 10.0))[0]
    s[S.VEL] = (2.0, -1.0, 0.5)  # moving when the mode starts: it brakes and holds
    veh = make_vehicle(initial_state=s)
    command(veh, ARM, 1)
    assert command(veh, SET_MODE, *set_mode_params(Mode.POSCTL))[0] == ACCEPTED
    run_sim(veh, 10.0)
    assert np.linalg.norm(veh.state[S.VEL]) < 0.05 and np.linalg.norm(veh.state[S.POS] - (0, 0, 10.0)) < 0.5
    assert command(veh, SET_MODE, *set_mode_params(Mode.ALTCTL))[0] == ACCEPTED
    z0 = alt(veh)
    run_sim(veh, 5.0)
    assert alt(veh) == pytest.approx(z0, abs=0.05)
    roll, pitch, _ = frames.euler_from_quat(veh.state[S.QUAT])
    assert abs(roll) < 0.01 and abs(pitch) < 0.01


def test_return_to_launch():
    veh = hovering(z=3.0)
    param_set(veh, "RTL_RETURN_ALT", 8.0)
    param_set(veh, "RTL_DESCEND_ALT", 4.0)
    into_offboard(veh, pos_sp(15.0, -10.0, -3.0))
    stream(veh, pos_sp(15.0, -10.0, -3.0), 10.0)
    assert frames.enu_to_ned(veh.state[S.POS]) == pytest.approx([15, -10, -3], abs=0.3)
    assert command(veh, RTL)[0] == ACCEPTED and veh.mode is Mode.AUTO_RTL
    top = 0.0
    for _ in range(60 * 5):
        run_sim(veh, 0.2)
        top = max(top, alt(veh))
        if not veh.armed:
            break
    assert not veh.armed and top == pytest.approx(8.0, abs=0.3)  # climbed to RTL_RETURN_ALT first
    assert np.linalg.norm(veh.state[S.POS][:2]) < 0.3 and veh.landed  # landed at home


# ---- offboard -----------------------------------------------------------------------------------
def test_offboard_needs_a_running_stream():
    veh = hovering()
    assert command(veh, SET_MODE, *set_mode_params(Mode.OFFBOARD))[0] == TEMP_REJECTED  # no setpoint yet
    send(veh, pos_sp(0, 0, -10))
    run_sim(veh, 0.6)  # the last setpoint is 0.6 s old: slower than 2 Hz
    assert command(veh, SET_MODE, *set_mode_params(Mode.OFFBOARD))[0] == TEMP_REJECTED
    send(veh, pos_sp(0, 0, -10))
    run_sim(veh, 0.3)
    assert command(veh, SET_MODE, *set_mode_params(Mode.OFFBOARD))[0] == ACCEPTED


def test_disarmed_offboard_is_taken_without_a_stream_and_never_fails_safe():
    """Real PX4 1.16: disarmed, DO_SET_MODE OFFBOARD without setpoints is ACCEPTED and shown in
    the heartbeat; no offboard-loss failsafe while disarmed; arming needs the stream."""
    veh = make_vehicle()
    assert command(veh, SET_MODE, *set_mode_params(Mode.OFFBOARD))[0] == ACCEPTED and veh.mode is Mode.OFFBOARD
    run_sim(veh, 3.0)
    assert veh.mode is Mode.OFFBOARD and veh.telemetry.build(mavlink.MAVLINK_MSG_ID_HEARTBEAT).base_mode == 1
    assert command(veh, ARM, 1)[0] == TEMP_REJECTED


def test_arming_in_offboard_needs_the_stream():
    veh = make_vehicle()
    send(veh, rates_sp(0.0))
    assert command(veh, SET_MODE, *set_mode_params(Mode.OFFBOARD))[0] == ACCEPTED
    run_sim(veh, 0.6)  # older than 0.5 s: no longer a >= 2 Hz stream
    assert command(veh, ARM, 1)[0] == TEMP_REJECTED
    send(veh, rates_sp(0.0))
    assert command(veh, ARM, 1)[0] == ACCEPTED
    run_sim(veh, 1.2)  # and COM_OF_LOSS_T later, the failsafe (position mode by default) takes over
    assert veh.mode is Mode.POSCTL


@pytest.mark.parametrize("action", sorted(FAILSAFE_ACTIONS))
def test_offboard_loss_takes_com_obl_rc_act(action):
    veh = hovering()
    param_set(veh, "COM_OBL_RC_ACT", action)
    param_set(veh, "COM_OF_LOSS_T", 0.5)
    into_offboard(veh, pos_sp(0, 0, -10))
    stream(veh, pos_sp(0, 0, -10), 2.0)
    t_last = veh.offboard.last_setpoint_s
    assert run_sim(veh, 3.0, lambda v: v.mode is not Mode.OFFBOARD or not v.armed)
    assert veh.t_s - t_last == pytest.approx(0.5, abs=veh.control_period_s + 1e-9)  # after COM_OF_LOSS_T
    expected = FAILSAFE_ACTIONS[action]
    if expected == "terminate":
        assert veh.terminated and not veh.armed
    elif expected == "disarm":
        assert not veh.armed and not veh.terminated
    else:
        assert veh.mode is expected and veh.armed


def test_offboard_position_velocity_rates_attitude_and_motors():
    v = load_vehicle("x500")
    veh = hovering()
    into_offboard(veh, pos_sp(5.0, 2.0, -12.0, yaw=0.0))
    stream(veh, pos_sp(5.0, 2.0, -12.0, yaw=0.0), 10.0)
    assert frames.enu_to_ned(veh.state[S.POS]) == pytest.approx([5, 2, -12], abs=0.1)
    assert frames.euler_from_quat(frames.quat_enu_flu_to_ned_frd(veh.state[S.QUAT]))[2] == pytest.approx(0.0, abs=0.02)
    stream(veh, vel_sp(1.0, 0.0, 0.0), 5.0)
    assert frames.enu_to_ned(veh.state[S.VEL]) == pytest.approx([1.0, 0.0, 0.0], abs=0.05)
    # position and velocity together: a moving target (north at 1 m/s) with its velocity as feed-forward
    n0 = float(frames.enu_to_ned(veh.state[S.POS])[0])
    for k in range(60):
        both = mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b100111000000, n0 + 0.05 * k, 2.0, -12.0, 1.0, 0, 0, 0, 0, 0, 0.0, 0)
        send(veh, both)
        run_sim(veh, 0.05)
    here = frames.enu_to_ned(veh.state[S.POS])
    assert here[0] == pytest.approx(n0 + 0.05 * 59, abs=0.15) and frames.enu_to_ned(veh.state[S.VEL])[0] == pytest.approx(1.0, abs=0.05)
    z0 = alt(veh)
    stream(veh, rates_sp(v.hover_collective_thrust + 0.1), 1.0)  # ctbr: more than hover thrust climbs
    assert alt(veh) > z0 + 0.5 and veh.level == "ctbr"
    stream(veh, rates_sp(v.hover_collective_thrust, (0.0, 0.0, 0.5)), 1.0)  # yaw right (FRD +z) at 0.5 rad/s
    assert frames.enu_to_ned(veh.state[S.VEL])[2] < 0 and veh.state[S.RATES][2] == pytest.approx(-0.5, abs=0.05)
    q_level = frames.quat_from_euler(0.0, 0.0, 0.3)  # NED/FRD heading 0.3 rad
    att = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0b111, list(q_level), 0, 0, 0, v.hover_collective_thrust)
    stream(veh, att, 3.0)
    assert frames.euler_from_quat(frames.quat_enu_flu_to_ned_frd(veh.state[S.QUAT]))[2] == pytest.approx(0.3, abs=0.02)
    hover = v.hover_motor_command
    motors = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [hover] * 4 + [0] * 4)
    stream(veh, motors, 1.0)
    assert veh.level == "motors" and np.allclose(veh.command, hover)
    spin = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [hover + 0.02, hover + 0.02, hover - 0.02, hover - 0.02, 0, 0, 0, 0])
    stream(veh, spin, 0.5)
    assert abs(veh.state[S.RATES][2]) > 0.1  # counter-rotating pairs unbalanced: it yaws


# ---- lockstep ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("control", ["ctbr", "motors"])
def test_lockstep_reproduces_the_pure_sim_rollout(control):
    """Each setpoint advances one control period through ONE dynamics.step, exactly as
    tasks.episode.step does: the states are bit for bit the pure-sim ones."""
    from arsquad.envs.spec import make_spec  # the test may use the envs; the bridge may not
    from arsquad.sim import control as ctl
    from arsquad.tasks import episode

    spec = make_spec("hover", "x500", control, False)
    episodes, _ = episode.reset(spec, None, 1)
    veh = make_vehicle(initial_state=episodes.state[0], hold_until_armed=True, lockstep=True,
                       control_period_s=spec.task.control_dt_s)  # fmt: skip
    rng = np.random.default_rng(1)
    # actions whose commands are exact in float32 (MAVLink's field width): multiples of 2^-10
    actions = np.round((spec.hover_action + rng.normal(0, 0.05, (60, 4))) * 1024) / 1024
    first = rates_sp(0.5) if control == "ctbr" else mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.5] * 4 + [0] * 4)
    into_offboard(veh, first)
    assert veh.lockstep_active
    assert command(veh, ARM, 1)[0] == ACCEPTED
    t0 = veh.step_count
    s_ref = episodes.state.copy()
    for a in actions:
        cmd = ctl.action_to_command(a[None], spec.params, control)[0]
        if control == "ctbr":
            rates_frd = frames.flu_to_frd(cmd[1:])
            msg = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, RATES_ONLY, [1, 0, 0, 0], *rates_frd, cmd[0])
        else:
            msg = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, list(cmd) + [0] * 4)
        out = send(veh, msg)
        # the pure-sim step, as tasks.episode.step makes it, with the command MAVLink carried
        cmd32 = cmd.astype(np.float32).astype(np.float64)
        s_ref = dynamics.step(s_ref, cmd32[None], spec.params, control, n_steps=spec.physics_steps_per_control)
        assert np.array_equal(veh.state, s_ref[0]), "lockstep state differs from the pure sim"
        episodes = episode.step(spec, episodes, a[None]).episodes
        # the telemetry of the new time went out with it
        att = [m for m in out if m.get_type() == "ATTITUDE"]
        assert att and att[-1].time_boot_ms == veh.t_us // 1000
    assert veh.step_count - t0 == len(actions) * spec.physics_steps_per_control
    # and the rollout of the same actions through tasks.episode: the same up to float32 commands
    # (the motors' commands (a + 1) / 2 of these actions are exact in float32: bit for bit)
    if control == "motors":
        assert np.array_equal(veh.state, episodes.state[0])
    else:
        assert np.allclose(veh.state, episodes.state[0], rtol=0, atol=1e-6)


def test_lockstep_time_only_moves_with_setpoints_and_heartbeats_follow_it():
    veh = hovering(lockstep=True)
    into_offboard(veh, rates_sp(0.57))
    t = veh.t_us
    assert veh.lockstep_active
    out = []
    for _ in range(150):  # 150 x 0.02 s = 3 s of simulated time
        out += send(veh, rates_sp(0.5737795))
    assert veh.t_us - t == 3_000_000
    assert sum(m.get_type() == "HEARTBEAT" for m in out) == 3
    assert sum(m.get_type() == "ATTITUDE" for m in out) == 150  # 100 Hz, capped at one per step
    send(veh, mavlink.MAVLink_param_request_list_message(1, 1))  # other messages do not move time
    assert veh.t_us - t == 3_000_000
    bad = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, RATES_ONLY, [1, 0, 0, 0], NAN, 0, 0, 0.5)
    send(veh, bad)  # nor do refused setpoints
    assert veh.t_us - t == 3_000_000 and veh.bad_input["nan_setpoint"] == 1


def stamped_rates_sp(t_ms, thrust, r=(0.0, 0.0, 0.0)):
    """A rates setpoint answering the telemetry of time_boot_ms t_ms (as arsquad's pilot stamps it)."""
    return mavlink.MAVLink_set_attitude_target_message(t_ms, 1, 1, RATES_ONLY, [1, 0, 0, 0], *r, thrust)


def test_lockstep_steps_once_per_stamp_and_answers_a_repeat_with_the_steps_telemetry():
    veh = hovering(lockstep=True)
    veh.telemetry.set_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000)
    into_offboard(veh, rates_sp(0.57))
    now_ms = veh.t_us // 1000
    out = send(veh, stamped_rates_sp(now_ms, 0.58))
    t1 = veh.t_us
    (lpn,) = [m for m in out if m.get_type() == "LOCAL_POSITION_NED"]
    assert t1 // 1000 == now_ms + 20 and lpn.time_boot_ms == now_ms + 20
    state = veh.state.copy()
    # the same setpoint again (its step's telemetry was lost): no step, the same telemetry again
    again = send(veh, stamped_rates_sp(now_ms, 0.58))
    assert veh.t_us == t1 and np.array_equal(veh.state, state) and veh.offboard.repeats == 1
    assert [m.get_type() for m in again] == [m.get_type() for m in out]
    (lpn2,) = [m for m in again if m.get_type() == "LOCAL_POSITION_NED"]
    assert lpn2.time_boot_ms == lpn.time_boot_ms and (lpn2.x, lpn2.z, lpn2.vz) == (lpn.x, lpn.z, lpn.vz)
    # the next one steps; a late copy of an older one neither steps nor answers
    send(veh, stamped_rates_sp(now_ms + 20, 0.58))
    assert veh.t_us == t1 + 20_000
    assert send(veh, stamped_rates_sp(now_ms, 0.58)) == [] and veh.t_us == t1 + 20_000 and veh.offboard.repeats == 2
    # unstamped setpoints (time_boot_ms 0) step every time, as before
    send(veh, rates_sp(0.58))
    send(veh, rates_sp(0.58))
    assert veh.t_us == t1 + 60_000


def test_lockstep_through_scripted_loss_equals_the_lossless_run():
    """A client that re-sends its setpoint whenever the telemetry does not come, with setpoints and
    telemetry lost by a seeded script: the same states at every step as without loss."""

    def fly(loss: float, seed: int):
        rng = np.random.default_rng(seed)
        veh = hovering(lockstep=True)
        veh.telemetry.set_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000)
        into_offboard(veh, rates_sp(0.57))
        t_ms, states, resends = veh.t_us // 1000, [], 0
        for k in range(100):
            thrust = 0.57 + 0.01 * math.sin(0.3 * k)  # the action answers the step's telemetry
            while True:
                if rng.random() < loss:  # the setpoint lost on the way
                    resends += 1
                    continue
                out = send(veh, stamped_rates_sp(t_ms, thrust, (0.0, 0.02 * math.cos(0.2 * k), 0.0)))
                lpn = [m for m in out if m.get_type() == "LOCAL_POSITION_NED"]
                if not lpn or rng.random() < loss:  # the telemetry lost on the way back
                    resends += 1
                    continue
                break
            assert lpn[-1].time_boot_ms == t_ms + 20  # one step on, whatever was lost
            t_ms = lpn[-1].time_boot_ms
            states.append(veh.state.copy())
        return np.array(states), resends

    clean, none = fly(0.0, 0)
    lossy, resends = fly(0.3, 5)
    assert none == 0 and resends > 20
    np.testing.assert_array_equal(lossy, clean)


# ---- parameters change behaviour ----------------------------------------------------------------------
def test_param_protocol_and_int32():
    veh = make_vehicle()
    out = send(veh, mavlink.MAVLink_param_request_list_message(1, 1))
    assert len(out) == len(veh.params) and [m.param_index for m in out] == list(range(len(veh.params)))
    assert all(m.param_count == len(veh.params) for m in out)
    by_name = {m.param_id: m for m in out}
    act = by_name["COM_OBL_RC_ACT"]
    assert act.param_type == mavlink.MAV_PARAM_TYPE_INT32
    (m,) = param_set(veh, "COM_OBL_RC_ACT", 4)
    import struct

    assert struct.pack("<f", m.param_value) == struct.pack("<i", 4) and veh.params["COM_OBL_RC_ACT"] == 4
    (m,) = send(veh, mavlink.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    assert m.param_value == pytest.approx(2.5) and m.param_index == veh.params.index("MIS_TAKEOFF_ALT")
    (m,) = send(veh, mavlink.MAVLink_param_request_read_message(1, 1, b"", 3))
    assert m.param_index == 3
    assert send(veh, mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1)) == []
    (m,) = param_set(veh, "MPC_XY_VEL_MAX", 99.0)  # out of range: refused, the old value echoed
    assert m.param_value == pytest.approx(12.0) and veh.params["MPC_XY_VEL_MAX"] == 12.0
    (m,) = param_set(veh, "COM_OBL_RC_ACT", 2, ptype=mavlink.MAV_PARAM_TYPE_REAL32)  # wrong type
    assert veh.params["COM_OBL_RC_ACT"] == 4
    (m,) = param_set(veh, "SIM_CTRL_DT", 0.015)  # not a multiple of the 0.01 s physics step
    assert veh.params["SIM_CTRL_DT"] == 0.02 and veh.steps_per_control == 2
    param_set(veh, "SIM_CTRL_DT", 0.01)
    assert veh.steps_per_control == 1
    assert veh.bad_input["unknown_param"] == 1 and veh.bad_input["bad_param_value"] == 3


def test_rate_gains_reach_the_dynamics():
    def roll_rate_after(p_gain):
        veh = hovering()
        if p_gain is not None:
            param_set(veh, "MC_ROLLRATE_P", p_gain)
        into_offboard(veh, rates_sp(0.574, (1.0, 0.0, 0.0)))
        stream(veh, rates_sp(0.574, (1.0, 0.0, 0.0)), 0.1, rate_hz=50)
        return veh, veh.state[S.RATES][0]

    veh_default, r_default = roll_rate_after(None)
    assert veh_default.vehicle_params is veh_default.config.vehicle  # untouched gains: the very file
    veh_soft, r_soft = roll_rate_after(2.0)
    assert veh_soft.vehicle_params.rate_controller.p_per_s[0] == 2.0
    assert r_soft < 0.5 * r_default  # a softer P tracks the 1 rad/s step more slowly


def test_xy_velocity_limit_parameter():
    def top_speed(vmax):
        veh = hovering()
        param_set(veh, "MPC_XY_VEL_MAX", vmax)
        into_offboard(veh, pos_sp(100.0, 0.0, -10.0))
        speeds = []
        for _ in range(80):
            stream(veh, pos_sp(100.0, 0.0, -10.0), 0.1)
            speeds.append(np.hypot(*veh.state[S.VEL][:2]))
        return np.mean(speeds[-20:])

    assert top_speed(3.0) == pytest.approx(3.0, rel=0.03)
    assert top_speed(6.0) == pytest.approx(6.0, rel=0.03)


# ---- missions -----------------------------------------------------------------------------------------
def mission_items(veh, pts_ned, land=True):
    items = []
    for i, (n, e, d) in enumerate(pts_ned):
        lat, lon, _ = geo.to_global(veh.origin, n, e, 0.0)
        items.append(mavlink.MAVLink_mission_item_int_message(
            1, 1, i, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, int(i == 0), 1,
            0.5, 1.0, 0, NAN, int(round(lat * 1e7)), int(round(lon * 1e7)), -d, 0))  # fmt: skip
    if land:
        items.append(mavlink.MAVLink_mission_item_int_message(
            1, 1, len(items), mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_LAND, 0, 1,
            0, 0, 0, NAN, 0, 0, 0.0, 0))  # fmt: skip
    return items


def upload(veh, items, src=(255, 190)):
    out = send(veh, mavlink.MAVLink_mission_count_message(1, 1, len(items), 0), *src)
    for item in items:
        (req,) = out
        if req.get_type() == "MISSION_ACK":  # refused before the end
            return req.type
        assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == item.seq and (req.target_system, req.target_component) == src
        out = [m for m in send(veh, item, *src) if m.get_type() != "MISSION_CURRENT"]
    (ack,) = out
    assert ack.get_type() == "MISSION_ACK"
    return ack.type


def test_mission_upload_download_clear():
    veh = make_vehicle()
    items = mission_items(veh, [(10, 0, -5), (10, 10, -5)])
    assert upload(veh, items) == mavlink.MAV_MISSION_ACCEPTED and len(veh.mission_server.plan) == 3
    (count,) = send(veh, mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    assert count.get_type() == "MISSION_COUNT" and count.count == 3
    for item in items:
        (got,) = send(veh, mavlink.MAVLink_mission_request_int_message(1, 1, item.seq, 0))
        assert (got.seq, got.command, got.x, got.y, got.z, got.frame) == (item.seq, item.command, item.x, item.y, item.z, item.frame)
    (legacy,) = send(veh, mavlink.MAVLink_mission_request_message(1, 1, 0, 0))
    assert legacy.get_type() == "MISSION_ITEM" and legacy.x == pytest.approx(items[0].x * 1e-7, abs=1e-6)
    (fence,) = send(veh, mavlink.MAVLink_mission_request_list_message(1, 1, mavlink.MAV_MISSION_TYPE_FENCE))
    assert fence.count == 0
    acks = [m for m in send(veh, mavlink.MAVLink_mission_clear_all_message(1, 1, 0)) if m.get_type() == "MISSION_ACK"]
    assert acks[0].type == mavlink.MAV_MISSION_ACCEPTED and veh.mission_server.plan == ()


def test_mission_upload_errors_keep_the_old_plan():
    veh = make_vehicle()
    good = mission_items(veh, [(5, 0, -5)])
    assert upload(veh, good) == 0
    bad = mission_items(veh, [(5, 0, -5), (5, 5, -5)])
    bad[1] = mavlink.MAVLink_mission_item_int_message(1, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_DO_JUMP, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    assert upload(veh, bad) == mavlink.MAV_MISSION_UNSUPPORTED
    assert len(veh.mission_server.plan) == 2  # the earlier mission still stands
    (ack,) = send(veh, mavlink.MAVLink_mission_count_message(1, 1, 1000, 0))
    assert ack.type == mavlink.MAV_MISSION_NO_SPACE


def test_mission_flight_from_the_ground():
    veh = make_vehicle()
    pts = [(8.0, 0.0, -4.0), (8.0, 6.0, -6.0), (0.0, 6.0, -4.0)]
    assert upload(veh, mission_items(veh, pts)) == 0
    assert command(veh, SET_MODE, *set_mode_params(Mode.AUTO_MISSION))[0] == ACCEPTED
    assert command(veh, ARM, 1)[0] == ACCEPTED
    reached, closest = [], [math.inf] * len(pts)
    for _ in range(int(120 / 0.02)):
        veh.tick()
        reached += [m.seq for m, _ in veh.outbox if m.get_type() == "MISSION_ITEM_REACHED"]
        veh.outbox.clear()
        here = frames.enu_to_ned(veh.state[S.POS])
        closest = [min(c, float(np.linalg.norm(here - p))) for c, p in zip(closest, pts)]
        if not veh.armed and veh.land_detector.has_taken_off:
            break
    assert reached == [0, 1, 2, 3] and max(closest) < 1.5  # every waypoint within its acceptance
    assert veh.navigator.mission.state == mavlink.MISSION_STATE_COMPLETE and veh.landed and not veh.armed
    # the land item has no position: it lands where it reached the last waypoint (1 m radius)
    assert frames.enu_to_ned(veh.state[S.POS])[:2] == pytest.approx([0.0, 6.0], abs=1.0)


def test_mission_mode_without_a_mission_as_real_px4():
    """Real PX4 1.16 (test_mavsdk_px4_parity.py's probes): disarmed, AUTO.MISSION without a plan
    is ACCEPTED (arming then refused); MISSION_START without one DENIED; armed, the switch is
    TEMPORARILY_REJECTED."""
    veh = make_vehicle()
    assert command(veh, mavlink.MAV_CMD_MISSION_START, 0, 0)[0] == DENIED
    assert command(veh, SET_MODE, *set_mode_params(Mode.AUTO_MISSION))[0] == ACCEPTED and veh.mode is Mode.AUTO_MISSION
    assert command(veh, ARM, 1)[0] == TEMP_REJECTED
    flying = hovering()
    assert command(flying, SET_MODE, *set_mode_params(Mode.AUTO_MISSION))[0] == TEMP_REJECTED


def test_battery_drains_in_flight():
    veh = hovering()
    b0 = veh.battery.consumed_mah
    run_sim(veh, 30.0)
    drawn = veh.battery.consumed_mah - b0
    assert 50 < drawn < 300  # ~15 A for 30 s is ~125 mAh
    (status,) = [m for m in [veh.telemetry.builders[mavlink.MAVLINK_MSG_ID_BATTERY_STATUS]()]]
    assert status.current_consumed == round(veh.battery.consumed_mah) and 0 < status.battery_remaining < 100


def test_home_is_where_it_arms():
    veh = make_vehicle(initial_state=dynamics.make_state(1, position_enu_m=(3.0, 4.0, 0.0))[0])
    assert (veh.telemetry.home_position().x, veh.telemetry.home_position().y) == (0.0, 0.0)  # the origin until armed
    result, replies = command(veh, ARM, 1)
    (home,) = [m for m in replies if m.get_type() == "HOME_POSITION"]  # announced at once, as PX4
    lat, lon, _ = geo.to_global(veh.origin, 4.0, 3.0, 0.0)
    assert result == ACCEPTED and (home.x, home.y, home.z) == (4.0, 3.0, 0.0)
    assert (home.latitude, home.longitude) == (round(lat * 1e7), round(lon * 1e7))


def test_a_whole_flight_says_what_real_px4_says_and_ends_in_hold():
    """Arm, NAV_TAKEOFF, AUTO.LAND, auto-disarm, as real PX4 1.16 SIH answered them (tests/autopilot/
    test_mavsdk_px4_parity.py): its STATUSTEXTs, PREARM_CHECK health while armed and landing, and
    Hold (AUTO.LOITER) again once disarmed: the last mode it was switched to that allows arming."""
    veh = make_vehicle()
    texts = []

    def fly(seconds, until=None):
        for _ in range(int(round(seconds / veh.physics_dt_s))):
            veh.tick()
            texts.extend(m.text for m, _ in veh.outbox if m.get_type() == "STATUSTEXT")
            veh.outbox.clear()
            if until is not None and until(veh):
                return True
        return until is None

    def prearm_healthy():
        status = veh.telemetry.build(mavlink.MAVLINK_MSG_ID_SYS_STATUS)
        return bool(status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)

    assert command(veh, ARM, 1)[0] == ACCEPTED and prearm_healthy()
    result, replies = command(veh, TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    assert result == ACCEPTED and [m.text for m in replies] == ["Using default takeoff altitude: 2.5 m"]
    assert fly(20.0, lambda v: v.mode is Mode.AUTO_LOITER)
    result, replies = command(veh, LAND, 0, 0, 0, NAN, NAN, NAN, NAN)
    assert result == ACCEPTED and [m.text for m in replies] == ["Landing at current position"]
    assert prearm_healthy()  # armed, in AUTO.LAND (which cannot be armed): still "armable" health
    assert fly(40.0, lambda v: not v.armed)
    fly(0.1)
    assert veh.mode is Mode.AUTO_LOITER and veh.landed
    assert [t for t in texts if t in ("Takeoff detected", "Landing detected", "Disarmed by landing")] == [
        "Takeoff detected", "Landing detected", "Disarmed by landing"]


def test_disarm_returns_to_the_last_armable_mode_not_a_failsafes():
    veh = make_vehicle()
    assert command(veh, SET_MODE, *set_mode_params(Mode.POSCTL))[0] == ACCEPTED
    assert command(veh, ARM, 1)[0] == ACCEPTED
    assert command(veh, SET_MODE, *set_mode_params(Mode.AUTO_LAND))[0] == ACCEPTED
    veh.commander.set_mode(Mode.AUTO_RTL, failsafe=True)  # a failsafe's switch is no intention
    assert command(veh, ARM, 0, 21196)[0] == ACCEPTED  # forced disarm
    assert veh.mode is Mode.POSCTL


def test_odometry_and_gps_global_origin_as_px4_sends_them():
    veh = make_vehicle()
    command(veh, ARM, 1), command(veh, TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    run_sim(veh, 2.0)
    t = veh.truth()
    odo = veh.telemetry.build(mavlink.MAVLINK_MSG_ID_ODOMETRY)
    assert (odo.frame_id, odo.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED)
    assert odo.time_usec == veh.t_us and math.isnan(odo.pose_covariance[0]) and odo.quality == 100
    assert (odo.x, odo.y, odo.z) == pytest.approx(tuple(t.p_ned_m), abs=1e-5)
    assert (odo.vx, odo.vy, odo.vz) == pytest.approx(tuple(t.v_ned_m_s), abs=1e-5)
    assert list(odo.q) == pytest.approx(list(t.q_ned_frd), abs=1e-6)
    assert veh.telemetry.streams[mavlink.MAVLINK_MSG_ID_ODOMETRY].interval_us == 33333  # 30 Hz, PX4's
    result, (origin,) = command(veh, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
    assert result == ACCEPTED and origin.get_type() == "GPS_GLOBAL_ORIGIN"
    assert (origin.latitude, origin.longitude, origin.altitude) == (473977420, 85455940, 488000)
