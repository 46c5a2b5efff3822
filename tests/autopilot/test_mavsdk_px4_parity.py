"""One MAVSDK scenario against real PX4 SIH and against `arsquad sim`: they must answer alike.

The scenario (mavsdk_parity.py: connect, health, position, attitude, landed state, home,
battery, flight mode, parameters, takeoff altitude, arm, takeoff, offboard position setpoints,
hold, land, auto-disarm) runs through a relay that records every datagram, and plain pymavlink
probes first what MAVSDK never asks (refused and unknown requests). Real PX4 is right: what
matters to a client must be equal (ACK results, mode, landed-state and arming sequences,
heartbeat flags per mode, the STATUSTEXTs of the flight, parameter answers, health, home, the
default stream rates, the probes' answers); the messages only one side sends must be the
documented ones (bridge/autopilot/README.md, "Differences from real PX4").

PX4 runs SIH (airframe 10040) at PX4_SIM_SPEED_FACTOR 4, in its own temporary folder, on a free
instance (from 20 up), stopped by its pid; `arsquad sim` at --speed 4. About 30 s of wall time.
Skips, saying which variable to set, where the PX4 binary is absent.
"""

from __future__ import annotations

import math

import pytest
from mavsdk_parity import arsquad_sim, fly, probe, px4_sih
from pymavlink.dialects.v20 import common as mavlink
from real_autopilots import free_px4_instance, px4_binary

SPEED = 4.0
SCENARIO_TIMEOUT_S = 150.0
HOME = (47.397742, 8.545594)

# what a client reads from both, at the same rate (Hz, the autopilot's time; PX4's defaults)
SHARED_STREAMS_HZ = {
    "ATTITUDE": 100.0, "ATTITUDE_QUATERNION": 50.0, "GLOBAL_POSITION_INT": 50.0, "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0, "VFR_HUD": 10.0, "SERVO_OUTPUT_RAW": 10.0,
    "TIMESYNC": 10.0, "SYS_STATUS": 5.0, "HEARTBEAT": 1.0, "SYSTEM_TIME": 1.0, "MISSION_CURRENT": 1.0,
    "BATTERY_STATUS": 0.5, "HOME_POSITION": 0.5,
}  # fmt: skip
ALSO_IN_BOTH = {"AUTOPILOT_VERSION", "COMMAND_ACK", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "PARAM_VALUE", "STATUSTEXT", "PING"}
# documented in bridge/autopilot/README.md ("Differences from real PX4")
ONLY_PX4 = {
    "ALTITUDE", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_GLOBAL_INT", "ESTIMATOR_STATUS",
    "VIBRATION", "SCALED_PRESSURE", "DISTANCE_SENSOR", "OPEN_DRONE_ID_LOCATION", "OPEN_DRONE_ID_SYSTEM",
    "GPS_GLOBAL_ORIGIN", "COMMAND_LONG", "UTM_GLOBAL_POSITION", "EFI_STATUS", "ESC_INFO", "ESC_STATUS",
}  # fmt: skip
ONLY_PX4_UNKNOWN_IDS = {8, 380, 410, 411, 436}  # not in pymavlink's common dialect: LINK_NODE_STATUS, events, CURRENT_MODE
ONLY_OURS = {"ACTUATOR_OUTPUT_STATUS"}  # the rotor speeds, for the pilot's state
FLIGHT_TEXTS = ["Armed by external command", "Using default takeoff altitude: 5.0 m", "Takeoff detected",
                "Landing at current position", "Landing detected", "Disarmed by landing"]  # fmt: skip


@pytest.fixture(scope="module")
def sim():
    with arsquad_sim(SPEED) as (proc, port):
        probes = probe(port)
        ex = fly(port, SPEED, SCENARIO_TIMEOUT_S)
    ex.probes = probes
    return ex


