"""bridge.sitl.mavlink_wire: the per-step frames are pymavlink's bytes, field for field; the
deframer splits a stream as pymavlink parses it."""

import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc_slow

from arsquad.sim.vehicle import load_vehicle
from bridge.sitl import mavlink_wire as mw
from bridge.sitl.px4_airframe import vehicle_motor_map
from bridge.sitl.px4_server import SIM_COMPID, SIM_SYSID, STEP_US, Px4Sim, Px4SimServer

X500 = load_vehicle("x500")
CLASSES = [
    mavlink.MAVLink_hil_sensor_message,
    mavlink.MAVLink_hil_gps_message,
    mavlink.MAVLink_hil_state_quaternion_message,
    mavlink.MAVLink_hil_actuator_controls_message,
    mavlink.MAVLink_command_ack_message,
    mavlink.MAVLink_heartbeat_message,
]
_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
           "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint64_t": (0, 2**64 - 1)}  # fmt: skip


def _random_values(cls, r: random.Random, zeros: bool) -> tuple:
    """Constructor-order values of every field of cls; `zeros`: mostly zeros (trailing zero bytes)."""

    def one(kind):
        if zeros and r.random() < 0.7:
            return 0.0 if kind in ("float", "double") else 0
        if kind in ("float", "double"):
            return float(np.float32(r.uniform(-1e4, 1e4)))
        lo, hi = _RANGES[kind]
        return r.randint(lo, hi)

    out = []
    for name, kind in zip(cls.fieldnames, cls.fieldtypes):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        out.append([one(kind) for _ in range(n)] if n else one(kind))
    return tuple(out)


def test_crc_is_pymavlinks_x25():
    r = random.Random(1)
    for size in [0, 1, 2, 3, 31, 64, 255, 280]:
        data = bytes(r.randrange(256) for _ in range(size))
        assert mw.x25crc(data) == x25crc_slow(data).crc
        start = r.randrange(65536)
        slow = x25crc_slow()
        slow.crc = start
        slow.accumulate(data)
        assert mw.x25crc(data, start) == slow.crc


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_packer_gives_pymavlinks_bytes(cls):
    r = random.Random(cls.id)
    for k in range(300):
        sysid, compid = (SIM_SYSID, SIM_COMPID) if k % 2 else (r.randrange(256), r.randrange(256))
        mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        mav.seq = r.randrange(256)
        values = _random_values(cls, r, zeros=k % 3 == 0)
        assert mw.Packer(cls, sysid, compid).pack(mav.seq, values) == cls(*values).pack(mav), (k, values)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    all_zero = _random_values(cls, random.Random(0), zeros=True)
    all_zero = tuple([0] * len(v) if isinstance(v, list) else 0 for v in all_zero)
    assert mw.Packer(cls, 1, 1).pack(0, all_zero) == cls(*all_zero).pack(mav)  # one zero byte of payload stays


def test_packer_refuses_values_out_of_range():
    values = list(_random_values(mavlink.MAVLink_hil_gps_message, random.Random(2), zeros=False))
    values[7] = 70000  # vel is uint16
    with pytest.raises(Exception):
        mw.Packer(mavlink.MAVLink_hil_gps_message, 1, 1).pack(0, values)


def _stream(r: random.Random):
    """A byte stream as PX4 could send it, with junk and a corrupted frame; and its frames."""
    px4 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    chunks = []
    for k in range(200):
        kind = r.random()
        if kind < 0.7:
            c = [r.uniform(0, 1) for _ in range(4)] + [0.0] * 12
            m = mavlink.MAVLink_hil_actuator_controls_message(STEP_US * (k + 1), c, r.choice([1, 129]), 1)
        elif kind < 0.8:
            m = mavlink.MAVLink_heartbeat_message(0, 12, 128, 0, 0, 3)
        elif kind < 0.9:
            m = mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, 5000, 0, 0, 0, 0, 0)
        else:
            m = mavlink.MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3)
            chunks.append(m.pack(v1, force_mavlink1=True))
            v1.seq = (v1.seq + 1) % 256
            continue
        frame = bytearray(m.pack(px4))
        px4.seq = (px4.seq + 1) % 256
        if k in (50, 120):
            frame[-1] ^= 0xFF  # a bad CRC
        chunks.append(bytes(frame))
        if k == 80:
            chunks.append(b"\x01\x02junk")
    return b"".join(chunks)


