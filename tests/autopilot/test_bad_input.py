"""Bad input never takes the vehicle down: thousands of broken, foreign and out-of-range packets
thrown at a flying vehicle are dropped or refused (with the right ACK where one is owed),
counted and logged once per kind, and the vehicle holds its mode and position."""

from __future__ import annotations

import logging
import random
import socket
import struct
import time

import numpy as np
from conftest import NAN, inprocess_vehicle
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics
from arsquad.sim.layout import S
from arsquad.sim.vehicle import load_vehicle
from bridge.links import decode_datagram
from bridge.modes import Mode, encode_custom_mode

N = 400  # packets per kind


def frames_of(msgs, sysid=255, compid=190, mavlink1=False) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    out = []
    for m in msgs:
        out.append(m.pack(mav, force_mavlink1=mavlink1))
        mav.seq = (mav.seq + 1) % 256
    return out


def unknown_msgid_frame(rng: random.Random) -> bytes:
    payload = bytes(rng.randrange(256) for _ in range(12))
    msgid = 50000 + rng.randrange(1000)  # no such message in the common dialect
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 255, 190, msgid & 0xFFFF, msgid >> 16)
    return header + payload + b"\x00\x00"


def test_decode_datagram_names_every_kind():
    good = frames_of([mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)])[0]
    assert decode_datagram(good)[0].get_type() == "HEARTBEAT"
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    assert "CRC" in decode_datagram(bad_crc)[0].reason
    assert decode_datagram(good[:-3])[-1].reason == "truncated"
    assert decode_datagram(frames_of([mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)], mavlink1=True)[0])[0].reason == "mavlink1"
    assert decode_datagram(unknown_msgid_frame(random.Random(0)))[0].get_type().startswith("UNKNOWN")
    assert decode_datagram(b"\x01\x02garbage")[0].get_type() == "BAD_DATA"
    # a datagram ending inside a frame does not spoil the next datagram (one parser per datagram)
    assert decode_datagram(good[:5])[-1].reason == "truncated"
    assert [m.get_type() for m in decode_datagram(good)] == ["HEARTBEAT"]
    assert [m.get_type() for m in decode_datagram(good + good)] == ["HEARTBEAT", "HEARTBEAT"]


def test_flood_a_flying_vehicle(caplog):
    v = load_vehicle("x500")
    start = dynamics.hover_state(v, position_enu_m=(0.0, 0.0, 5.0))[0]
    rng = random.Random(4)
    with caplog.at_level(logging.WARNING, logger="bridge"), inprocess_vehicle(initial_state=start, hold_until_armed=True) as iv:
        gcs, veh = iv.gcs, iv.vehicle
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        time.sleep(1.0)
        p0 = veh.state[S.POS].copy()
        assert np.linalg.norm(p0 - start[S.POS]) < 0.02  # holding where it was released
        (vehicle_addr,) = gcs.conn.clients
        good_hb = frames_of([mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)])[0]
        packets: dict[str, list[bytes]] = {
            "random": [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 280))) for _ in range(N)],
            "bad_crc": [],
            "truncated": [],
            "unknown_msgid": [unknown_msgid_frame(rng) for _ in range(N)],
            "mavlink1": frames_of([mavlink.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)] * N, mavlink1=True),
            # for someone else: a kill command and setpoints addressed to system 9
            "other_sysid": frames_of(
                [mavlink.MAVLink_command_long_message(9, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)] * (N // 2)
                + [mavlink.MAVLink_set_attitude_target_message(0, 9, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.0)] * (N // 2)),
            "nan_setpoint": frames_of(
                [mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b100111111000, NAN, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0)] * (N // 2)
                + [mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], NAN, 0, 0, 0.5)] * (N // 2)),
            "out_of_range_setpoint": frames_of(
                [mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 7.0)] * (N // 2)
                + [mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [2.0, 0, 0, 0, 0, 0, 0, 0])] * (N // 2)),
        }  # fmt: skip
        for f in frames_of([mavlink.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0)] * N):
            packets["bad_crc"].append(f[:-2] + bytes([f[-2] ^ 0x5A, f[-1]]))
        for f in frames_of([mavlink.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)] * N):
            packets["truncated"].append(f[: rng.randrange(3, len(f) - 1)])
        # commands with NaN / out-of-range parameters: refused, each with one DENIED ACK
        refused = frames_of(
            [mavlink.MAVLink_command_long_message(1, 1, 176, 0, NAN, 4, 3, 0, 0, 0, 0)] * 50
            + [mavlink.MAVLink_command_long_message(1, 1, 400, 0, 5, 0, 0, 0, 0, 0, 0)] * 50
            + [mavlink.MAVLink_command_long_message(1, 1, 511, 0, NAN, 1000, 0, 0, 0, 0, 0)] * 50
        )  # fmt: skip
        everything = [p for ps in packets.values() for p in ps]
        rng.shuffle(everything)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for i, p in enumerate(everything):
                s.sendto(p, vehicle_addr)
                if i % 25 == 0:
                    time.sleep(0.002)  # a flood, not a test of the kernel's socket buffer (rmem_max)
            s.sendto(good_hb, vehicle_addr)
        gcs.drain()
        for f in refused:
            gcs.conn.write(f)
        acks = [m for m in gcs.collect(2.0, "COMMAND_ACK")]
        assert len(acks) == 150 and {a.result for a in acks} == {mavlink.MAV_RESULT_DENIED}
        assert all((a.target_system, a.target_component) == (255, 190) for a in acks)
        time.sleep(0.5)
        # it flies on: same mode, armed, where it was
        hb = gcs.heartbeat_mode()
        assert hb.custom_mode == encode_custom_mode(Mode.AUTO_LOITER) and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert veh.armed and veh.mode is Mode.AUTO_LOITER
        assert np.linalg.norm(veh.state[S.POS] - p0) < 0.05 and iv.thread.is_alive()
        counts = dict(veh.bad_input)
    for kind in ("bad_crc", "truncated", "unknown_msgid", "mavlink1", "other_sysid", "nan_setpoint", "out_of_range_setpoint"):
        assert counts.get(kind, 0) >= len(packets[kind]), (kind, counts)
    assert counts["bad_command_param"] == 150
    assert counts.get("bad_prefix", 0) > N // 2  # most random datagrams start with a non-magic byte
    # logged once per kind, not once per packet
    logged = [r.getMessage() for r in caplog.records if "dropped" in r.getMessage()]
    kinds = [m.split("dropped ")[1].split(":")[0] for m in logged]
    assert sorted(kinds) == sorted(set(kinds)) and set(kinds) == set(counts)