@pytest.fixture(scope="module")
def px4():
    binary = px4_binary()  # skips with the reason where absent
    with px4_sih(free_px4_instance(), SPEED, binary) as (proc, port):
        try:
            probes = probe(port, timeout_s=30.0)
            ex = fly(port, SPEED, SCENARIO_TIMEOUT_S)
        except Exception as exc:
            raise AssertionError(f"{exc}\nPX4's log:\n{proc.log_tail(40)}") from exc
    ex.probes = probes
    return ex


def _texts(ex) -> list[str]:
    return [text.rstrip("\t") for _, text in ex.statustexts]  # PX4 ends its event texts with a tab


def _modes(ex) -> list[str]:
    """The mode sequence without the Hold that MAVSDK's offboard stop() shows for milliseconds
    before land() (one heartbeat may or may not catch it)."""
    out = []
    for i, mode in enumerate(ex.modes):
        if mode == "AUTO.LOITER" and 0 < i < len(ex.modes) - 1 and (ex.modes[i - 1], ex.modes[i + 1]) == ("OFFBOARD", "AUTO.LAND"):
            continue
        out.append(mode)
    return out


def test_the_scenario_flies_on_arsquad_sim(sim):
    assert sim.events[-1] == "landed and disarmed", sim.events
    assert _modes(sim) == ["AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.LOITER", "OFFBOARD", "AUTO.LAND", "AUTO.LOITER"]
    assert sim.landed == [mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_IN_AIR,
                          mavlink.MAV_LANDED_STATE_LANDING, mavlink.MAV_LANDED_STATE_ON_GROUND]  # fmt: skip
    assert sim.mavlink1 == 0 and sim.sysids == {(1, 1)}


def test_the_scenario_flies_on_real_px4(px4):
    assert px4.events[-1] == "landed and disarmed", px4.events


def test_commands_modes_landed_states_and_arming_alike(px4, sim):
    assert {c for c, _ in sim.client_commands} == {c for c, _ in px4.client_commands}  # MAVSDK asked the same
    assert {c: r for c, r in sim.acks} == {c: r for c, r in px4.acks}  # (PX4 ACKs DO_SET_MODE twice)
    assert all(r == mavlink.MAV_RESULT_ACCEPTED for _, r in px4.acks + sim.acks)
    assert _modes(sim) == _modes(px4)
    assert sim.landed == px4.landed and sim.armed == px4.armed == [False, True, False]


def test_heartbeat_flags_per_mode_alike(px4, sim):
    assert (sim.heartbeat.type, sim.heartbeat.autopilot) == (px4.heartbeat.type, px4.heartbeat.autopilot)
    shared = sim.base_modes.keys() & px4.base_modes.keys()
    assert {("OFFBOARD", True), ("AUTO.LOITER", False), ("AUTO.TAKEOFF", True), ("AUTO.LAND", True)} <= shared
    assert {k: sim.base_modes[k] for k in shared} == {k: px4.base_modes[k] for k in shared}


def test_statustexts_of_the_flight_alike(px4, sim):
    """All six, in order. A text may be missing only where as many of the autopilot's frames
    never reached the relay (a busy machine's loopback drops datagrams); such loss must be rare."""
    for name, ex in (("px4", px4), ("sim", sim)):
        flight = [t for t in _texts(ex) if t in FLIGHT_TEXTS]
        if ex.lost_frames == 0:
            assert flight == FLIGHT_TEXTS, (name, _texts(ex), ex.events[-2:])
            continue
        assert ex.lost_frames <= 0.01 * ex.frames, (ex.lost_frames, ex.frames)
        remaining = iter(FLIGHT_TEXTS)
        assert all(t in remaining for t in flight), _texts(ex)  # in order, a subsequence
        assert len(FLIGHT_TEXTS) - len(flight) <= ex.lost_frames, (_texts(ex), ex.lost_frames)


