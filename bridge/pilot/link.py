"""The pilot's MAVLink session with one autopilot: connect, receive and keep the latest of each
message, wait (always bounded), send commands and wait for their ACK, read parameters.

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
from bridge.pilot.telemetry import param_value  # noqa: E402

DEFAULT_CONNECT = "udpin:127.0.0.1:14540"  # where PX4 SITL (and `arsquad sim`) send the API stream
PILOT_SYSID = 245  # like MAVSDK: a companion/API system id, not a ground station's 255
PILOT_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER


class PilotError(RuntimeError):
    """The flight cannot start or go on; the message is one line."""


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
    def command(self, command: int, *params: float, timeout_s: float = 3.0, tries: int = 3, keep_alive=None) -> int:
        """COMMAND_LONG to the autopilot; waits for its COMMAND_ACK (IN_PROGRESS keeps waiting).
        keep_alive(), if given, runs about every 20 ms meanwhile (a setpoint stream)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(tries):
            self.latest.pop("COMMAND_ACK", None)
            self.conn.mav.command_long_send(self.target[0], self.target[1], command, attempt, *p)
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                self.pump(0.02)
                if keep_alive is not None:
                    keep_alive()
                ack = self.latest.get("COMMAND_ACK")
                if ack is not None and ack.command == command and ack.result != mavlink.MAV_RESULT_IN_PROGRESS:
                    return ack.result
        raise PilotError(f"no COMMAND_ACK for command {command} after {tries} tries")

    def request_message(self, msg_id: int) -> None:
        """REQUEST_MESSAGE, not waiting for its ACK (the message itself is what counts)."""
        self.conn.mav.command_long_send(self.target[0], self.target[1], mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                        msg_id, 0, 0, 0, 0, 0, 0)  # fmt: skip

    def read_param(self, name: str, timeout_s: float = 1.0) -> float | None:
        """A parameter's value, or None when the autopilot does not answer (it has no such one)."""
        self.latest.pop("PARAM_VALUE", None)
        self.conn.mav.param_request_read_send(self.target[0], self.target[1], name.encode(), -1)
        try:
            msg = self.wait_for(lambda: (pv := self.latest.get("PARAM_VALUE")) is not None
                                and pv.param_id == name and pv, timeout_s, f"parameter {name}")  # fmt: skip
        except PilotError:
            return None
        return param_value(msg, self.param_bytewise)

    def set_param(self, name: str, value: float, param_type: int = mavlink.MAV_PARAM_TYPE_REAL32) -> None:
        """PARAM_SET (not waiting for the echo); an integer type is encoded as read_param reads."""
        encoded = float(value)
        if param_type != mavlink.MAV_PARAM_TYPE_REAL32 and self.param_bytewise:
            encoded = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        self.conn.mav.param_set_send(self.target[0], self.target[1], name.encode(), encoded, param_type)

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