def test_deframer_splits_the_stream_as_pymavlink_parses_it():
    r = random.Random(3)
    stream = _stream(r)
    reference = mavlink.MAVLink(None)
    reference.robust_parsing = True
    expected = [m for m in reference.parse_buffer(stream)]
    for trial in range(3):  # fed in random pieces
        deframer = mw.Deframer(mavlink.MAVLink_hil_actuator_controls_message)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        got = []
        i = 0
        while i < len(stream):
            n = r.randint(1, 200)
            for item in deframer.feed(stream[i : i + n]):
                if type(item) is tuple:
                    got.append(("HIL_ACTUATOR_CONTROLS", item))
                else:
                    got += [(m.get_type(), m) for m in parser.parse_buffer(item) or []]
            i += n
        good = [m for m in expected if m.get_type() != "BAD_DATA"]
        assert [k for k, _ in got if k != "BAD_DATA"] == [m.get_type() for m in good]
        assert sum(k == "BAD_DATA" for k, _ in got) >= 3  # the two bad CRCs and the junk
        for (kind, item), m in zip([g for g in got if g[0] != "BAD_DATA"], good):
            if kind == "HIL_ACTUATOR_CONTROLS":
                assert (item[0], list(item[2:18]), item[18], item[1]) == (m.time_usec, list(m.controls), m.mode, m.flags)
            else:
                assert item.get_msgbuf() == m.get_msgbuf()


def test_the_server_sends_what_the_pymavlink_path_sends():
    """Px4SimServer.step_frames/take (the per-step path) against Px4Sim.outgoing/receive packed
    and parsed by pymavlink, step by step on one seeded flight, bytes equal."""
    fast_sim = Px4Sim(X500, vehicle_motor_map(X500))
    server = Px4SimServer(fast_sim)  # opens nothing
    ref_sim = Px4Sim(X500, vehicle_motor_map(X500))
    mav = mavlink.MAVLink(None, srcSystem=SIM_SYSID, srcComponent=SIM_COMPID)
    px4 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    u0 = X500.hover_motor_command
    for k in range(400):
        answer = b""
        if k == 5:
            ask = mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, 5000, 0, 0, 0, 0, 0)
            answer += ask.pack(px4)
        fast = server.step_frames()
        ref = b""
        for m in ref_sim.outgoing():
            ref += m.pack(mav)
            mav.seq = (mav.seq + 1) % 256
        assert fast == ref, k
        c = [u0 * (1.1 + 0.02 * np.sin(0.05 * k * (i + 1))) for i in range(4)] + [0.0] * 12
        answer += mavlink.MAVLink_hil_actuator_controls_message(fast_sim.t_us, c, 129, 1).pack(px4)
        replies = server.take(answer)
        ref_replies = [r for m in parser.parse_buffer(answer) for r in ref_sim.receive(m)]
        assert [m.get_type() for m in replies] == [m.get_type() for m in ref_replies] == (["COMMAND_ACK"] if k == 5 else [])
        ref = b""
        for m in ref_replies:  # the server numbers its replies in the same sequence
            ref += m.pack(mav)
            mav.seq = (mav.seq + 1) % 256
        assert server.reply_frames(replies) == ref
        fast_sim.advance()
        ref_sim.advance()
    assert fast_sim.armed and np.array_equal(fast_sim.state, ref_sim.state) and fast_sim.position_enu_m[2] > 0.5
