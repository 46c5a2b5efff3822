"""MAVLink 2 signing (`arsquad sim --signing-key FILE`): the key file, the receiving rule checked
against frames signed by pymavlink's own implementation (right key, wrong key, tampered,
replayed, old new stream, unsigned, RADIO_STATUS), the vehicle's signed output checked by
pymavlink's verifier, and over real sockets: pymavlink clients with the right key (answered), a
wrong key and none (ignored, counted), a captured signed packet replayed (rejected), and MAVProxy's
`signing` module reading the parameters (and, with a wrong passphrase, not)."""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import time
from pathlib import Path

import pytest
from conftest import PYTHON, ROOT, free_ports, run_mavproxy, subprocess_vehicle
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from bridge import signing
from bridge.links import Endpoint, Link, decode_datagram

KEY = hashlib.sha256(b"arsquad-test-passphrase").digest()
OTHER_KEY = hashlib.sha256(b"not-the-passphrase").digest()


def _signer(key: bytes, link_id: int = 0, timestamp: int | None = None, src=(255, 190)) -> mavlink.MAVLink:
    """A pymavlink packer that signs as pymavlink's setup_signing does."""
    mav = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.link_id = key, True, link_id
    mav.signing.timestamp = signing.timestamp_now() if timestamp is None else timestamp
    return mav


def _decoded(frame: bytes):
    (m,) = decode_datagram(frame)
    return m


def _heartbeat():
    return mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)


# ---- the key file -----------------------------------------------------------------------------
def test_key_file_round_trip_and_errors(tmp_path):
    good = tmp_path / "key"
    good.write_text(KEY.hex().upper() + "\n")
    assert signing.load_key(good) == KEY
    for text, message in [("ab" * 31, "64 hex characters, got 62"), ("zz" * 32, "not all hex"), ("", "got 0")]:
        (tmp_path / "bad").write_text(text)
        with pytest.raises(ValueError, match=message):
            signing.load_key(tmp_path / "bad")
    with pytest.raises(ValueError, match="signing key file .*nosuch"):
        signing.load_key(tmp_path / "nosuch")


