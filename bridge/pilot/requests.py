"""Requests that matter, retried (pure: no socket, no clock of its own; times are arguments).

A request (a COMMAND_LONG, a REQUEST_MESSAGE, a stream's SET_MESSAGE_INTERVAL, a parameter read
or set) is sent at once and again after each wait of `Retry`: first_wait_s, then each wait
`backoff` times the last, at most max_wait_s, with no try at or after total_s; at total_s it has
failed. Each kind is done on its own evidence:

- `CommandRequest`: the COMMAND_ACK with its command id, from the autopilot it was sent to,
  addressed to us (or to everyone). An ACK answering any earlier try counts (a lost ACK and a
  late one are the same to us); once done, a second ACK is ignored. IN_PROGRESS stops the
  re-sending (MAVLink: the command runs) and the wait goes on until total_s after it.
- `StreamRequest` (SET_MESSAGE_INTERVAL): its ACK, or the stream itself arriving at the asked
  rate (three arrivals after the first try, the shortest gap between them within 0.5..1.5 of
  the interval, by the message's own time stamp where it has one). A refusal is final.
- `MessageRequest` (REQUEST_MESSAGE, alternating with a legacy command such as
  REQUEST_AUTOPILOT_CAPABILITIES as MAVSDK does): the message arriving; it has failed early
  when every command used was refused.

COMMAND_ACK carries no request id: two requests with the same command id in flight at once
cannot be told apart, so the link runs them one after the other and drops ACKs queued before a
request's first try; an ACK of an earlier request that is later than that still counts for
the next one with the same command id (streams the flight needs are checked by their arrival
as well).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

FINAL_REFUSALS = (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_FAILED)


@dataclass(frozen=True)
class Retry:
    """When a request goes out again and when it has failed (s, from its first try)."""

    first_wait_s: float = 0.25  # several round trips of a 20 +- 10 ms link; one of loopback's
    backoff: float = 1.5
    max_wait_s: float = 1.0
    total_s: float = 8.0  # 10 tries: at 30 % loss each way, a request fails with p = 0.51^10 = 0.1 %

    def __post_init__(self) -> None:
        if not (self.first_wait_s > 0 and self.backoff >= 1 and self.max_wait_s >= self.first_wait_s
                and self.total_s > 0 and math.isfinite(self.total_s)):  # fmt: skip
            raise ValueError(f"bad retry schedule {self}")

    def try_offsets_s(self) -> list[float]:
        """When each try goes out, from the first (the first at 0)."""
        out, t, wait = [], 0.0, self.first_wait_s
        while t < self.total_s:
            out.append(t)
            t += wait
            wait = min(wait * self.backoff, self.max_wait_s)
        return out

    def describe(self, tries: int) -> str:
        return f"{tries} {'try' if tries == 1 else 'tries'} in {self.total_s:g} s"


@dataclass
class Request:
    """The schedule and the tries of one request (its kind decides when it is done)."""

    retry: Retry
    started_s: float
    tries: int = 0
    done: bool = False
    resending: bool = True
    deadline_s: float = field(init=False)

    def __post_init__(self) -> None:
        self._offsets = self.retry.try_offsets_s()
        self.deadline_s = self.started_s + self.retry.total_s

    def due(self, now_s: float) -> bool:
        """Whether a (re)send is due at now_s."""
        if self.done or not self.resending or self.tries >= len(self._offsets):
            return False
        return now_s >= self.started_s + self._offsets[self.tries]

    def sent(self) -> int:
        """Count a try; returns its number (0 for the first)."""
        self.tries += 1
        return self.tries - 1

    def next_event_s(self) -> float:
        """The next time something happens without input: a try, or the deadline."""
        if not self.done and self.resending and self.tries < len(self._offsets):
            return min(self.started_s + self._offsets[self.tries], self.deadline_s)
        return self.deadline_s

    def expired(self, now_s: float) -> bool:
        return not self.done and now_s >= self.deadline_s


def ack_matches(ack, command: int, target: tuple[int, int], us: tuple[int, int]) -> bool:
    """Whether a COMMAND_ACK answers `command` sent to `target`: its command id, its sender, and
    addressed to `us` or to everyone (0; also what a MAVLink 1 ACK without the fields decodes to)."""
    return (ack.command == command and (ack.get_srcSystem(), ack.get_srcComponent()) == tuple(target)
            and getattr(ack, "target_system", 0) in (0, us[0]) and getattr(ack, "target_component", 0) in (0, us[1]))  # fmt: skip


@dataclass
class CommandRequest(Request):
    """A COMMAND_LONG and its COMMAND_ACK (module docstring)."""

    command: int = 0
    target: tuple[int, int] = (1, 1)
    us: tuple[int, int] = (255, 0)
    result: int | None = None
    ignored: int = 0  # ACKs that matched but came after the answer (duplicates, late ones)

    def on_ack(self, ack, now_s: float) -> bool:
        """Take an ACK; True when it is this command's answer (done)."""
        if not ack_matches(ack, self.command, self.target, self.us):
            return False
        if self.done:
            self.ignored += 1
            return False
        if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
            self.resending = False
            self.deadline_s = max(self.deadline_s, now_s + self.retry.total_s)
            return False
        self.result = int(ack.result)
        self.done = True
        return True


