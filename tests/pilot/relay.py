"""A UDP relay between an autopilot and a client, for tests and tools, with each direction passing
through `bridge.link_emulation.LinkEmulator` (the one loss/delay/jitter model, as `arsquad sim
--link-*` applies it inside the vehicle) and, if asked, every datagram recorded as it arrived:

    autopilot --udpout--> relay listen port --(emulated)--> client port (the client's udpin)
    autopilot <--(emulated)-- relay listen port <-- relay's forward socket <-- client replies

`Relay` is the thread around two sockets, bound to 127.0.0.1, stopped (and joined) on exit. Used
by tests/pilot and tools/bench_pilot_latency.py (`DelayRelay`: a fixed one-way delay) and by
tests/autopilot/mavsdk_parity.py (`Relay(..., record=True)`: the identity, recorded).
"""

from __future__ import annotations

import selectors
import socket
import threading
import time

from bridge.link_emulation import FROM_PEER, TO_PEER, LinkEmulator, LinkSettings

TO_CLIENT, TO_AUTOPILOT = TO_PEER, FROM_PEER  # the emulators' streams, as the autopilot's link sees them


RECEIVE_BUFFER_BYTES = 4 << 20  # Linux caps it at net.core.rmem_max (4 MiB here, 208 KiB by default)


class Relay:
    """Listens on 127.0.0.1:listen_port (where the autopilot sends) and forwards to
    127.0.0.1:client_port; the client's replies go back to the autopilot's address. `settings`
    (default: none, the identity) impair each direction with its own seeded draws. With `record`,
    `records` holds (wall s, "in" autopilot->client / "out" client->autopilot, bytes) as each
    datagram reached the relay. The constructor opens nothing; use as a context manager."""

    def __init__(self, listen_port: int, client_port: int, settings: LinkSettings | None = None,
                 record: bool = False) -> None:  # fmt: skip
        self.listen_port = listen_port
        self.client_addr = ("127.0.0.1", client_port)
        settings = settings or LinkSettings()
        self.emulators = {"in": LinkEmulator(settings, (0, TO_CLIENT)), "out": LinkEmulator(settings, (0, TO_AUTOPILOT))}
        self.record = record
        self.records: list[tuple[float, str, bytes]] = []
        self.forwarded = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> Relay:
        self._outer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the autopilot's side
        self._inner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the client's side
        for sock in (self._outer, self._inner):  # room for seconds of a busy stream while this thread waits for the GIL
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self._outer.bind(("127.0.0.1", self.listen_port))
        self._inner.bind(("127.0.0.1", 0))
        self._thread = threading.Thread(target=self._run, name="relay", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._outer.close()
        self._inner.close()

    def _run(self) -> None:
        autopilot_addr = None
        sel = selectors.DefaultSelector()
        sel.register(self._outer, selectors.EVENT_READ, "in")
        sel.register(self._inner, selectors.EVENT_READ, "out")
        try:
            while not self._stop.is_set():
                due = min(e.next_due_s() for e in self.emulators.values())
                wait_s = max(0.0, min(0.05, due - time.perf_counter()))
                for key, _ in sel.select(wait_s):
                    try:
                        data, addr = key.fileobj.recvfrom(65536)
                    except OSError:
                        continue
                    now = time.perf_counter()
                    if self.record:
                        self.records.append((time.monotonic(), key.data, data))
                    if key.data == "in":
                        autopilot_addr = addr
                        self.emulators["in"].push(now, (self._inner, data, self.client_addr))
                    elif autopilot_addr is not None:
                        self.emulators["out"].push(now, (self._outer, data, autopilot_addr))
                now = time.perf_counter()
                for emulator in self.emulators.values():
                    for sock, data, addr in emulator.pop_due(now):
                        try:
                            sock.sendto(data, addr)
                            self.forwarded += 1
                        except OSError:
                            pass  # the peer is not listening (yet): dropped, as UDP would
        finally:
            sel.close()


def DelayRelay(listen_port: int, pilot_port: int, delay_s: float) -> Relay:  # noqa: N802 (a relay's old name)
    """The relay with a fixed one-way delay_s each way (no loss, no jitter)."""
    return Relay(listen_port, pilot_port, LinkSettings(delay_s=delay_s))
