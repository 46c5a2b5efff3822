"""The delay relay used for the pilot's latency checks: the queue releases items after the delay in
order, and over real sockets a datagram arrives no sooner than the delay, both ways."""

import socket
import time

import pytest

from tests.pilot.relay import DelayQueue, DelayRelay
from tests.pilot.sim_helpers import free_udp_port


def test_queue_releases_after_the_delay_in_push_order():
    q = DelayQueue(0.010)
    q.push(1.000, "a")
    q.push(1.002, "b")
    q.push(1.002, "c")
    assert q.pop_due(1.0099) == []
    assert q.pop_due(1.010) == ["a"]
    assert q.next_due_s() == pytest.approx(1.012)
    assert q.pop_due(1.5) == ["b", "c"]
    assert q.next_due_s() is None


def test_queue_rejects_a_negative_delay():
    with pytest.raises(ValueError, match="delay must be >= 0"):
        DelayQueue(-0.001)


def test_relay_delays_both_ways_over_udp():
    delay_s = 0.030
    relay_port, pilot_port = free_udp_port(), free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as autopilot, \
         socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as pilot, \
         DelayRelay(relay_port, pilot_port, delay_s):  # fmt: skip
        pilot.bind(("127.0.0.1", pilot_port))
        pilot.settimeout(2.0)
        autopilot.settimeout(2.0)
        t0 = time.perf_counter()
        autopilot.sendto(b"telemetry", ("127.0.0.1", relay_port))
        data, relay_addr = pilot.recvfrom(100)
        t1 = time.perf_counter()
        assert data == b"telemetry" and t1 - t0 >= delay_s
        pilot.sendto(b"setpoint", relay_addr)
        data, _ = autopilot.recvfrom(100)
        assert data == b"setpoint" and time.perf_counter() - t1 >= delay_s
