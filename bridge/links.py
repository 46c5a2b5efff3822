"""MAVLink links: endpoint URLs, and transports that carry pymavlink's MAVLink 2 codec.

One URL form for every transport (like pymavlink's mavutil factory), `scheme:host:port` or
`scheme://host:port`, the host defaulting to 127.0.0.1 (loopback unless the user names another
address):
  udpout:HOST:PORT  send to HOST:PORT from an ephemeral port; replies come back to that port
                    (PX4 SITL's API and ground-station links; MAVSDK's `udpin://` listens there)
  udpin:HOST:PORT   bind HOST:PORT and talk to whoever sends to it (also `udp:`)
  tcp:HOST:PORT     connect to a TCP server, reconnecting every second while it is away
  tcpin:HOST:PORT   listen for TCP clients
Defaults, as PX4 SITL: udpout:127.0.0.1:14540 (APIs) and udpout:127.0.0.1:14550 (ground
stations). Vehicle i of `--count N` adds i to every port, except the default ground-station
port, which all instances share (as PX4 SITL does: one QGroundControl sees them all).

A link never raises on bad bytes: frames pymavlink cannot decode come out as BAD_DATA messages,
MAVLink 1 frames as BAD_DATA "mavlink1" (this vehicle speaks MAVLink 2 only) and a datagram
ending inside a frame as BAD_DATA "truncated". Constructors open no sockets; `open()` does.
"""

from __future__ import annotations

import errno
import logging
import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from bridge import signing
from bridge.endpoints import (  # noqa: F401  (re-exported: one place to import links from)
    API_PORT,
    DEFAULT_ENDPOINTS,
    DEFAULT_HOST,
    GCS_PORT,
    KINDS,
    Endpoint,
    parse_endpoint,
    vehicle_endpoints,
)

log = logging.getLogger("bridge.links")

MAX_DATAGRAMS_PER_READ = 512
MAX_DATAGRAM = 1400  # bytes: below the Ethernet MTU, as PX4's UDP links
MAX_UDP_PEERS = 8
TCP_RETRY_S = 1.0


