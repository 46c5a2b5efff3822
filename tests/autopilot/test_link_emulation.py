"""Link emulation (`arsquad sim --link-loss --link-delay-ms --link-jitter-ms --link-seed`): the
pure LinkEmulator (loss within binomial bounds, the uniform delay distribution, seeded
determinism, the zero-settings identity, TCP order) and `arsquad sim` over real sockets with a
pymavlink client measuring loss and round-trip delay with PINGs; lockstep with loss never hangs
and never steps twice on one setpoint."""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest
from conftest import GroundStation, free_ports, subprocess_vehicle
from pymavlink.dialects.v20 import common as mavlink

from bridge.link_emulation import FROM_PEER, TO_PEER, LinkEmulator, LinkSettings


def _run(em: LinkEmulator, n: int, period_s: float = 0.001):
    """Push items 0..n-1 every period_s; (delivered item -> delay s, delivery order)."""
    delays, order = {}, []
    for i in range(n):
        t = i * period_s
        em.push(t, i)
        for item in em.pop_due(t):
            delays[item] = t - item * period_s
            order.append(item)
    t = n * period_s
    while len(em):
        t = max(t, em.next_due_s())
        for item in em.pop_due(t):
            delays[item] = t - item * period_s
            order.append(item)
    return delays, order


def _binomial_ok(k: int, n: int, p: float, z: float = 5.0) -> bool:
    return abs(k - n * p) <= z * math.sqrt(n * p * (1 - p))


@pytest.mark.parametrize("loss", [0.05, 0.1, 0.3])
def test_loss_rate_within_binomial_bounds(loss):
    n = 20000
    em = LinkEmulator(LinkSettings(loss=loss, seed=3))
    delays, order = _run(em, n)
    assert em.dropped + em.passed == n and len(delays) == em.passed
    assert _binomial_ok(em.dropped, n, loss), (em.dropped, n * loss)
    assert order == sorted(order) and all(d == 0 for d in delays.values())  # loss alone: no delay, no reordering
    # losses independent of each other: runs of losses as long as a Bernoulli process makes them
    lost = np.ones(n, bool)
    lost[list(delays)] = False
    both = int(np.sum(lost[1:] & lost[:-1]))
    assert _binomial_ok(both, n - 1, loss * loss, z=6.0), (both, (n - 1) * loss * loss)


def test_delay_is_uniform_about_the_mean():
    n, d, j = 20000, 0.020, 0.010
    em = LinkEmulator(LinkSettings(delay_s=d, jitter_s=j, seed=1))
    delays, order = _run(em, n, period_s=1e-4)
    x = np.array([delays[i] for i in range(n)])  # no loss: every one delivered
    # delivered at the first pop at or after its time: within one push period of its draw
    assert x.min() >= d - j - 1e-9 and x.max() <= d + j + 1e-4 + 1e-9
    assert abs(x.mean() - d) < 5 * (j / math.sqrt(3)) / math.sqrt(n) + 1e-4
    assert x.std() == pytest.approx(j / math.sqrt(3), rel=0.03)  # U(-j, j): sigma = j / sqrt(3)
    hist, _ = np.histogram(x, bins=10, range=(d - j, d + j + 1e-4))
    assert all(_binomial_ok(h, n, 0.1) for h in hist), hist  # flat: uniform, not normal
    assert order != sorted(order) and em.delayed == n  # jitter wider than the spacing reorders


def test_fixed_delay_keeps_order_and_clips_at_zero():
    dt = 2.0**-10  # binary-exact times: each delivered exactly 5 pushes later
    delays, order = _run(LinkEmulator(LinkSettings(delay_s=5 * dt, seed=2)), 500, period_s=dt)
    assert order == list(range(500)) and all(d == 5 * dt for d in delays.values())
    delays, _ = _run(LinkEmulator(LinkSettings(delay_s=0.001, jitter_s=0.004, seed=2)), 2000)
    x = np.array(list(delays.values()))
    assert x.min() == 0.0 and x.max() <= 0.005 + 1e-3  # delay + jitter < 0 is delivered at once, never early


def test_seeded_determinism_and_independent_directions():
    s = LinkSettings(loss=0.2, delay_s=0.01, jitter_s=0.005, seed=42)
    a = _run(LinkEmulator(s, (0, TO_PEER)), 3000)
    b = _run(LinkEmulator(s, (0, TO_PEER)), 3000)
    assert a == b  # the same seed and stream: the same drops and the same delays
    for other in (LinkEmulator(s, (0, FROM_PEER)), LinkEmulator(s, (1, TO_PEER)),
                  LinkEmulator(LinkSettings(0.2, 0.01, 0.005, seed=43), (0, TO_PEER))):  # fmt: skip
        c = _run(other, 3000)
        assert set(c[0]) != set(a[0])  # each direction and link its own draws


