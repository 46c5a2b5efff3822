"""MAVLink 2 framing for the lockstep servers' per-step messages, without pymavlink objects (pure).

pymavlink builds an object per message and checksums it byte by byte in Python: at PX4's 250 Hz
lockstep run 10x faster than real time that was a fifth of the server's time. Here a message of
one class is packed from its field values by a pre-built struct (the class's own wire layout,
`cls.unpacker`), framed as pymavlink frames it (MAVLink 2, unsigned, trailing zero bytes of the
payload dropped) and checksummed in C; tests/sitl/test_mavlink_wire.py holds the bytes equal to
pymavlink's. One message class is decoded the same way (`Deframer`): what the server reads every
step (HIL_ACTUATOR_CONTROLS); every other frame goes to pymavlink whole.

The checksum is MAVLink's CRC-16/MCRF4XX (X.25: polynomial 0x1021 reflected, initial 0xFFFF, no
final XOR) over the frame after its magic byte, then the class's crc_extra. It is the bit mirror
of CRC-16/XMODEM (binascii.crc_hqx, the same polynomial unreflected) over bit-mirrored bytes
with the same (mirror-symmetric) initial value.
"""

from __future__ import annotations

import binascii
import struct

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid low 16, msgid high 8
HEADER_V2_SIZE = 10
HEADER_V1_SIZE = 6
CRC_SIZE = 2
SIGNATURE_SIZE = 13
IFLAG_SIGNED = 0x01

_MIRROR8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))
_CRC = struct.Struct("<H")


def x25crc(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX of `data`, continuing from `crc` (pymavlink's x25crc)."""
    mirrored = binascii.crc_hqx(data.translate(_MIRROR8), _mirror16(crc))
    return _mirror16(mirrored)


def _mirror16(v: int) -> int:
    return (_MIRROR8[v & 0xFF] << 8) | _MIRROR8[v >> 8]


def wire_order(cls) -> tuple[tuple[int, int], ...]:
    """(field index in the constructor's order, array length or 0) of each field of message class
    `cls` in its wire order (largest type first, `cls.ordered_fieldnames`, whose positions
    `cls.array_lengths` follows), which is the order `cls.unpacker` packs."""
    return tuple((cls.fieldnames.index(name), n) for name, n in zip(cls.ordered_fieldnames, cls.array_lengths))


class Packer:
    """Frames messages of one pymavlink message class from their field values, in the order of
    the class's constructor (arrays as sequences): the bytes `cls(*values).pack(mav)` gives for a
    MAVLink 2 link `mav` without signing, with `mav.seq == seq`."""

    def __init__(self, cls, src_system: int, src_component: int) -> None:
        self.cls = cls
        self._body = struct.Struct("<" + cls.unpacker.format.lstrip("<"))
        self._order = wire_order(cls)
        self._plain = all(n == 0 for _, n in self._order) and [i for i, _ in self._order] == list(range(len(self._order)))
        self._crc_extra = bytes([cls.crc_extra])
        msgid = cls.id
        # the header after its length byte, without seq: incompat 0, compat 0, then seq goes here
        self._ids = bytes([src_system, src_component, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16])

    def wire_values(self, values) -> tuple:
        """`values` (the constructor's order) flattened in wire order: what cls.unpacker packs."""
        if self._plain:
            return tuple(values)
        out = []
        for i, n in self._order:
            if n:
                out.extend(values[i])
            else:
                out.append(values[i])
        return tuple(out)

    def pack(self, seq: int, values) -> bytes:
        """One frame of this class with sequence number `seq` (0..255)."""
        payload = self._body.pack(*(values if self._plain else self.wire_values(values))).rstrip(b"\0") or b"\0"
        frame = bytes((MAGIC_V2, len(payload), 0, 0, seq)) + self._ids + payload
        return frame + _CRC.pack(x25crc(frame[1:] + self._crc_extra))


class Deframer:
    """Splits a byte stream into MAVLink frames; the frames of message class `fast_cls` (MAVLink 2,
    unsigned or signed, CRC checked) are decoded here into their field values in wire order,
    every other frame is handed back whole for pymavlink to parse (and bytes that start no frame
    too, as one chunk: pymavlink reports them as BAD_DATA)."""

    def __init__(self, fast_cls) -> None:
        self.fast_id = fast_cls.id
        self._body = struct.Struct("<" + fast_cls.unpacker.format.lstrip("<"))
        self._crc_extra = bytes([fast_cls.crc_extra])
        self._buf = b""

    def feed(self, data: bytes) -> list:
        """Frames completed by `data`, in order: a tuple of field values (wire order) for each
        fast-class frame with a good CRC, bytes for anything else (other frames, a fast-class
        frame whose CRC is wrong, bytes between frames)."""
        buf = self._buf + data if self._buf else data
        out = []
        i, n = 0, len(buf)
        junk_from = None
        while i < n:
            magic = buf[i]
            if magic == MAGIC_V2:
                if n - i < HEADER_V2_SIZE:
                    break
                plen = buf[i + 1]
                end = i + HEADER_V2_SIZE + plen + CRC_SIZE + (SIGNATURE_SIZE if buf[i + 2] & IFLAG_SIGNED else 0)
            elif magic == MAGIC_V1:
                if n - i < 2:
                    break
                end = i + HEADER_V1_SIZE + buf[i + 1] + CRC_SIZE
            else:
                if junk_from is None:
                    junk_from = i
                i += 1
                continue
            if end > n:
                break
            if junk_from is not None:
                out.append(buf[junk_from:i])
                junk_from = None
            out.append(self._decode(buf, i, end) if magic == MAGIC_V2 else buf[i:end])
            i = end
        if junk_from is not None:
            out.append(buf[junk_from:i])
        self._buf = buf[i:]
        return out

    def _decode(self, buf: bytes, start: int, end: int):
        plen = buf[start + 1]
        msgid = buf[start + 7] | (buf[start + 8] << 8) | (buf[start + 9] << 16)
        if msgid != self.fast_id:
            return buf[start:end]
        body_end = start + HEADER_V2_SIZE + plen
        (crc,) = _CRC.unpack_from(buf, body_end)
        if x25crc(buf[start + 1 : body_end] + self._crc_extra) != crc:
            return buf[start:end]  # pymavlink counts it as bad
        payload = buf[start + HEADER_V2_SIZE : body_end]
        if plen < self._body.size:
            payload = payload + bytes(self._body.size - plen)  # MAVLink 2 dropped trailing zeros
        return self._body.unpack_from(payload)
