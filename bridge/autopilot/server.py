"""The loop that runs vehicles on links: real time with a speed factor, or lockstep.

One thread serves every vehicle of `--count N` (each with its own links): it waits in select()
until a socket is readable or the next physics step of some vehicle is due, hands every message
to its vehicle, steps the vehicles whose time has come and sends what they put in their outbox.

Real time: vehicle time follows the wall clock times SIM_SPEED_FACTOR, one `tick()` (physics
step) at a time. When the loop cannot keep up, it runs the steps back to back (at most
MAX_CATCH_UP_STEPS between two socket polls) and, once more than a simulated second behind,
gives the lost time up and says so once. Lockstep: a vehicle with SIM_LOCKSTEP=1 in OFFBOARD is
not stepped by the clock at all; its setpoints step it (Vehicle.handle), and the telemetry of
the new time is sent before the loop waits again.
"""

from __future__ import annotations

import logging
import math
import os
import select
import threading
import time
from dataclasses import dataclass

from bridge.link_emulation import EmulatedLink, LinkSettings
from bridge.links import Endpoint, Link
from bridge.signing import SignatureCheck
from bridge.autopilot.vehicle import COMPONENT_ID, Vehicle

log = logging.getLogger("bridge.server")

MAX_CATCH_UP_STEPS = 50
MAX_LAG_S = 1.0
MAX_WAIT_S = 0.05


@dataclass
class _Clock:
    """Maps wall time to simulated physics steps for one vehicle."""

    wall_ref_s: float = 0.0
    steps_ref: int = 0
    speed: float = math.nan
    running: bool = False


class VehicleRunner:
    """A vehicle, its links and its clock. With `link` settings that impair anything, every link
    is an EmulatedLink (bridge.link_emulation), counted in `vehicle.link_emulation`. With a
    `signing_key` (MAVLink 2 signing, bridge.signing) each link signs what it sends (link id = its
    index) and only correctly signed messages reach the vehicle; rejections count as bad input."""

    def __init__(self, vehicle: Vehicle, endpoints: list[Endpoint], link: LinkSettings | None = None,
                 signing_key: bytes | None = None) -> None:  # fmt: skip
        self.vehicle = vehicle
        self.signature_check = SignatureCheck(signing_key) if signing_key is not None else None
        if link is not None and link.active:
            vehicle.link_settings = link
            self.links = [EmulatedLink(e, vehicle.sysid, COMPONENT_ID, link, i, vehicle.link_emulation,
                                       signing_key=signing_key, link_id=i) for i, e in enumerate(endpoints)]  # fmt: skip
        else:
            self.links = [Link(e, vehicle.sysid, COMPONENT_ID, signing_key, link_id=i) for i, e in enumerate(endpoints)]
        self.emulated = [(i, link) for i, link in enumerate(self.links) if isinstance(link, EmulatedLink)]
        self.clock = _Clock()
        self.lag_reported = False
        self.ticks = 0

    def open(self) -> None:
        for link in self.links:
            link.open()

    def close(self) -> None:
        for link in self.links:
            link.close()

    def flush(self) -> None:
        """Send the vehicle's outbox: peer None to every link, else to the link it names."""
        out = self.vehicle.outbox
        if not out:
            return
        self.vehicle.outbox = []
        for msg, peer in out:
            if peer is None:
                for link in self.links:
                    link.send(msg)
            else:
                link_index, address = peer
                self.links[link_index].send(msg, address)
        for link in self.links:
            link.flush()

    def release(self, now_s: float) -> float:
        """Emulated links: send what is due, hand the vehicle what has arrived by `now_s`; returns
        when the next held datagram is due (inf without emulation)."""
        if not self.emulated:
            return math.inf
        for i, link in self.emulated:
            for msg, address in link.pump(now_s):
                self.receive(msg, (i, address), now_s)
        return min(link.next_due_s() for _, link in self.emulated)

    def receive(self, msg, peer, wall_s: float) -> None:
        """One message from link `peer[0]`: the signature check (if signing), the vehicle, replies out."""
        if self.signature_check is not None and msg.get_type() != "BAD_DATA":
            reason = self.signature_check.check_message(msg, peer[0])
            if reason is not None:
                self.vehicle.reject(reason, f"{msg.get_type()} from {msg.get_srcSystem()}:{msg.get_srcComponent()}")
                return
        self.vehicle.handle(msg, peer, wall_s)
        self.flush()

    def service(self, now_s: float) -> float:
        """Step the vehicle up to wall time `now_s`; returns the wall time of its next step."""
        v = self.vehicle
        v.poll(now_s)
        for link in self.links:
            link.poll(now_s)
        if v.lockstep_active:
            self.clock.running = False
            self.flush()
            return math.inf
        c = self.clock
        speed = v.speed_factor
        if not c.running or speed != c.speed:
            c.wall_ref_s, c.steps_ref, c.speed, c.running = now_s, v.step_count, speed, True
        dt = v.physics_dt_s
        due = c.steps_ref + int((now_s - c.wall_ref_s) * speed / dt)
        n = 0
        while v.step_count < due and n < MAX_CATCH_UP_STEPS and not v.lockstep_active:
            v.tick()
            n += 1
        self.ticks += n
        if (due - v.step_count) * dt > MAX_LAG_S:
            if not self.lag_reported:
                log.warning("sysid %d cannot keep up with speed factor %g; dropping the lag", v.sysid, speed)
                self.lag_reported = True
            c.wall_ref_s, c.steps_ref = now_s, v.step_count
        self.flush()
        if v.lockstep_active:
            return math.inf
        return c.wall_ref_s + (v.step_count + 1 - c.steps_ref) * dt / speed


