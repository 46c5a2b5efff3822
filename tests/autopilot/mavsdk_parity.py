"""One MAVSDK scenario, run against any PX4-like autopilot, with every datagram recorded.

    autopilot --udpout--> Relay (127.0.0.1:listen) --> mavsdk_server (udpin, 127.0.0.1:client)
    autopilot <---------- Relay <------------------- mavsdk_server's replies

The relay (tests/pilot/relay.py, recording, no impairment) records each datagram with its wall
time and direction; `exchange()` decodes them with
pymavlink into what a client can see: the messages the autopilot sends and their rates in its
own time, every COMMAND_ACK (command, result), the flight-mode and landed-state sequences, the
STATUSTEXTs, the parameter answers, the SYS_STATUS health bits, HOME_POSITION, AUTOPILOT_VERSION,
and what MAVSDK sent. Used by test_mavsdk_px4_parity.py (PX4 SIH and `arsquad sim`); also runs
as a script for manual runs against a given PX4 instance:

    python tests/autopilot/mavsdk_parity.py px4 7      # PX4 SIH instance 7 (R's manual ones: 7-9)
    python tests/autopilot/mavsdk_parity.py sim        # arsquad sim
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

for _folder in (Path(__file__).resolve().parents[2], Path(__file__).resolve().parents[1], Path(__file__).resolve().parent):
    sys.path.insert(0, str(_folder))  # this folder first: its conftest holds free_ports and subprocess_vehicle
from conftest import free_ports, subprocess_vehicle  # noqa: E402
from test_mavsdk import connect, first, mavsdk_server  # noqa: E402

from bridge.modes import decode_custom_mode  # noqa: E402
from tests.pilot.relay import Relay  # noqa: E402

TAKEOFF_ALT_M = 5.0
OFFBOARD_S = 3.0  # autopilot (simulated) seconds of offboard position setpoints
TAIL_S = 1.0  # wall seconds the relay goes on recording after the scenario


@dataclass
class Exchange:
    """What one autopilot answered to the scenario, decoded (see the module docstring)."""

    sent: dict = field(default_factory=dict)  # message type -> count, autopilot -> client
    rates_hz: dict = field(default_factory=dict)  # message type -> rate in the autopilot's time
    client_sent: dict = field(default_factory=dict)  # message type -> count, client -> autopilot
    client_commands: list = field(default_factory=list)  # (command, param1) as MAVSDK sent them
    acks: list = field(default_factory=list)  # (command, result) in arrival order
    modes: list = field(default_factory=list)  # mode labels, each change once
    landed: list = field(default_factory=list)  # landed states, each change once
    armed: list = field(default_factory=list)  # armed flag, each change once
    statustexts: list = field(default_factory=list)  # (severity, text)
    params: dict = field(default_factory=dict)  # name -> (value, type) of every PARAM_VALUE
    param_count: int = 0
    health_bits: set = field(default_factory=set)  # SYS_STATUS sensor bits ever present/enabled/healthy
    health_ok_before_arm: int = 0  # onboard_control_sensors_health of the last SYS_STATUS before arming
    health_always: int = -1  # the bits set in every SYS_STATUS health
    base_modes: dict = field(default_factory=dict)  # (mode label, armed) -> HEARTBEAT.base_mode
    span_s: float = 0.0  # the autopilot's time the record covers (ATTITUDE.time_boot_ms)
    unknown_ids: set = field(default_factory=set)  # message ids this pymavlink dialect does not know
    home: object = None  # the last HOME_POSITION
    version: object = None  # AUTOPILOT_VERSION
    heartbeat: object = None  # the first HEARTBEAT
    sysids: set = field(default_factory=set)  # (sysid, compid) of the senders
    mavlink1: int = 0  # MAVLink 1 frames from the autopilot
    frames: int = 0  # frames from the autopilot that reached the relay
    lost_frames: int = 0  # frames the autopilot numbered that never reached the relay (sequence holes)
    events: list = field(default_factory=list)  # the scenario's own notes
    records: list = field(default_factory=list, repr=False)  # the relay's raw datagrams


def exchange(records: list[tuple[float, str, bytes]]) -> Exchange:
    """Decode a relay's records (one parser per direction, as the datagrams came)."""
    ex = Exchange()
    parsers = {d: mavlink.MAVLink(None) for d in ("in", "out")}
    for p in parsers.values():
        p.robust_parsing = True
    boot_ms = {}  # message type -> (first, last) time_boot_ms, for rates
    seqs = {}  # sender system -> sequence numbers unwrapped, the last one first
    counts = {}
    armed_seen = False
    for _, direction, data in records:
        for msg in parsers[direction].parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            if direction == "in":
                ex.frames += 1
                frame = msg.get_msgbuf()  # the header's own numbers: pymavlink leaves them 0 for an unknown message
                v2 = frame[0] == 0xFD
                _note_sequence(seqs.setdefault(frame[5] if v2 else frame[3], []), frame[4] if v2 else frame[2])
            if kind.startswith("UNKNOWN_"):
                ex.unknown_ids.add(int(kind[8:]))
                continue
            if direction == "out":
                ex.client_sent[kind] = ex.client_sent.get(kind, 0) + 1
                if kind in ("COMMAND_LONG", "COMMAND_INT"):
                    ex.client_commands.append((msg.command, msg.param1))
                continue
            ex.sysids.add((msg.get_srcSystem(), msg.get_srcComponent()))
            if msg.get_msgbuf()[0] != 0xFD:  # MAVLink 2 frames start with 0xFD
                ex.mavlink1 += 1
            if msg.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1:
                continue
            ex.sent[kind] = ex.sent.get(kind, 0) + 1
            t = getattr(msg, "time_boot_ms", None)
            if t is not None:
                lo, hi = boot_ms.get(kind, (t, t))
                boot_ms[kind] = (min(lo, t), max(hi, t))
                counts[kind] = counts.get(kind, 0) + 1
            if kind == "HEARTBEAT":
                ex.heartbeat = ex.heartbeat or msg
                mode = decode_custom_mode(msg.custom_mode)
                label = mode.label if mode else f"custom_mode {msg.custom_mode:#x}"
                if not ex.modes or ex.modes[-1] != label:
                    ex.modes.append(label)
                armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                armed_seen |= armed
                if not ex.armed or ex.armed[-1] != armed:
                    ex.armed.append(armed)
                ex.base_modes[(label, armed)] = msg.base_mode
            elif kind == "EXTENDED_SYS_STATE":
                if not ex.landed or ex.landed[-1] != msg.landed_state:
                    ex.landed.append(msg.landed_state)
            elif kind == "COMMAND_ACK":
                ex.acks.append((msg.command, msg.result))
            elif kind == "STATUSTEXT":
                ex.statustexts.append((msg.severity, msg.text))
            elif kind == "PARAM_VALUE":
                ex.params[msg.param_id] = (msg.param_value, msg.param_type)
                ex.param_count = msg.param_count
            elif kind == "SYS_STATUS":
                ex.health_bits |= {1 << i for i in range(32) if msg.onboard_control_sensors_health & (1 << i)}
                ex.health_always &= msg.onboard_control_sensors_health
                if not armed_seen:
                    ex.health_ok_before_arm = msg.onboard_control_sensors_health
            elif kind == "HOME_POSITION":
                ex.home = msg
            elif kind == "AUTOPILOT_VERSION":
                ex.version = msg
    ex.lost_frames = sum(max(seen) - min(seen) + 1 - len(set(seen)) for seen in seqs.values())
    lo, hi = boot_ms.get("ATTITUDE", (0, 0))
    ex.span_s = (hi - lo) / 1000.0
    if ex.span_s > 0:  # every message counted over the autopilot's own time
        ex.rates_hz = {kind: n / ex.span_s for kind, n in ex.sent.items()}
    return ex


