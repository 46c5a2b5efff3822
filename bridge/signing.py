"""MAVLink 2 message signing (https://mavlink.io/en/guide/message_signing.html), for both sides.

A signed frame has incompat flag 0x01 and 13 more bytes: link id (1), timestamp (6, little
endian, 10 us units since 2015-01-01 00:00 UTC) and the first 6 bytes of
SHA-256(secret key + the frame up to and including the timestamp). The key is 32 bytes, kept in
a file as 64 hex characters (`load_key`).

`SignatureCheck` is the receiving side's rule (pure: given the clock's timestamp): a frame is
accepted when its signature is right and its timestamp is newer than the last one accepted on
the same stream (link, source system, source component, link id), or, for a new stream, at most
one minute older than the local timestamp; unsigned frames only for the ids MAVLink lets through
unsigned (RADIO_STATUS and RADIO, which SiK radios inject). Unlike pymavlink's own check, a
frame with a bad signature never advances a stream's timestamp. Signing what we send is
pymavlink's packer's job (`enable_outgoing`), with its timestamp kept at least the clock's.
"""

from __future__ import annotations

import hashlib
import re
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
EPOCH_2015_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
NEW_STREAM_MAX_AGE = 60 * 100_000  # one minute, in 10 us units
KEY_LEN = 32
# what MAVLink allows unsigned: the radio's own status (a SiK radio cannot sign what it injects)
ALLOWED_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, 166})  # 166: ardupilotmega's RADIO

# rejection kinds, counted in the vehicle's bad input
UNSIGNED, BAD_SIGNATURE, REPLAY = "signing_unsigned", "signing_bad_signature", "signing_replay"


def timestamp_now(unix_s: float | None = None) -> int:
    """The signing timestamp of `unix_s` (default now): 10 us units since 2015-01-01 UTC."""
    unix_s = time.time() if unix_s is None else unix_s
    return max(0, int((unix_s - EPOCH_2015_UNIX_S) * 100_000))


def parse_key(text: str) -> bytes:
    """The 32-byte secret from 64 hex characters (surrounding white space allowed)."""
    s = text.strip()
    if not re.fullmatch(r"[0-9a-fA-F]{64}", s):
        raise ValueError(f"expected the 32-byte key as 64 hex characters, got {len(s)} characters"
                         + ("" if re.fullmatch(r"[0-9a-fA-F]*", s) else " (not all hex)"))  # fmt: skip
    return bytes.fromhex(s)


def load_key(path: str | Path) -> bytes:
    """The key in file `path` (ValueError naming the file: missing, unreadable, not 64 hex)."""
    try:
        text = Path(path).read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"signing key file {path}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        return parse_key(text)
    except ValueError as exc:
        raise ValueError(f"signing key file {path}: {exc}") from None


def signature(key: bytes, signed_part: bytes) -> bytes:
    """The 6-byte signature of a frame whose bytes up to the timestamp are `signed_part`."""
    return hashlib.sha256(key + signed_part).digest()[:6]


def signature_block(frame: bytes) -> tuple[int, int, bytes] | None:
    """(link id, timestamp, signature) of a signed MAVLink 2 frame; None when it is unsigned."""
    if len(frame) < 10 + 2 + SIGNATURE_LEN or frame[0] != mavlink.PROTOCOL_MARKER_V2 or not frame[2] & IFLAG_SIGNED:
        return None
    block = frame[-SIGNATURE_LEN:]
    return block[0], int.from_bytes(block[1:7], "little"), bytes(block[7:])


class SignatureCheck:
    """The receiving side's rule (module docstring). `check(frame, msg_id, src, link)` returns
    None when the frame is accepted, else the rejection kind."""

    def __init__(self, key: bytes, allowed_unsigned: frozenset = ALLOWED_UNSIGNED) -> None:
        if len(key) != KEY_LEN:
            raise ValueError(f"a signing key has {KEY_LEN} bytes, got {len(key)}")
        self.key = key
        self.allowed_unsigned = allowed_unsigned
        self.streams: dict[tuple, int] = {}  # (link, sysid, compid, link id) -> last accepted timestamp
        self.local_timestamp = 0

    def check(self, frame: bytes, msg_id: int, src: tuple[int, int], link=0, now: int | None = None) -> str | None:
        self.local_timestamp = max(self.local_timestamp, timestamp_now() if now is None else now)
        block = signature_block(frame)
        if block is None:
            return None if msg_id in self.allowed_unsigned else UNSIGNED
        link_id, ts, sig = block
        if signature(self.key, bytes(frame[:-6])) != sig:
            return BAD_SIGNATURE
        stream = (link, src[0], src[1], link_id)
        last = self.streams.get(stream)
        if (ts <= last) if last is not None else (ts + NEW_STREAM_MAX_AGE < self.local_timestamp):
            return REPLAY
        self.streams[stream] = ts
        self.local_timestamp = max(self.local_timestamp, ts)  # as the spec: follow the newest accepted
        return None

    def check_message(self, msg, link=0, now: int | None = None) -> str | None:
        """`check` on a decoded pymavlink message (its bytes as received)."""
        return self.check(bytes(msg.get_msgbuf()), msg.get_msgId(), (msg.get_srcSystem(), msg.get_srcComponent()), link, now)


def enable_outgoing(packer: mavlink.MAVLink, key: bytes, link_id: int) -> None:
    """Sign everything `packer` packs, with `link_id`; call `advance_timestamp` before packing."""
    packer.signing.secret_key = key
    packer.signing.link_id = link_id
    packer.signing.sign_outgoing = True
    advance_timestamp(packer)


def advance_timestamp(packer: mavlink.MAVLink) -> None:
    """Keep the packer's timestamp at least the clock's (pymavlink adds 1 per frame): monotonic."""
    packer.signing.timestamp = max(packer.signing.timestamp, timestamp_now())