class Server:
    """Runs vehicles until `stop()` (or a duration) ends it; open() binds, close() releases."""

    def __init__(self, runners: list[VehicleRunner]) -> None:
        self.runners = runners
        self._stop = threading.Event()
        self._sock_owner: dict = {}
        self._opened = False

    def open(self) -> None:
        unix_us = int(time.time() * 1e6)
        try:
            for r in self.runners:
                r.open()
                if r.vehicle.config.unix_start_us == 0:
                    r.vehicle.config = _with_unix(r.vehicle.config, unix_us)
        except OSError:
            self.close()
            raise
        self._opened = True

    def close(self) -> None:
        for r in self.runners:
            r.close()
        self._opened = False

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def _sockets(self) -> dict:
        owners = {}
        for r in self.runners:
            for i, link in enumerate(r.links):
                for s in link.sockets():
                    owners[s] = (r, i, link)
        return owners

    def run(self, duration_s: float | None = None) -> None:
        """Serve until stopped, or for `duration_s` wall seconds."""
        if not self._opened:
            self.open()
        t_end = math.inf if duration_s is None else time.monotonic() + duration_s
        busy_s, window_start = 0.0, time.monotonic()
        while not self._stop.is_set():
            t0 = time.monotonic()
            if t0 >= t_end:
                break
            next_due = min((min(r.release(t0), r.service(t0)) for r in self.runners), default=math.inf)
            owners = self._sockets()
            t1 = time.monotonic()
            timeout = min(max(next_due - t1, 0.0), MAX_WAIT_S, max(t_end - t1, 0.0))
            busy_s += t1 - t0
            try:
                readable, _, _ = select.select(list(owners), [], [], timeout)
            except (OSError, ValueError):  # a socket closed under us (TCP peer gone)
                continue
            t2 = time.monotonic()
            for sock in readable:
                r, link_index, link = owners[sock]
                for msg, address in link.read(sock):
                    r.receive(msg, (link_index, address), t2)
            busy_s += time.monotonic() - t2
            if t2 - window_start >= 1.0:  # SYS_STATUS.load: share of the wall time spent working
                load = int(1000 * busy_s / (t2 - window_start))
                for r in self.runners:
                    r.vehicle.load_permille = load
                busy_s, window_start = 0.0, t2

    def run_in_thread(self) -> threading.Thread:
        """Start `run()` in a daemon thread (tests, tools); stop() and join() it to end."""
        if not self._opened:
            self.open()
        t = threading.Thread(target=self.run, name="bridge-server", daemon=True)
        t.start()
        return t


def _with_unix(config, unix_us: int):
    import dataclasses

    return dataclasses.replace(config, unix_start_us=unix_us)


def cpu_seconds() -> float:
    """User + system CPU time of this process so far (s)."""
    t = os.times()
    return t.user + t.system
