"""The relay used for the pilot's latency checks and the MAVSDK parity recordings (one link
emulation: bridge.link_emulation, tested on its own in tests/autopilot/test_link_emulation.py):
over real sockets a datagram arrives no sooner than the delay, both ways; a lost one never; with
recording on, both directions are recorded as they reached the relay."""

import socket
import time

from bridge.link_emulation import LinkSettings
from tests.pilot.relay import DelayRelay, Relay
from tests.pilot.sim_helpers import free_udp_port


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


def test_relay_loses_what_its_settings_lose_and_records_both_ways():
    relay_port, client_port = free_udp_port(), free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as autopilot, \
         socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client, \
         Relay(relay_port, client_port, record=True) as clean:  # fmt: skip
        client.bind(("127.0.0.1", client_port))
        client.settimeout(2.0)
        autopilot.settimeout(2.0)
        autopilot.sendto(b"heartbeat", ("127.0.0.1", relay_port))
        data, relay_addr = client.recvfrom(100)
        client.sendto(b"command", relay_addr)
        assert data == b"heartbeat" and autopilot.recvfrom(100)[0] == b"command"
    assert [(d, b) for _, d, b in clean.records] == [("in", b"heartbeat"), ("out", b"command")]
    relay_port, client_port = free_udp_port(), free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as autopilot, \
         socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client, \
         Relay(relay_port, client_port, LinkSettings(loss=1.0)) as dead:  # fmt: skip
        client.bind(("127.0.0.1", client_port))
        client.settimeout(0.3)
        for _ in range(20):
            autopilot.sendto(b"telemetry", ("127.0.0.1", relay_port))
        try:
            client.recvfrom(100)
            raise AssertionError("a datagram crossed a link that loses all")
        except socket.timeout:
            pass
    assert dead.emulators["in"].dropped == 20 and dead.forwarded == 0