# ---- transports -------------------------------------------------------------------------------
class Link:
    """One endpoint of one vehicle: a socket (or a few, for tcpin), MAVLink 2 packing with this
    vehicle's ids and its own sequence numbers, and robust parsing.

    Peers are addresses: a reply goes to the peer a message came from, a broadcast to all.
    With `signing_key`, every frame it sends is signed (MAVLink 2 signing, `link_id`, timestamps
    from the clock, monotonic); checking what arrives is the receiver's (bridge.signing)."""

    def __init__(self, endpoint: Endpoint, sysid: int, compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
                 signing_key: bytes | None = None, link_id: int = 0) -> None:  # fmt: skip
        self.endpoint = endpoint
        self._packer = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.signed = signing_key is not None
        if self.signed:
            signing.enable_outgoing(self._packer, signing_key, link_id)
        self._sock: socket.socket | None = None
        self._peers: dict = {}  # address -> socket to write to (UDP: the link's own socket)
        self._parsers: dict = {}  # stream parser per TCP connection
        self._tcp_next_try_s = 0.0
        self._queue: dict = {}  # peer address -> packed frames waiting for flush()
        self.sent = 0
        self.send_errors = 0

    # -- lifecycle
    def open(self) -> None:
        e = self.endpoint
        family = socket.AF_INET6 if ":" in e.host else socket.AF_INET
        if e.kind in ("udpout", "udpin"):
            s = socket.socket(family, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if e.kind == "udpin":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((e.host, e.port))
            else:  # an ephemeral port, on loopback when the peer is on loopback
                loopback = e.host in ("127.0.0.1", "::1", "localhost")
                s.bind((e.host if loopback else ("::" if family == socket.AF_INET6 else "0.0.0.0"), 0))
                self._peers[self._resolve(e.host, e.port)] = s
            s.setblocking(False)
            self._sock = s
        elif e.kind == "tcpin":
            s = socket.socket(family, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((e.host, e.port))
            s.listen(8)
            s.setblocking(False)
            self._sock = s
        else:
            self._sock = None  # tcp client: connects in poll()
            self.poll(time.monotonic())

    def close(self) -> None:
        for s in {id(s): s for s in self._peers.values()}.values():
            if s is not self._sock:
                _close(s)
        self._peers.clear()
        self._parsers.clear()
        if self._sock is not None:
            _close(self._sock)
            self._sock = None

    @staticmethod
    def _resolve(host: str, port: int):
        return socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0][4][:2]

    def sockets(self) -> list[socket.socket]:
        """What to select() on for reading."""
        out = [self._sock] if self._sock is not None else []
        if self.endpoint.kind in ("tcp", "tcpin"):
            out += [s for s in self._peers.values() if s is not self._sock]
        return out

    def poll(self, now_s: float) -> None:
        """TCP client: (re)connect when due."""
        if self.endpoint.kind != "tcp" or self._peers or now_s < self._tcp_next_try_s:
            return
        self._tcp_next_try_s = now_s + TCP_RETRY_S
        s = socket.socket(socket.AF_INET6 if ":" in self.endpoint.host else socket.AF_INET, socket.SOCK_STREAM)
        s.settimeout(0.2)
        try:
            s.connect((self.endpoint.host, self.endpoint.port))
        except OSError:
            _close(s)
            return
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        addr = s.getpeername()[:2]
        self._peers[addr] = s
        self._parsers[addr] = _parser()
        log.info("connected to %s", self.endpoint.url)

    # -- sending
    def send(self, msg, peer=None) -> None:
        """Pack `msg` (this link's next sequence number) for `peer`, or every peer; it goes out at
        the next flush(), together with the other frames queued for the same peer."""
        if self.signed:
            signing.advance_timestamp(self._packer)
        buf = msg.pack(self._packer)
        self._packer.seq = (self._packer.seq + 1) % 256
        if peer is None:
            for addr in self._peers:
                self._queue.setdefault(addr, []).append(buf)
        elif peer in self._peers:
            self._queue.setdefault(peer, []).append(buf)

    def flush(self) -> None:
        """Send what is queued: UDP frames packed into datagrams of up to MAX_DATAGRAM bytes, as
        PX4 does (several MAVLink frames per datagram), TCP as one write."""
        queue, self._queue = self._queue, {}
        for addr, bufs in queue.items():
            s = self._peers.get(addr)
            if s is None:
                continue
            chunks = _pack_datagrams(bufs) if s.type == socket.SOCK_DGRAM else [b"".join(bufs)]
            for chunk in chunks:
                if not self._write(addr, chunk):
                    break
            self.sent += len(bufs)

    def _write(self, addr, chunk: bytes) -> bool:
        """One datagram (UDP) or stream chunk (TCP) to `addr`; False once its TCP connection is
        gone. (bridge.link_emulation.EmulatedLink holds chunks here.)"""
        s = self._peers.get(addr)
        if s is None:
            return False
        try:
            if s.type == socket.SOCK_DGRAM:
                s.sendto(chunk, addr)
            else:
                s.sendall(chunk)
        except BlockingIOError:
            self.send_errors += 1  # a full buffer drops the messages, as a radio would
        except OSError as exc:
            self.send_errors += 1
            if s.type != socket.SOCK_DGRAM:
                self._drop_tcp(addr, exc)
                return False
        return True

    def _drop_tcp(self, addr, reason) -> None:
        s = self._peers.pop(addr, None)
        self._parsers.pop(addr, None)
        if s is not None:
            _close(s)
        log.info("%s: connection %s closed (%s)", self.endpoint.url, addr, reason)

    # -- receiving
    def read(self, sock: socket.socket) -> list[tuple[object, object]]:
        """Everything waiting on `sock`, as (message, peer address) pairs; never raises on content."""
        if sock is self._sock and self.endpoint.kind == "tcpin":
            return self._accept()
        if sock.type == socket.SOCK_DGRAM:
            return self._read_udp(sock)
        return self._read_tcp(sock)

    def _accept(self) -> list:
        try:
            conn, addr = self._sock.accept()
        except OSError:
            return []
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._peers[addr[:2]] = conn
        self._parsers[addr[:2]] = _parser()
        return []

    def _read_udp(self, sock: socket.socket) -> list:
        out = []
        for _ in range(MAX_DATAGRAMS_PER_READ):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable reported on some systems
                if exc.errno not in (errno.ECONNREFUSED, errno.ECONNRESET):
                    log.debug("%s: recv error %s", self.endpoint.url, exc)
                break
            addr = addr[:2]
            if addr not in self._peers:
                if len(self._peers) >= MAX_UDP_PEERS + (self.endpoint.kind == "udpout"):
                    self._forget_oldest_udp_peer()
                self._peers[addr] = sock
            else:  # most recent last: the least recently heard peer is dropped first
                self._peers[addr] = self._peers.pop(addr)
            out.extend(self._received(data, addr))
        return out

    def _received(self, data: bytes, addr) -> list:
        """(message, peer) pairs of one datagram or TCP chunk from `addr` (bridge.link_emulation
        holds them here)."""
        parser = self._parsers.get(addr)  # TCP connections have one; a datagram is parsed alone
        return [(m, addr) for m in (decode_datagram(data) if parser is None else _parse(parser, data))]

    def _forget_oldest_udp_peer(self) -> None:
        fixed = self._resolve(self.endpoint.host, self.endpoint.port) if self.endpoint.kind == "udpout" else None
        for addr in self._peers:
            if addr != fixed:
                del self._peers[addr]
                return

    def _read_tcp(self, sock: socket.socket) -> list:
        addr = next((a for a, s in self._peers.items() if s is sock), None)
        if addr is None:
            return []
        try:
            data = sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:
            self._drop_tcp(addr, exc)
            return []
        if not data:
            self._drop_tcp(addr, "closed by peer")
            return []
        return self._received(data, addr)


def _pack_datagrams(bufs: list[bytes]) -> list[bytes]:
    """Frames joined into datagrams no larger than MAX_DATAGRAM (a frame is never split)."""
    out, cur, size = [], [], 0
    for b in bufs:
        if cur and size + len(b) > MAX_DATAGRAM:
            out.append(b"".join(cur))
            cur, size = [], 0
        cur.append(b)
        size += len(b)
    if cur:
        out.append(b"".join(cur))
    return out


def _parser() -> mavlink.MAVLink:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


def _close(s: socket.socket) -> None:
    try:
        s.close()
    except OSError:
        pass


def _parse(parser: mavlink.MAVLink, data: bytes) -> list:
    """Messages in `data` (a stream chunk), with MAVLink 1 frames turned into BAD_DATA."""
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception as exc:  # pymavlink raises on a few malformed inputs despite robust parsing
        return [mavlink.MAVLink_bad_data(bytearray(data[:64]), f"parser error: {exc}")]
    out = []
    for m in msgs:
        if m.get_type() not in ("BAD_DATA",) and not m.get_type().startswith("UNKNOWN"):
            buf = m.get_msgbuf()
            if buf and buf[0] == mavlink.PROTOCOL_MARKER_V1:
                m = mavlink.MAVLink_bad_data(buf, "mavlink1")
        out.append(m)
    return out


def decode_datagram(data: bytes) -> list:
    """Messages in one UDP datagram. MAVLink frames never span datagrams, so a datagram that
    ends inside a frame yields BAD_DATA "truncated" and does not spoil the next one."""
    parser = _parser()
    out = _parse(parser, data)
    if parser.buf_len() > 0:
        out.append(mavlink.MAVLink_bad_data(bytearray(data[-parser.buf_len():]), "truncated"))
    return out