def test_zero_settings_are_the_identity():
    s = LinkSettings()
    assert not s.active
    em = LinkEmulator(s)
    for i in range(100):
        assert em.push(i * 0.01, ("datagram", i))
        assert em.pop_due(i * 0.01) == [("datagram", i)] and len(em) == 0
    assert (em.dropped, em.delayed, em.passed) == (0, 0, 100)


def test_ordered_stream_never_loses_or_reorders():
    em = LinkEmulator(LinkSettings(loss=0.5, delay_s=0.02, jitter_s=0.015, seed=5), ordered=True)
    delays, order = _run(em, 3000, period_s=1e-4)
    assert order == list(range(3000)) and em.dropped == 0  # TCP: delay only, in order
    assert min(delays.values()) >= 0.005 - 1e-9


@pytest.mark.parametrize("kw,message", [({"loss": 1.5}, "--link-loss"), ({"delay_s": -0.001}, "--link-delay-ms"),
                                        ({"jitter_s": math.nan}, "--link-jitter-ms")])  # fmt: skip
def test_bad_settings_are_clear_errors(kw, message):
    with pytest.raises(ValueError, match=message):
        LinkSettings(**kw)


# ---- over real sockets ------------------------------------------------------------------------
def _summary_counts(output: str) -> dict:
    m = re.search(r"sent (\d+) dropped, (\d+) delayed; received (\d+) dropped, (\d+) delayed", output)
    assert m, output
    return dict(zip(("sent_dropped", "sent_delayed", "received_dropped", "received_delayed"), map(int, m.groups())))


def test_sim_with_link_loss_and_delay_measured_by_a_client():
    """PINGs each in their own datagram: the vehicle sees (1 - P) of them, a reply returns with
    (1 - P)^2, after 2 D +- 2 J; the counts at exit agree with what the client saw."""
    port = free_ports(1)
    loss, d_ms, j_ms, n = 0.2, 30.0, 10.0, 300
    args = ("--mavlink", f"udpout:127.0.0.1:{port}", "--link-loss", str(loss), "--link-delay-ms", str(d_ms),
            "--link-jitter-ms", str(j_ms), "--link-seed", "7")  # fmt: skip
    with subprocess_vehicle(*args) as p:
        assert "link loss 0.2, delay 30 +- 10 ms (uniform), seed 7" in p.ready_lines[0]
        gcs = GroundStation(port)
        try:
            gcs.wait("HEARTBEAT", 10.0)  # a udpout vehicle sends to us; replies come back to our port
            t0 = time.monotonic()
            sent_at, rtt_s = {}, {}
            for seq in range(n):
                sent_at[seq] = time.monotonic()
                gcs.mav.ping_send(int((sent_at[seq] - t0) * 1e6), seq, 0, 0)
                end = time.monotonic() + 0.01
                while (left := end - time.monotonic()) > 0:
                    m = gcs.conn.recv_match(type="PING", blocking=True, timeout=left)
                    if m is not None and m.target_system == 255:
                        rtt_s.setdefault(m.seq, time.monotonic() - sent_at[m.seq])
            end = time.monotonic() + 0.5
            while (left := end - time.monotonic()) > 0:
                m = gcs.conn.recv_match(type="PING", blocking=True, timeout=left)
                if m is not None and m.target_system == 255:
                    rtt_s.setdefault(m.seq, time.monotonic() - sent_at[m.seq])
        finally:
            gcs.close()
    counts = _summary_counts(p.output)
    assert _binomial_ok(len(rtt_s), n, (1 - loss) ** 2), len(rtt_s)
    x = np.array(list(rtt_s.values()))
    assert x.min() >= 2 * (d_ms - j_ms) / 1e3 - 1e-3  # never faster than the emulated delay
    assert np.median(x) == pytest.approx(2 * d_ms / 1e3, abs=0.012)  # two uniform delays: median 2 D
    assert np.percentile(x, 90) < 2 * (d_ms + j_ms) / 1e3 + 0.03  # loaded machine: a little slack
    # the vehicle's statistics: the PINGs (and nothing else) came in; its own datagrams went out
    received = counts["received_dropped"] + counts["received_delayed"]
    assert received == n and _binomial_ok(counts["received_dropped"], n, loss)
    sent = counts["sent_dropped"] + counts["sent_delayed"]
    assert sent > n and _binomial_ok(counts["sent_dropped"], sent, loss)


