"""The pilot against a stand-in for PX4 v1.14 (tests/pilot/px4_side.py: PX4's heartbeat, modes,
ACKs and offboard rules as specified), since no PX4 binary can be installed here."""

import pytest
from pymavlink.dialects.v20 import common as mavlink

from arsquad.ars.policy import load
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks.config import load_task
from bridge.pilot.link import PILOT_COMPID, PILOT_SYSID, PilotError
from bridge.pilot.pilot import Pilot, PilotConfig
from tests.pilot.sim_helpers import ROOT, free_udp_port
from tests.pilot.px4_side import Px4Side

POLICIES = ROOT / "policies"


@pytest.fixture
def px4():
    port = free_udp_port()
    side = Px4Side(port)
    side.start()
    yield side
    side.stop()


def pilot_for(policy_name: str, px4: Px4Side, **config) -> Pilot:
    policy = load(POLICIES / policy_name)
    task = load_task("hover", start_position_enu_m=(0.0, 0.0, 3.0), target_position_enu_m=(0.0, 0.0, 3.0))
    cfg = PilotConfig(connect=f"udpin://127.0.0.1:{px4.port}", **config)
    return Pilot(policy, load_vehicle("x500"), task, cfg, log=lambda *_: None)


def test_ctbr_policy_flies_px4_by_its_offboard_rules(px4):
    result = pilot_for("hover-x500-ctbr.yaml", px4, duration_s=3.0).fly()
    assert result.autopilot == "PX4" and result.lockstep is False
    assert result.reason == "duration" and result.success
    assert result.landed and result.disarmed
    # PX4 refuses OFFBOARD without a running setpoint stream: the pilot streamed first
    assert not [e for e in px4.log if e[0] == "offboard_refused"]
    assert not [e for e in px4.log if e == ("dropped", "SET_ACTUATOR_CONTROL_TARGET")]
    # its AUTOPILOT_VERSION says PX4, which has no SIM_LOCKSTEP (its lockstep is with its
    # simulator): not asked for (it would wait the whole retry time for no answer)
    assert result.autopilot_confirmed and ("param_read", "SIM_LOCKSTEP") not in px4.log
    # every command got its ACK addressed to the pilot; none was unsupported
    assert px4.acks and all((sys_, comp) == (PILOT_SYSID, PILOT_COMPID) for _, _, sys_, comp in px4.acks)
    assert all(result_ == mavlink.MAV_RESULT_ACCEPTED for _, result_, _, _ in px4.acks)
    commands = [c for c, *_ in px4.acks]
    for needed in (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_DO_SET_MODE,
                   mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_NAV_LAND):  # fmt: skip
        assert needed in commands
    assert px4.rates_hz["LOCAL_POSITION_NED"] == pytest.approx(50.0)  # requested at the control rate


def test_motors_policy_is_refused_on_px4_before_arming(px4):
    with pytest.raises(PilotError, match="'motors' cannot be flown on PX4"):
        pilot_for("hover-x500-motors.yaml", px4).fly()
    assert not px4.armed
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in [c for c, *_ in px4.acks]


def test_offboard_without_a_setpoint_stream_is_refused_by_px4(px4):
    pilot = pilot_for("hover-x500-ctbr.yaml", px4, duration_s=1.0, pre_offboard_setpoints_s=0.0)
    pilot.open()
    try:
        pilot.connect_and_check()
        pilot.arm_and_take_off()
        with pytest.raises(PilotError, match="refused mode OFFBOARD"):
            pilot.set_mode(__import__("bridge.modes", fromlist=["Mode"]).Mode.OFFBOARD)
    finally:
        pilot.close()
    assert [e for e in px4.log if e[0] == "offboard_refused"]
