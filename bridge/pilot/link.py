"""The pilot's MAVLink session with one autopilot: connect, receive and keep the latest of each
message, wait (always bounded), send commands, stream requests, message requests and parameter
reads and sets, each re-sent with backoff within a bounded total time until the evidence that
it was done arrives (`requests`: the ACK, the stream, the message, the PARAM_VALUE).

Autopilot-neutral: the flight sequence of the autopilot at the other end (`px4`, ...) decodes
its flight modes (`decode_mode`) and drives the session.
"""

from __future__ import annotations

import os
import re
import struct
import time
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 only; before pymavlink is imported

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from bridge.pilot.identify import is_autopilot_heartbeat  # noqa: E402
from bridge.pilot.requests import CommandRequest, MessageRequest, Request, Retry, StreamRequest  # noqa: E402
from bridge.pilot.telemetry import param_value  # noqa: E402

DEFAULT_CONNECT = "udpin:127.0.0.1:14540"  # where PX4 SITL (and `arsquad sim`) send the API stream
PILOT_SYSID = 245  # like MAVSDK: a companion/API system id, not a ground station's 255
PILOT_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER


class PilotError(RuntimeError):
    """The flight cannot start or go on; the message is one line."""


class ModeRefused(PilotError):
    """The autopilot answered a mode switch with a refusal (`result`, MAV_RESULT)."""

    def __init__(self, text: str, result: int) -> None:
        super().__init__(text)
        self.result = result