def test_lost_frames_counted_from_sequence_holes_not_reordering():
    from mavsdk_parity import exchange

    link = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    for i in range(600):  # wraps the 0-255 sequence twice
        frames.append(link.heartbeat_encode(2, 12, 0, 0, 0).pack(link))
        link.seq = (link.seq + 1) % 256
    sent = list(range(600))
    sent[100], sent[102] = sent[102], sent[100]  # reordered: no loss
    for gone in (7, 300, 301, 302, 555):
        sent.remove(gone)
    ex = exchange([(0.0, "in", frames[i]) for i in sent])
    assert ex.frames == 595 and ex.lost_frames == 5
    assert exchange([(0.0, "in", f) for f in frames]).lost_frames == 0


def test_parameters_health_home_and_version_alike(px4, sim):
    for ex in (px4, sim):
        assert ex.params["MIS_TAKEOFF_ALT"] == (5.0, mavlink.MAV_PARAM_TYPE_REAL32)  # after MAVSDK's set
        assert ex.params["COM_OF_LOSS_T"][1] == mavlink.MAV_PARAM_TYPE_REAL32
        assert "MIS_TAKEOFF_ALT 2.5" in ex.events  # the default, read before the set
        # health: armable (PREARM_CHECK), sensors and GPS healthy before arming and all along
        wanted = (mavlink.MAV_SYS_STATUS_PREARM_CHECK | mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
                  | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
                  | mavlink.MAV_SYS_STATUS_SENSOR_GPS)  # fmt: skip
        assert ex.health_ok_before_arm & wanted == wanted and ex.health_always & wanted == wanted
        assert math.hypot(ex.home.latitude * 1e-7 - HOME[0], ex.home.longitude * 1e-7 - HOME[1]) < 1e-4  # ~10 m
        v = ex.version
        for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                    mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT, mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                    mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
                    mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED):  # fmt: skip
            assert v.capabilities & cap
        assert ex.mavlink1 == 0


def test_streams_alike(px4, sim):
    for kind, hz in SHARED_STREAMS_HZ.items():
        assert px4.rates_hz.get(kind, 0.0) == pytest.approx(hz, rel=0.2), (kind, px4.rates_hz.get(kind))
        assert sim.rates_hz.get(kind, 0.0) == pytest.approx(hz, rel=0.2), (kind, sim.rates_hz.get(kind))
    assert set(SHARED_STREAMS_HZ) | ALSO_IN_BOTH <= set(px4.sent) & set(sim.sent)
    assert set(px4.sent) - set(sim.sent) <= ONLY_PX4, set(px4.sent) - set(sim.sent) - ONLY_PX4
    assert set(sim.sent) - set(px4.sent) <= ONLY_OURS, set(sim.sent) - set(px4.sent) - ONLY_OURS
    assert px4.unknown_ids <= ONLY_PX4_UNKNOWN_IDS and not sim.unknown_ids


def test_pymavlink_probes_answered_alike(px4, sim):
    """What MAVSDK never asks: unknown command UNSUPPORTED, unknown message DENIED, disarmed
    OFFBOARD and AUTO.MISSION without a stream or plan ACCEPTED, arming in AUTO.LAND refused,
    MISSION_START without a plan DENIED, intervals, NAV_LAND on the ground, GPS_GLOBAL_ORIGIN and
    home on request, unknown parameter unanswered, an empty mission. A PARAM_SET of the wrong type
    differs (documented): real PX4 sends no PARAM_VALUE, ours echoes the unchanged INT32 value."""
    mismatch = "PARAM_SET INT32 as REAL32"
    assert {k: v for k, v in sim.probes.items() if k != mismatch} == {k: v for k, v in px4.probes.items() if k != mismatch}
    assert px4.probes[mismatch] is None and sim.probes[mismatch] == mavlink.MAV_PARAM_TYPE_INT32
    assert sim.probes["unknown command 31000"] == mavlink.MAV_RESULT_UNSUPPORTED
    assert sim.probes["GET_MESSAGE_INTERVAL ATTITUDE"] == 100_000
