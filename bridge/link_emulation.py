"""A bad link in software: loss, delay and jitter on the datagrams of one direction of a link.

`LinkEmulator` is the pure core (no socket, no clock of its own): `push(t_s, item)` decides, from
its own seeded generator, whether `item` is dropped and when it is delivered; `pop_due(t_s)`
returns what is due by `t_s`, earliest first. Each datagram independently:
  lost with probability `loss` (Bernoulli), else
  delayed by delay_s + U(-jitter_s, +jitter_s) (uniform jitter), clipped at 0 s.
Datagrams wait in a heap ordered by delivery time (ties by arrival), so they are reordered only
where the jitter makes a later datagram's delivery earlier. `ordered=True` (TCP: a stream never
loses or reorders bytes) keeps arrival order and applies no loss: a datagram is delivered no
earlier than the one before it. With loss, delay and jitter all 0 every item is delivered at
once, in order: the identity.

`LinkSettings` is what the user gives (`arsquad sim --link-loss P --link-delay-ms D
--link-jitter-ms J --link-seed S`); `EmulatedLink` is a `bridge.links.Link` whose datagrams go
through one emulator each way, released by the server loop's clock (wall time).
"""

from __future__ import annotations

import collections
import heapq
import math
import time
from dataclasses import dataclass

import numpy as np

from bridge.links import Link

TO_PEER, FROM_PEER = 0, 1  # the two directions of a link, seen from the vehicle (sent, received)


@dataclass(frozen=True)
class LinkSettings:
    """One direction's impairments (both directions get the same settings, each its own draws)."""

    loss: float = 0.0  # probability that a datagram is lost, 0..1
    delay_s: float = 0.0  # mean one-way delay (s)
    jitter_s: float = 0.0  # half-width of the uniform jitter about delay_s (s)
    seed: int = 0

    def __post_init__(self) -> None:
        if not (0.0 <= self.loss <= 1.0):
            raise ValueError(f"--link-loss must be in [0, 1], got {self.loss}")
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 10.0):
            raise ValueError(f"--link-delay-ms must be in [0, 10000] ms, got {self.delay_s * 1e3:g}")
        if not (math.isfinite(self.jitter_s) and 0.0 <= self.jitter_s <= 10.0):
            raise ValueError(f"--link-jitter-ms must be in [0, 10000] ms, got {self.jitter_s * 1e3:g}")

    @property
    def active(self) -> bool:
        return self.loss > 0 or self.delay_s > 0 or self.jitter_s > 0

    def describe(self) -> str:
        return (f"link loss {self.loss:g}, delay {self.delay_s * 1e3:g} +- {self.jitter_s * 1e3:g} ms "
                f"(uniform), seed {self.seed}")  # fmt: skip


class LinkEmulator:
    """One direction of one link (module docstring). Counts what it dropped and delayed."""

    def __init__(self, settings: LinkSettings, stream: tuple[int, ...] = (), ordered: bool = False) -> None:
        self.settings = settings
        self.ordered = ordered
        self._rng = np.random.default_rng([settings.seed, *stream])  # each (link, direction) its own draws
        self._heap: list = []
        self._arrivals = 0
        self._last_release_s = -math.inf
        self.passed = 0
        self.dropped = 0
        self.delayed = 0

    def push(self, t_s: float, item) -> bool:
        """Offer `item` at time `t_s`; False if it is lost."""
        s = self.settings
        self._arrivals += 1
        if not self.ordered and s.loss > 0 and self._rng.random() < s.loss:
            self.dropped += 1
            return False
        delay_s = s.delay_s + (self._rng.uniform(-s.jitter_s, s.jitter_s) if s.jitter_s > 0 else 0.0)
        release_s = t_s + max(delay_s, 0.0)
        if self.ordered:
            release_s = max(release_s, self._last_release_s)
        self._last_release_s = max(self._last_release_s, release_s)
        self.passed += 1
        if release_s > t_s:
            self.delayed += 1
        heapq.heappush(self._heap, (release_s, self._arrivals, item))
        return True

    def pop_due(self, t_s: float) -> list:
        """The items due by `t_s`, in delivery order."""
        out = []
        while self._heap and self._heap[0][0] <= t_s:
            out.append(heapq.heappop(self._heap)[2])
        return out

    def next_due_s(self) -> float:
        """When the next held item is due (inf when none is held)."""
        return self._heap[0][0] if self._heap else math.inf

    def __len__(self) -> int:
        return len(self._heap)


class EmulatedLink(Link):
    """A Link whose datagrams (UDP) or stream chunks (TCP: delay only, in order) pass through one
    LinkEmulator each way. The server calls `pump(now_s)` every loop turn: it sends what is due
    and returns the received messages that are due; `next_due_s()` bounds the loop's wait."""

    def __init__(self, endpoint, sysid: int, compid: int, settings: LinkSettings, link_index: int = 0,
                 stats: collections.Counter | None = None, **kw) -> None:  # fmt: skip
        super().__init__(endpoint, sysid, compid, **kw)
        ordered = endpoint.kind in ("tcp", "tcpin")
        self.emulators = (LinkEmulator(settings, (link_index, TO_PEER), ordered),
                          LinkEmulator(settings, (link_index, FROM_PEER), ordered))  # fmt: skip
        self.stats = stats if stats is not None else collections.Counter()
        self._counted = [(0, 0), (0, 0)]

    def _write(self, addr, chunk: bytes) -> bool:
        self.emulators[TO_PEER].push(time.monotonic(), (addr, chunk))
        self._send_due(time.monotonic())
        return True

    def _received(self, data: bytes, addr) -> list:
        now_s = time.monotonic()
        self.emulators[FROM_PEER].push(now_s, (addr, data))
        return self._receive_due(now_s)

    def _send_due(self, now_s: float) -> None:
        for addr, chunk in self.emulators[TO_PEER].pop_due(now_s):
            super()._write(addr, chunk)

    def _receive_due(self, now_s: float) -> list:
        out = []
        for addr, data in self.emulators[FROM_PEER].pop_due(now_s):
            if self.emulators[FROM_PEER].ordered and addr not in self._parsers:
                continue  # the TCP connection closed while its bytes were held
            out.extend(super()._received(data, addr))
        return out

    def pump(self, now_s: float) -> list:
        """Send the due outgoing datagrams; the due incoming messages as (message, peer) pairs."""
        self._send_due(now_s)
        out = self._receive_due(now_s)
        self._count()
        return out

    def next_due_s(self) -> float:
        return min(e.next_due_s() for e in self.emulators)

    def _count(self) -> None:
        """Add what the emulators dropped and delayed since last time to the vehicle's counters."""
        for i, (e, name) in enumerate(zip(self.emulators, ("sent", "received"))):
            dropped, delayed = self._counted[i]
            self.stats[f"{name}_dropped"] += e.dropped - dropped
            self.stats[f"{name}_delayed"] += e.delayed - delayed
            self._counted[i] = (e.dropped, e.delayed)