def command_name(command: int) -> str:
    """MAV_CMD's name of a command id (MAV_CMD_DO_SET_MODE -> "DO_SET_MODE")."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else "unknown"


def pymavlink_url(url: str) -> str:
    """A pymavlink connection string from pymavlink's own form (`udpin:0.0.0.0:14540`) or a
    MAVSDK-style URL (`udpin://0.0.0.0:14540`, `udp://:14540` = listen, `tcp://host:port`)."""
    url = url.strip()
    m = re.match(r"^(?P<scheme>[a-z]+)://(?P<host>[^:/]*)(?::(?P<port>\d+))?/?$", url)
    if not m:
        if re.match(r"^(udpin|udpout|udp|udpbcast|tcp|tcpin):[^:]*:\d+$", url):
            return url
        raise PilotError(f"bad connection URL {url!r}: use e.g. udpin://127.0.0.1:14540 or tcp:127.0.0.1:5760")
    scheme, host, port = m["scheme"], m["host"], m["port"]
    if port is None:
        raise PilotError(f"bad connection URL {url!r}: no port")
    if scheme == "udp":  # MAVSDK's old form: udp://[bind host]:port listens
        return f"udpin:{host or '0.0.0.0'}:{port}"
    if scheme in ("udpin", "udpout", "tcp", "tcpin"):
        return f"{scheme}:{host or '127.0.0.1'}:{port}"
    raise PilotError(f"bad connection URL {url!r}: scheme {scheme!r} (udpin, udpout, udp, tcp, tcpin)")


class AutopilotLink:
    """One pymavlink connection to one autopilot. The constructor opens nothing."""

    def __init__(self, connect: str, log=print, on_event=None) -> None:
        self.connect = connect
        self.log = log
        self.on_event = on_event
        self.conn = None
        self.target = (1, 1)
        self.decode_mode: Callable[[int], object | None] = lambda custom_mode: None  # the sequence's
        self.param_bytewise = True  # integer parameters bytewise in the float (PX4); the sequence's
        self.mode = None  # the decoded flight mode of the latest heartbeat (None: unknown)
        self.armed = False
        self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.last_heartbeat_s = 0.0
        self.latest: dict[str, object] = {}
        self.latest_at: dict[str, float] = {}
        self.arrivals: dict[str, int] = {}
        self.events: list = []
        self.retry = Retry()  # the schedule of every request that matters (requests.Retry)
        self.signing_key: bytes | None = None  # MAVLink 2 signing (`fly --signing-key`), set before open()
        self._signing = None

    def open(self) -> None:
        url = pymavlink_url(self.connect)
        self.conn = mavutil.mavlink_connection(url, source_system=PILOT_SYSID, source_component=PILOT_COMPID,
                                               dialect="ardupilotmega", autoreconnect=True)  # fmt: skip
        self.conn.mav.srcSystem, self.conn.mav.srcComponent = PILOT_SYSID, PILOT_COMPID
        if self.signing_key is not None:  # sign all we send; pymavlink checks all we get, none unsigned
            self.conn.setup_signing(self.signing_key, sign_outgoing=True, link_id=0,
                                    allow_unsigned_callback=lambda mav, msg_id: False)  # fmt: skip
            self._signing = self.conn.mav.signing  # its counters outlive the connection

    def signing_problem(self) -> str | None:
        """Why nothing got through signing, when that is why (for the error the flight ends with)."""
        s = self._signing
        if s is None or s.goodsig_count > 0:
            return None
        if s.badsig_count:
            return (f"MAVLink 2 signing: {s.badsig_count} signed messages failed the check "
                    "(a different key than --signing-key, or replayed)")  # fmt: skip
        if s.reject_count:
            return f"MAVLink 2 signing: {s.reject_count} unsigned messages refused (the autopilot does not sign)"
        return None

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def event(self, text: str, level: str = "INFO") -> None:
        t = self.latest_time_s()
        self.events.append((t, text, level))
        self.log(f"[{t:7.2f} s] {text}")
        if self.on_event is not None:
            self.on_event(t, text, level)

    def latest_time_s(self) -> float:
        """The autopilot's time (s since its boot) of the latest position telemetry."""
        m = self.latest.get("LOCAL_POSITION_NED")
        return m.time_boot_ms / 1000.0 if m is not None else 0.0

    # ---- receiving ----------------------------------------------------------------------------
    def pump(self, timeout_s: float) -> list:
        """Receive and dispatch messages for up to timeout_s (returns early once one arrived)."""
        got = []
        end = time.monotonic() + timeout_s
        while True:
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.05, end - time.monotonic())))
            if msg is not None:
                self.dispatch(msg)
                got.append(msg)
                while (msg := self.conn.recv_match(blocking=False)) is not None:
                    self.dispatch(msg)
                    got.append(msg)
            if got or time.monotonic() >= end:
                return got

    def dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if msg.get_srcSystem() != self.target[0] and kind != "HEARTBEAT":
            return
        now = time.monotonic()
        self.latest[kind] = msg
        self.latest_at[kind] = now
        self.arrivals[kind] = self.arrivals.get(kind, 0) + 1
        if is_autopilot_heartbeat(msg) and msg.get_srcSystem() == self.target[0]:
            self.last_heartbeat_s = now
            mode = self.decode_mode(msg.custom_mode)
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if mode != self.mode:
                self.mode = mode
                self.event(f"mode {mode.label if mode else msg.custom_mode}")
            if armed != self.armed:
                self.armed = armed
                self.event("armed" if armed else "disarmed")
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif kind == "STATUSTEXT":
            self.event(f"autopilot: {msg.text}", "WARN" if msg.severity <= mavlink.MAV_SEVERITY_WARNING else "INFO")

    def wait_for(self, predicate, timeout_s: float, what: str):
        """Pump until predicate() is truthy; PilotError naming `what` after timeout_s."""
        end = time.monotonic() + timeout_s
        while True:
            value = predicate()
            if value:
                return value
            if time.monotonic() >= end:
                raise PilotError(f"timed out after {timeout_s:g} s waiting for {what}")
            self.pump(min(0.1, max(0.0, end - time.monotonic())))

    def wait_mode_shown(self, mode, keep_alive=None, timeout_s: float = 3.0) -> None:
        """Until the heartbeat shows `mode` (a mode switch is done when it shows, not when it is
        acknowledged); keep_alive(), if given, runs meanwhile."""

        def shown():
            if keep_alive is not None:
                keep_alive()
            return self.mode is mode

        self.wait_for(shown, timeout_s, f"the heartbeat to show {mode.label}")

    def fresh(self, max_age_s: float) -> bool:
        now = time.monotonic()
        return all(now - self.latest_at.get(k, -1e9) <= max_age_s for k in ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"))

    # ---- sending ------------------------------------------------------------------------------
    def _drive(self, req, send, keep_alive=None, on_message=None) -> None:
        """Send `req`'s tries on its schedule (send(try_number)) and pump, handing every COMMAND_ACK
        to req.on_ack and every other message to on_message, until it is done, refused or expired.
        keep_alive(), if given, runs about every 20 ms meanwhile. What was already received
        before the first try is dispatched first: it answers nothing of this request."""
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            self.dispatch(msg)
        while True:
            now = time.monotonic()
            if req.due(now):
                send(req.sent())
            if req.done or req.expired(now) or (isinstance(req, MessageRequest) and req.all_refused()):
                return
            wait = min(0.02, max(0.0, req.next_event_s() - time.monotonic()))
            for msg in self.pump(wait):
                arrived = time.monotonic()
                if msg.get_type() == "COMMAND_ACK":
                    req.on_ack(msg, arrived)
                elif on_message is not None:
                    on_message(msg, arrived)
            if keep_alive is not None:
                keep_alive()

    def _us(self) -> tuple[int, int]:
        return self.conn.mav.srcSystem, self.conn.mav.srcComponent

    def command(self, command: int, *params: float, keep_alive=None, retry: Retry | None = None) -> int:
        """COMMAND_LONG to the autopilot, re-sent on `retry`'s schedule (confirmation = the try)
        until its COMMAND_ACK (requests.CommandRequest); returns the ACK's result. PilotError
        when none came within the retry's total time. keep_alive() runs about every 20 ms."""
        p = list(params) + [0.0] * (7 - len(params))
        retry = retry or self.retry
        req = CommandRequest(retry, time.monotonic(), command=command, target=self.target, us=self._us())
        self._drive(req, lambda n: self.conn.mav.command_long_send(self.target[0], self.target[1], command, min(n, 255), *p),
                    keep_alive)  # fmt: skip
        if req.result is None:
            raise PilotError(f"no COMMAND_ACK for command {command} ({command_name(command)}) after "
                             f"{retry.describe(req.tries)}")  # fmt: skip
        return req.result

    def request_stream(self, msg_id: int, interval_us: int, retry: Retry | None = None) -> str:
        """SET_MESSAGE_INTERVAL, re-sent until its ACK or the stream arriving at the rate
        (requests.StreamRequest); returns how it was confirmed ("ack" or "arrivals"). PilotError
        when the autopilot refused it or nothing confirmed it within the retry's total time."""
        retry = retry or self.retry
        kind = mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map else str(msg_id)
        req = StreamRequest(retry, time.monotonic(), command=mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, target=self.target,
                            us=self._us(), msg_type=kind, interval_us=interval_us)  # fmt: skip
        send = lambda n: self.conn.mav.command_long_send(  # noqa: E731
            self.target[0], self.target[1], mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, min(n, 255), msg_id, interval_us, 0, 0, 0, 0, 0)
        self._drive(req, send, on_message=req.on_message)
        rate = f"{1e6 / interval_us:g} Hz" if interval_us > 0 else f"interval {interval_us}"
        if req.result is None:
            raise PilotError(f"the stream of {kind} at {rate} was not confirmed (no COMMAND_ACK, not arriving at "
                             f"that rate) after {retry.describe(req.tries)}")  # fmt: skip
        if req.result != mavlink.MAV_RESULT_ACCEPTED:
            raise PilotError(f"autopilot refused the stream of {kind} at {rate} (result {req.result})")
        return req.by

    def fetch_message(self, msg_id: int, alternates: tuple[int, ...] = (), retry: Retry | None = None):
        """REQUEST_MESSAGE for `msg_id` (alternating with the legacy commands `alternates`, each
        asking for it by param1 = 1), re-sent until the message comes; (message or None, what was
        asked: "N requests in T s", or the refusals)."""
        retry = retry or self.retry
        kind = mavlink.mavlink_map[msg_id].msgname
        commands = (mavlink.MAV_CMD_REQUEST_MESSAGE, *alternates)
        req = MessageRequest(retry, time.monotonic(), msg_type=kind, commands=commands, target=self.target, us=self._us())

        def send(n):
            command = req.command_for_try(n)
            p1 = msg_id if command == mavlink.MAV_CMD_REQUEST_MESSAGE else 1
            self.conn.mav.command_long_send(self.target[0], self.target[1], command, min(n, 255), p1, 0, 0, 0, 0, 0, 0)

        before = self.latest.get(kind)
        self._drive(req, send, on_message=lambda msg, t: req.on_message(msg))
        if req.message is None and self.latest.get(kind) is not before:
            req.message = self.latest[kind]  # it came unasked meanwhile (dispatch keeps it too)
        asked = f"{req.tries} requests in {retry.total_s:g} s"
        if req.all_refused():
            asked = "refused: " + ", ".join(f"command {c} result {r}" for c, r in req.refused.items())
        return req.message, asked

    def request_message(self, msg_id: int) -> None:
        """One REQUEST_MESSAGE, not waiting for anything (the caller checks what arrives)."""
        self.conn.mav.command_long_send(self.target[0], self.target[1], mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                        msg_id, 0, 0, 0, 0, 0, 0)  # fmt: skip

    def read_param(self, name: str, retry: Retry | None = None) -> float | None:
        """A parameter's value, PARAM_REQUEST_READ re-sent on `retry`'s schedule until its
        PARAM_VALUE; None when none came (the autopilot has no such parameter, or the link lost
        every try: the caller says which it takes it for)."""
        value, _ = self._param_exchange(name, retry, lambda: self.conn.mav.param_request_read_send(
            self.target[0], self.target[1], name.encode(), -1))  # fmt: skip
        return None if value is None else param_value(value, self.param_bytewise)

    def set_param(self, name: str, value: float, param_type: int = mavlink.MAV_PARAM_TYPE_REAL32,
                  retry: Retry | None = None) -> float:  # fmt: skip
        """PARAM_SET, re-sent until the autopilot's PARAM_VALUE echo of it; returns the value it
        echoed (it may keep the old one: the caller checks). An integer type is encoded as
        read_param reads. PilotError when no echo came."""
        encoded = float(value)
        if param_type != mavlink.MAV_PARAM_TYPE_REAL32 and self.param_bytewise:
            encoded = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        wanted = param_value(mavlink.MAVLink_param_value_message(name.encode(), encoded, param_type, 0, 0), self.param_bytewise)
        echo, tries = self._param_exchange(name, retry, lambda: self.conn.mav.param_set_send(
            self.target[0], self.target[1], name.encode(), encoded, param_type),
            accept=lambda msg: abs(param_value(msg, self.param_bytewise) - wanted) <= 1e-6 * max(1.0, abs(wanted)))  # fmt: skip
        if echo is None:
            raise PilotError(f"no PARAM_VALUE echo for setting {name} after {(retry or self.retry).describe(tries)}")
        return param_value(echo, self.param_bytewise)

    def _param_exchange(self, name: str, retry: Retry | None, send, accept=lambda msg: True):
        """send() on the retry schedule until a PARAM_VALUE named `name` that `accept`s arrives:
        (it, or else the last one named `name`, or None; the tries). A set waits for the value it
        asked for, so an answer to an earlier read still in flight is not taken for its echo."""
        req = Request(retry or self.retry, time.monotonic())
        got = []

        def on_message(msg, arrived_s):
            if msg.get_type() == "PARAM_VALUE" and msg.param_id == name and not req.done:
                got.append(msg)
                req.done = bool(accept(msg))

        self._drive(req, lambda n: send(), on_message=on_message)
        return (got[-1] if got else None), req.tries

    def write(self, msg) -> float:
        """Pack and send one message; returns the perf_counter time it was handed to the OS."""
        mav = self.conn.mav
        buf = msg.pack(mav)
        handed_s = time.perf_counter()
        # on a loaded machine, sendto on loopback can return only after the kernel has run the
        # receiving autopilot: that time is the autopilot's, not the pilot's (bench_pilot shows both)
        self.conn.write(buf)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return handed_s
