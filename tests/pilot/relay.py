"""A UDP relay that only delays datagrams (both ways, by the same one-way delay), to put a link's
latency between the pilot and an autopilot. Used by tests/pilot and tools/bench_pilot_latency.py.

    autopilot --udpout--> relay listen port --(delay)--> pilot port (the pilot's udpin)
    autopilot <--(delay)-- relay listen port <-- relay's forward socket <-- pilot replies

`DelayQueue` is the pure part (what is due when); `DelayRelay` is the thread around two sockets,
bound to 127.0.0.1, stopped (and joined) on exit.
"""

from __future__ import annotations

import heapq
import itertools
import selectors
import socket
import threading
import time


class DelayQueue:
    """Items released `delay_s` after they were pushed, in push order for equal delays."""

    def __init__(self, delay_s: float) -> None:
        if delay_s < 0:
            raise ValueError(f"delay must be >= 0 s (got {delay_s})")
        self.delay_s = delay_s
        self._heap: list = []
        self._order = itertools.count()

    def push(self, now_s: float, item) -> None:
        heapq.heappush(self._heap, (now_s + self.delay_s, next(self._order), item))

    def pop_due(self, now_s: float) -> list:
        """The items due at now_s, oldest first."""
        out = []
        while self._heap and self._heap[0][0] <= now_s:
            out.append(heapq.heappop(self._heap)[2])
        return out

    def next_due_s(self) -> float | None:
        return self._heap[0][0] if self._heap else None


class DelayRelay:
    """Listens on 127.0.0.1:listen_port (where the autopilot sends) and forwards to
    127.0.0.1:pilot_port after delay_s; the pilot's replies go back to the autopilot's address
    after delay_s. The constructor opens nothing; use as a context manager."""

    def __init__(self, listen_port: int, pilot_port: int, delay_s: float) -> None:
        self.listen_port = listen_port
        self.pilot_addr = ("127.0.0.1", pilot_port)
        self.queue = DelayQueue(delay_s)
        self.forwarded = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> DelayRelay:
        self._outer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the autopilot's side
        self._outer.bind(("127.0.0.1", self.listen_port))
        self._inner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the pilot's side
        self._inner.bind(("127.0.0.1", 0))
        self._thread = threading.Thread(target=self._run, name="delay-relay", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._outer.close()
        self._inner.close()

    def _run(self) -> None:
        autopilot_addr = None
        sel = selectors.DefaultSelector()
        sel.register(self._outer, selectors.EVENT_READ, "out")
        sel.register(self._inner, selectors.EVENT_READ, "in")
        try:
            while not self._stop.is_set():
                due = self.queue.next_due_s()
                wait_s = 0.05 if due is None else max(0.0, min(0.05, due - time.perf_counter()))
                for key, _ in sel.select(wait_s):
                    data, addr = key.fileobj.recvfrom(65536)
                    if key.data == "out":
                        autopilot_addr = addr
                        self.queue.push(time.perf_counter(), (self._inner, data, self.pilot_addr))
                    elif autopilot_addr is not None:
                        self.queue.push(time.perf_counter(), (self._outer, data, autopilot_addr))
                for sock, data, addr in self.queue.pop_due(time.perf_counter()):
                    try:
                        sock.sendto(data, addr)
                        self.forwarded += 1
                    except OSError:
                        pass  # the peer is not listening (yet): dropped, as UDP would
        finally:
            sel.close()