def message_time_s(msg, arrived_s: float) -> float:
    """A message's own time stamp (s) where it has one (time_boot_ms, time_usec), else arrival."""
    t_ms = getattr(msg, "time_boot_ms", None)
    if t_ms is not None:
        return t_ms / 1000.0
    t_us = getattr(msg, "time_usec", None)
    return t_us / 1e6 if t_us else arrived_s


@dataclass
class StreamRequest(CommandRequest):
    """SET_MESSAGE_INTERVAL: done by its ACK or by the stream arriving at the rate (docstring)."""

    msg_type: str = ""
    interval_us: int = 0
    by: str = ""  # "ack" or "arrivals"
    _times: list = field(default_factory=list)

    def on_message(self, msg, arrived_s: float) -> bool:
        """Take a message of any type; True when the stream's arrivals confirm it (done)."""
        if self.done or self.tries == 0 or msg.get_type() != self.msg_type or self.interval_us <= 0:
            return False
        if (msg.get_srcSystem(), msg.get_srcComponent()) != tuple(self.target):
            return False
        t = message_time_s(msg, arrived_s)
        if self._times and t <= self._times[-1]:
            return False  # a repeat or a late one: no gap to measure
        self._times.append(t)
        if len(self._times) < 3:
            return False
        gap = min(b - a for a, b in zip(self._times, self._times[1:]))
        if 0.5 <= gap / (self.interval_us * 1e-6) <= 1.5:
            self.done, self.result, self.by = True, mavlink.MAV_RESULT_ACCEPTED, "arrivals"
            return True
        return False

    def on_ack(self, ack, now_s: float) -> bool:
        if super().on_ack(ack, now_s):
            self.by = "ack"
            return True
        return False


@dataclass
class MessageRequest(Request):
    """REQUEST_MESSAGE for one message, alternating with `alternates` (other commands that make
    the autopilot send it): done when it arrives; failed early when every command was refused."""

    msg_type: str = ""
    commands: tuple[int, ...] = (mavlink.MAV_CMD_REQUEST_MESSAGE,)
    target: tuple[int, int] = (1, 1)
    us: tuple[int, int] = (255, 0)
    message: object = None
    refused: dict = field(default_factory=dict)  # command -> result

    def command_for_try(self, n: int) -> int:
        return self.commands[n % len(self.commands)]

    def on_message(self, msg) -> bool:
        if self.done or msg.get_type() != self.msg_type or (msg.get_srcSystem(), msg.get_srcComponent()) != tuple(self.target):
            return False
        self.message, self.done = msg, True
        return True

    def on_ack(self, ack, now_s: float) -> None:
        for command in self.commands:
            if ack_matches(ack, command, self.target, self.us) and ack.result in FINAL_REFUSALS:
                self.refused[command] = int(ack.result)

    def all_refused(self) -> bool:
        return not self.done and all(c in self.refused for c in self.commands)