@pytest.mark.parametrize("content,message", [("ab" * 31, "64 hex characters"), (None, "No such file")])
def test_sim_cli_bad_key_file_is_one_line_exit_2(tmp_path, content, message):
    path = tmp_path / "key.hex"
    if content is not None:
        path.write_text(content)
    p = subprocess.run([PYTHON, "-m", "bridge.autopilot.cli", "--signing-key", str(path)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2 and message in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


# ---- the receiving rule, against pymavlink's signing --------------------------------------------
def test_check_accepts_pymavlink_signed_frames_and_rejects_the_rest():
    now = signing.timestamp_now()
    check = signing.SignatureCheck(KEY)
    mav = _signer(KEY, link_id=2, timestamp=now)
    first = _heartbeat().pack(mav)
    second = _heartbeat().pack(mav)  # pymavlink adds 1 to the timestamp per frame
    assert signing.signature_block(first)[:2] == (2, now) and signing.signature_block(second)[1] == now + 1
    assert check.check_message(_decoded(first), now=now) is None
    assert check.check_message(_decoded(first), now=now) == signing.REPLAY  # the same frame again
    assert check.check_message(_decoded(second), now=now) is None
    assert check.check_message(_decoded(first), link=1, now=now) is None  # streams are per link
    # wrong key, a tampered byte (its CRC fixed up would not help: the signature covers it)
    assert check.check_message(_decoded(_heartbeat().pack(_signer(OTHER_KEY, timestamp=now + 10))), now=now) == signing.BAD_SIGNATURE
    tampered = bytearray(_heartbeat().pack(_signer(KEY, link_id=5, timestamp=now + 10)))
    tampered[-8] ^= 0x01  # a timestamp bit
    assert check.check(bytes(tampered), 0, (255, 190), now=now) == signing.BAD_SIGNATURE
    # a forged frame with a far-future timestamp does not advance the stream (pymavlink's does)
    forged = bytearray(_heartbeat().pack(_signer(KEY, link_id=2, timestamp=now + 10**9)))
    forged[-1] ^= 0xFF
    assert check.check(bytes(forged), 0, (255, 190), now=now) == signing.BAD_SIGNATURE
    assert check.check_message(_decoded(_heartbeat().pack(mav)), now=now) is None
    # a new stream more than a minute older than the local clock: rejected; within a minute: accepted
    old = _heartbeat().pack(_signer(KEY, link_id=7, timestamp=now - signing.NEW_STREAM_MAX_AGE - 100))
    assert check.check_message(_decoded(old), now=now) == signing.REPLAY
    recent = _heartbeat().pack(_signer(KEY, link_id=8, timestamp=now - signing.NEW_STREAM_MAX_AGE + 100))
    assert check.check_message(_decoded(recent), now=now) is None
    # unsigned: refused, except what MAVLink lets through unsigned (the radio's status)
    plain = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    assert check.check_message(_decoded(_heartbeat().pack(plain)), now=now) == signing.UNSIGNED
    radio = mavlink.MAVLink_radio_status_message(200, 190, 100, 80, 70, 0, 0).pack(plain)
    assert check.check_message(_decoded(radio), now=now) is None


def test_vehicle_link_signs_what_pymavlink_verifies():
    link = Link(Endpoint("udpout", "127.0.0.1", 1), 1, 1, signing_key=KEY, link_id=3)
    link._peers[("127.0.0.1", 1)] = None  # a peer to queue for; nothing is sent (no flush)
    t0 = signing.timestamp_now()
    for _ in range(5):
        link.send(_heartbeat())
    frames = link._queue[("127.0.0.1", 1)]
    verifier = mavlink.MAVLink(None)
    verifier.signing.secret_key = KEY
    stamps = []
    for f in frames:
        m = verifier.parse_char(f)  # pymavlink's own check: signature and increasing timestamp
        assert m is not None and m.get_type() == "HEARTBEAT" and m._signed and m._link_id == 3
        stamps.append(signing.signature_block(f)[1])
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert t0 <= stamps[0] <= signing.timestamp_now() + 10  # 10 us units since 2015, the clock's
    assert abs(signing.timestamp_now(1420070400 + 86400) - 86400 * 100_000) == 0


# ---- over real sockets ------------------------------------------------------------------------
def _client(port: int, key: bytes | None, source_system: int = 255):
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=source_system, source_component=190)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda mav, msg_id: False)
    return conn


def _drain(conn) -> None:
    end = time.monotonic() + 5.0  # what queued while other clients were served (bounded)
    while time.monotonic() < end and conn.recv_match(blocking=False) is not None:
        pass


def _ack(conn, cmd: int, timeout: float):
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=min(left, 0.2))
        if m is not None and m.command == cmd:
            return m
    return None


def _counts(output: str) -> dict:
    return {k: int(v) for k, v in re.findall(r"(signing_\w+) (\d+)", output)}


def test_signed_sim_answers_the_key_holder_only(tmp_path):
    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex())
    port = free_ports(1)
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    with subprocess_vehicle("--mavlink", f"udpin:127.0.0.1:{port}", "--signing-key", str(key_file)) as p:
        assert "MAVLink 2 signing" in p.ready_lines[0]
        good, wrong, plain = _client(port, KEY), _client(port, OTHER_KEY, 250), _client(port, None, 251)
        try:
            for c in (good, wrong, plain):
                c.mav.heartbeat_send(6, 8, 0, 0, 0)  # a udpin vehicle answers whoever talks to it
            hb = good.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert hb is not None and hb._signed and hb.get_srcSystem() == 1  # signed, checked by pymavlink
            # the wrong key's client drops everything the vehicle sends (pymavlink: bad signature)
            assert wrong.recv_match(type="HEARTBEAT", blocking=True, timeout=2) is None
            assert wrong.mav.signing.badsig_count > 0
            # the vehicle ignores the wrong key and the unsigned client
            for c in (wrong, plain):
                _drain(c)
                c.mav.command_long_send(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0)
            assert _ack(plain, arm, 1.5) is None
            # a signed ARM, captured as sent: accepted once, its replay rejected
            frame = mavlink.MAVLink_command_long_message(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0).pack(good.mav)
            _drain(good)
            good.write(frame)
            ack = _ack(good, arm, 3.0)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED and ack._signed
            _drain(good)
            good.write(frame)  # the same bytes again
            assert _ack(good, arm, 1.5) is None
            frame2 = mavlink.MAVLink_command_long_message(1, 1, arm, 0, 0, 0, 0, 0, 0, 0, 0).pack(good.mav)
            _drain(good)
            good.write(frame2)  # a new disarm, newer timestamp: accepted
            ack = _ack(good, arm, 3.0)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        finally:
            for c in (good, wrong, plain):
                c.close()
    counts = _counts(p.output)
    assert counts.get("signing_replay") == 1, p.output
    assert counts.get("signing_bad_signature", 0) >= 2 and counts.get("signing_unsigned", 0) >= 2, p.output