def test_lockstep_with_loss_does_not_hang_nor_step_twice():
    """`--lockstep` with 10 % loss: a client that waits a bounded time and re-sends its setpoint,
    stamped with the time_boot_ms of the telemetry it answers, keeps the flight going; the vehicle
    steps once per stamp (a repeat is answered with the step's telemetry again), so time moves one
    control period per step, never two (issue 12, item 2); the vehicle itself never blocks."""
    port = free_ports(1)
    thrust = 0.5 + 0.0625
    args = ("--mavlink", f"udpout:127.0.0.1:{port}", "--lockstep", "--control-period", "0.01", "--start-task", "hover",
            "--link-loss", "0.1", "--link-seed", "1")  # fmt: skip
    with subprocess_vehicle(*args) as p:
        gcs = GroundStation(port)
        try:
            gcs.wait("HEARTBEAT", 10.0)
            for _ in range(5):  # commands are lost too: retry until the mode and arming show
                gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 10000, 0, 0, 0, 0, 0)
                time.sleep(0.05)
            sp = lambda t_ms: gcs.mav.set_attitude_target_send(t_ms, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, thrust)  # noqa: E731
            accepted = set()  # OFFBOARD, then arming (both ACKs seen: the vehicle steps per setpoint now)
            end = time.monotonic() + 20.0
            while time.monotonic() < end and len(accepted) < 2:
                sp(0)
                cmd = mavlink.MAV_CMD_DO_SET_MODE if not accepted else mavlink.MAV_CMD_COMPONENT_ARM_DISARM
                params = (1, 6, 0) if cmd == mavlink.MAV_CMD_DO_SET_MODE else (1, 0, 0)
                gcs.mav.command_long_send(1, 1, cmd, 0, *params, 0, 0, 0, 0)
                ack = gcs.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
                if ack is not None and ack.command == cmd and ack.result == mavlink.MAV_RESULT_ACCEPTED:
                    accepted.add(cmd)
            assert len(accepted) == 2, f"never armed in OFFBOARD through the lossy link: {accepted}"
            quiet_until = time.monotonic() + 5.0  # the unstamped steps above all answered: silence
            while gcs.collect(0.3, "LOCAL_POSITION_NED") and time.monotonic() < quiet_until:
                pass
            first, unstamped = None, 0
            for _ in range(20):  # one unstamped step (again if it or its answer was lost): a known time
                sp(0)
                unstamped += 1
                got = gcs.collect(0.3, "LOCAL_POSITION_NED")
                if got:
                    first = got[-1]
                    break
            assert first is not None
            times, resends, repeats_seen, stamps = [first.time_boot_ms], 0, 0, set()
            t_start = time.monotonic()
            while len(times) < 201 and time.monotonic() - t_start < 30.0:
                sp(times[-1])  # answers the latest telemetry; the same again after a loss
                stamps.add(times[-1])
                lpn = gcs.conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.1)
                if lpn is None:
                    resends += 1  # lost one way or the other: send the same again
                    continue
                if lpn.time_boot_ms == times[-1]:
                    repeats_seen += 1  # a repeat's answer, or a late copy
                    continue
                times.append(lpn.time_boot_ms)
        finally:
            gcs.close()
    assert len(times) == 201, (len(times), resends)  # it kept going: bounded waits, no stall
    steps = np.diff(times)
    assert resends > 0 and np.all(steps >= 10) and np.all(steps % 10 == 0)
    # one control period per stamp, never two: time moved no further than the stamps that went out
    # (and the unstamped steps of the start, whose answers a busy machine may bring late)
    assert (times[-1] - times[0]) // 10 <= len(stamps) + unstamped, (times[-1] - times[0], len(stamps), unstamped)
    assert np.mean(steps == 10) > 0.8
    m = re.search(r"lockstep: (\d+) repeated setpoints not stepped again", p.output)
    assert m and int(m[1]) > 0, p.output[-400:]


def test_tcp_link_is_delayed_in_order_never_lost():
    """On a tcpin link the emulation delays the stream (both ways) but loses nothing: every PING
    is answered, after at least twice the delay, in the order sent."""
    from pymavlink import mavutil

    port = free_ports(1)
    args = ("--mavlink", f"tcpin:127.0.0.1:{port}", "--link-loss", "0.5", "--link-delay-ms", "30", "--link-jitter-ms", "10")
    with subprocess_vehicle(*args) as p:
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190)
        try:
            assert conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
            sent_at, rtt_s, order = {}, {}, []
            for seq in range(40):
                sent_at[seq] = time.monotonic()
                conn.mav.ping_send(0, seq, 0, 0)
                time.sleep(0.005)
            end = time.monotonic() + 5.0
            while len(rtt_s) < 40 and time.monotonic() < end:
                m = conn.recv_match(type="PING", blocking=True, timeout=0.2)
                if m is not None and m.target_system == 255:
                    rtt_s[m.seq] = time.monotonic() - sent_at[m.seq]
                    order.append(m.seq)
        finally:
            conn.close()
    assert order == list(range(40))  # all of them, in order: a stream loses and reorders nothing
    assert min(rtt_s.values()) >= 2 * 0.02 - 1e-3  # two delays of at least D - J
    counts = _summary_counts(p.output)
    assert counts["sent_dropped"] == 0 and counts["received_dropped"] == 0
    assert counts["received_delayed"] >= 1 and counts["sent_delayed"] > 40