def _note_sequence(seen: list[int], seq: int) -> None:
    """Append a frame's sequence number (0-255), unwrapped to the count nearest the last one:
    frames from an autopilot's threads may arrive a few places out of order, which is no loss."""
    if not seen:
        seen.append(seq)
        return
    step = (seq - seen[-1]) % 256
    seen.append(seen[-1] + (step - 256 if step >= 128 else step))


def probe(listen_port: int, timeout_s: float = 20.0) -> dict:
    """What plain pymavlink sees where MAVSDK never asks: answers to refused and unknown requests.
    Listens where the autopilot sends (before the MAVSDK scenario); returns name -> answer."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{listen_port}", source_system=245, source_component=190)
    out = {}
    try:
        hb = conn.wait_heartbeat(timeout=timeout_s)
        assert hb is not None, f"no heartbeat on {listen_port} within {timeout_s} s"
        target = (hb.get_srcSystem(), 1)

        def ack(command, *params, wait_s=3.0):
            p = list(params) + [0.0] * (7 - len(params))
            conn.mav.command_long_send(*target, command, 0, *p)
            end = time.monotonic() + wait_s
            while time.monotonic() < end:
                m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
                if m is not None and m.command == command:
                    return m.result
            return None

        def answer(kind, wait_s=1.5, cond=lambda m: True):
            end = time.monotonic() + wait_s
            while time.monotonic() < end:
                m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
                if m is not None and cond(m):
                    return m
            return None

        out["unknown command 31000"] = ack(31000)
        out["OFFBOARD without setpoints"] = ack(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        out["REQUEST_MESSAGE unknown id 9999"] = ack(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999)
        out["SET_MESSAGE_INTERVAL ATTITUDE 10 Hz"] = ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 100000)
        conn.mav.command_long_send(*target, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0)
        mi = answer("MESSAGE_INTERVAL", cond=lambda m: m.message_id == 30)
        out["GET_MESSAGE_INTERVAL ATTITUDE"] = None if mi is None else mi.interval_us
        out["SET_MESSAGE_INTERVAL ATTITUDE default"] = ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0)
        out["NAV_LAND on the ground, disarmed"] = ack(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        out["ARM in AUTO.LAND"] = ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        out["DO_SET_MODE AUTO.LOITER"] = ack(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3)
        out["DO_SET_MODE AUTO.MISSION without a mission"] = ack(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4)
        out["DO_SET_MODE AUTO.LOITER again"] = ack(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3)
        out["MISSION_START without a mission"] = ack(mavlink.MAV_CMD_MISSION_START, 0, 0)
        out["REQUEST_MESSAGE GPS_GLOBAL_ORIGIN"] = ack(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        out["GET_HOME_POSITION"] = ack(mavlink.MAV_CMD_GET_HOME_POSITION)
        conn.mav.param_set_send(*target, b"COM_OBL_RC_ACT", 4.0, mavlink.MAV_PARAM_TYPE_REAL32)  # an INT32 sent as REAL32
        pv = answer("PARAM_VALUE", cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
        out["PARAM_SET INT32 as REAL32"] = None if pv is None else pv.param_type
        out["DISARM when disarmed"] = ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        conn.mav.param_request_read_send(*target, b"NO_SUCH_PARAM", -1)
        out["PARAM_REQUEST_READ unknown name"] = answer("PARAM_VALUE", cond=lambda m: m.param_id == "NO_SUCH_PARAM") is not None
        conn.mav.mission_request_list_send(*target, 0)
        mc = answer("MISSION_COUNT")
        out["MISSION_REQUEST_LIST"] = None if mc is None else mc.count
    finally:
        conn.close()
    return out


async def scenario(grpc_port: int, notes: list, speed: float) -> None:
    """The scenario, in MAVSDK's words; every wait bounded (wall s, scaled by the speed factor)."""
    from mavsdk_grpc.offboard import PositionNedYaw

    def wall(sim_s: float) -> float:
        return sim_s / speed + 5.0

    drone = await connect(grpc_port, timeout=15.0)
    notes.append("connected")
    health = await first(drone.telemetry.health(), lambda h: h.is_armable and h.is_home_position_ok, wall(40.0))
    notes.append(f"health {health}")
    for name, stream in (("position", drone.telemetry.position()), ("attitude", drone.telemetry.attitude_euler()),
                         ("landed", drone.telemetry.landed_state()), ("home", drone.telemetry.home()),
                         ("battery", drone.telemetry.battery()), ("flight_mode", drone.telemetry.flight_mode()),
                         ("in_air", drone.telemetry.in_air())):  # fmt: skip
        notes.append(f"{name} {await first(stream, timeout=wall(5.0))}")
    notes.append(f"MIS_TAKEOFF_ALT {await drone.param.get_param_float('MIS_TAKEOFF_ALT')}")
    notes.append(f"COM_OF_LOSS_T {await drone.param.get_param_float('COM_OF_LOSS_T')}")
    await drone.action.set_takeoff_altitude(TAKEOFF_ALT_M)
    notes.append(f"takeoff altitude {await drone.action.get_takeoff_altitude()}")
    await drone.action.arm()
    notes.append("armed")
    await drone.action.takeoff()
    notes.append("takeoff")
    await first(drone.telemetry.position(), lambda p: p.relative_altitude_m > TAKEOFF_ALT_M - 0.5, wall(30.0))
    mode = await first(drone.telemetry.flight_mode(), lambda m: m.name == "HOLD", wall(15.0))
    notes.append(f"at altitude, {mode}")
    pv = await first(drone.telemetry.position_velocity_ned(), timeout=wall(5.0))
    here = pv.position
    sp = PositionNedYaw(here.north_m + 1.0, here.east_m, here.down_m, 0.0)
    await drone.offboard.set_position_ned(sp)
    await drone.offboard.start()
    notes.append("offboard")
    t_end = time.monotonic() + OFFBOARD_S / speed
    while time.monotonic() < t_end:
        await drone.offboard.set_position_ned(sp)
        await asyncio.sleep(0.05)
    notes.append(f"offboard at {await first(drone.telemetry.position_velocity_ned(), timeout=wall(5.0))}")
    await drone.offboard.stop()
    notes.append("offboard stopped")
    await drone.action.land()
    notes.append("land")
    await first(drone.telemetry.landed_state(), lambda s: s.name == "ON_GROUND", wall(40.0))
    await first(drone.telemetry.armed(), lambda a: not a, wall(15.0))
    notes.append("landed and disarmed")