def _mavproxy(port: int, basedir: Path, passphrase: str, timeout_s: float) -> str:
    return run_mavproxy(port, basedir, "param,signing", f"signing key {passphrase}", "param fetch", timeout_s=timeout_s)


def test_mavproxy_signing_module_reads_parameters(tmp_path):
    """MAVProxy's `signing key PASSPHRASE` (key = SHA-256 of the passphrase, one word) against a signed
    vehicle: the parameter list arrives; with a wrong passphrase, nothing does."""
    from arsquad.sim.vehicle import load_vehicle
    from bridge.autopilot.params import ParamStore, default_specs

    n_params = len(ParamStore(default_specs(load_vehicle("x500"))))
    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex())
    port = free_ports(1)
    with subprocess_vehicle("--mavlink", f"udpout:127.0.0.1:{port}", "--signing-key", str(key_file)) as p:
        (tmp_path / "good").mkdir()
        out = _mavproxy(port, tmp_path / "good", "arsquad-test-passphrase", 40.0)
        assert "Setup signing key" in out and f"Received {n_params} parameters" in out, out
        (tmp_path / "bad").mkdir()
        out_bad = _mavproxy(port, tmp_path / "bad", "not-the-passphrase", 8.0)
        assert "Setup signing key" in out_bad and "Received" not in out_bad, out_bad
        # (MAVProxy itself still shows the vehicle: its allow_unsigned setting takes any frame in)
    counts = _counts(p.output)
    assert counts.get("signing_bad_signature", 0) >= 3, p.output  # the wrong key's heartbeats and requests


# ---- arsquad fly with the key -------------------------------------------------------------------
def _fly(port: int, key_file: Path, *extra: str, timeout_s: float = 150.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [PYTHON, "-m", "bridge.pilot.cli", str(ROOT / "policies" / "hover-x500-ctbr.yaml"), "--connect",
         f"udpin:127.0.0.1:{port}", "--signing-key", str(key_file), "--json", *extra],
        cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, env={**os.environ, "MAVLINK20": "1"},
    )  # fmt: skip


def test_fly_with_the_key_against_a_signed_sim_and_a_mismatched_key_names_signing(tmp_path):
    import json

    key_file, other = tmp_path / "key.hex", tmp_path / "other.hex"
    key_file.write_text(KEY.hex())
    other.write_text(OTHER_KEY.hex())
    port = free_ports(1)
    with subprocess_vehicle("--mavlink", f"udpout:127.0.0.1:{port}", "--lockstep", "--signing-key", str(key_file)) as p:
        flown = _fly(port, key_file, "--duration", "1")
        t0 = time.monotonic()
        refused = _fly(port, other, "--duration", "1", "--heartbeat-wait", "3", timeout_s=60.0)
        refused_s = time.monotonic() - t0
    assert flown.returncode == 0, flown.stderr[-2000:]
    summary = json.loads(flown.stdout.strip().splitlines()[-1])
    assert summary["lockstep"] is True and summary["steps"] == 50 and summary["success"] and summary["disarmed"]
    assert refused.returncode == 2 and refused_s < 30  # an error, not a hang
    last = refused.stderr.strip().splitlines()[-1]
    assert "MAVLink 2 signing" in last and "failed the check" in last, refused.stderr
    # every message of the pilot with the key was accepted (the other never got a heartbeat to answer)
    assert "sysid 1: no bad input" in p.output, p.output


def test_fly_bad_key_file_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "key.hex"
    bad.write_text("0123")
    p = _fly(free_ports(1), bad, timeout_s=60.0)
    assert p.returncode == 2 and "signing key file" in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