def fly(listen_port: int, speed: float, timeout_s: float) -> Exchange:
    """Run the scenario through a recording relay on listen_port (where the autopilot sends)."""
    client_port = free_ports(1)
    notes: list = []
    with Relay(listen_port, client_port, record=True) as relay, mavsdk_server(client_port) as (srv, grpc_port):
        try:
            asyncio.run(asyncio.wait_for(scenario(grpc_port, notes, speed), timeout_s))
        except Exception as exc:  # the exchange so far still says what went wrong
            notes.append(f"FAILED after {notes[-1] if notes else 'nothing'}: {exc!r}")
        time.sleep(TAIL_S)  # what the autopilot sent as the scenario ended (PX4's "Disarmed by landing" follows the disarm)
        ex = exchange(relay.records)
        ex.events = notes
        ex.records = relay.records
    return ex


@contextlib.contextmanager
def px4_sih(instance: int, speed: float, binary=None):
    """Real PX4 SITL with its SIH physics (airframe 10040), instance `instance`, in its own
    temporary folder (bridge.sitl's private runtime, which keeps the API link on 14540 + N);
    stopped by its pid on exit. Yields (process, API port)."""
    from arsquad.sim.vehicle import load_vehicle
    from bridge.sitl.px4_process import Px4Process

    class Px4Sih(Px4Process):
        def environment(self) -> dict[str, str]:
            env = super().environment()
            env.update(PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx")
            return env

    if binary is None:
        from real_autopilots import px4_binary

        binary = px4_binary()
    proc = Px4Sih(binary, load_vehicle("x500"), instance, speed_factor=speed)
    proc.start()
    try:
        yield proc, proc.api_port
    finally:
        proc.stop()


@contextlib.contextmanager
def arsquad_sim(speed: float):
    """`arsquad sim` (x500) sending its API link to a free port; yields (process, that port)."""
    port = free_ports(1)
    with subprocess_vehicle("--mavlink", f"udpout:127.0.0.1:{port}", "--speed", f"{speed:g}") as p:
        yield p, port


def describe(ex: Exchange) -> str:
    """The exchange as text, for manual runs."""
    lines = [f"sysids {sorted(ex.sysids)}, MAVLink 1 frames {ex.mavlink1}, frames {ex.frames}, lost {ex.lost_frames}"]
    lines.append("modes " + " -> ".join(ex.modes))
    lines.append(f"landed {ex.landed}, armed {ex.armed}")
    lines.append(f"acks {ex.acks}")
    lines.append(f"client commands {ex.client_commands}")
    lines.append(f"client sent {dict(sorted(ex.client_sent.items()))}")
    lines.append("rates " + ", ".join(f"{k} {v:.1f}" for k, v in sorted(ex.rates_hz.items())))
    lines.append(f"sent {dict(sorted(ex.sent.items()))}")
    lines.append(f"params {ex.params} (count {ex.param_count})")
    lines.append(f"health before arm {ex.health_ok_before_arm:#x}, ever {sum(ex.health_bits):#x}")
    lines.append(f"home {ex.home}")
    lines.append(f"version {ex.version}")
    lines.append(f"heartbeat {ex.heartbeat}")
    lines += [f"statustext {s} {t}" for s, t in ex.statustexts]
    lines += [f"note {n}" for n in ex.events]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    which = argv[0] if argv else "sim"
    speed = float(os.environ.get("SPEED", "4"))
    t0 = time.monotonic()
    if which == "px4":
        with px4_sih(int(argv[1]), speed) as (proc, port):
            try:
                probes = probe(port)
                ex = fly(port, speed, 240.0)
            finally:
                print(proc.log_tail(30))
    else:
        with arsquad_sim(speed) as (proc, port):
            probes = probe(port)
            ex = fly(port, speed, 240.0)
    print(describe(ex))
    print("\n".join(f"probe {k}: {v}" for k, v in probes.items()))
    if os.environ.get("DUMP"):
        import pickle

        Path(os.environ["DUMP"]).write_bytes(pickle.dumps(ex.records))
    print(f"wall {time.monotonic() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
