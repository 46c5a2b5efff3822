"""The retry and ACK logic (bridge/pilot/requests.py), pure: a fake clock and a scripted
autopilot whose answers are lost, duplicated, late or addressed elsewhere; then the link's own
loop (`AutopilotLink.command`, `request_stream`, `fetch_message`, `read_param`, `set_param`)
over a fake connection on the same fake clock: no socket, no waiting."""

from __future__ import annotations

import heapq
import itertools

import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.pilot import link as link_module
from bridge.pilot.link import AutopilotLink, PilotError
from bridge.pilot.requests import CommandRequest, MessageRequest, Retry, StreamRequest, ack_matches

US = (245, 191)
AP = (1, 1)
ACCEPTED, DENIED, IN_PROGRESS = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_IN_PROGRESS
ARM, INTERVAL = mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL


def from_ap(msg, src=AP):
    """A message as decoded from the wire, sent by `src`."""
    mav = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return mavlink.MAVLink(None).parse_char(msg.pack(mav))


def ack(command, result=ACCEPTED, to=US, src=AP):
    return from_ap(mavlink.MAVLink_command_ack_message(command, result, 0, 0, to[0], to[1]), src)


def run(req, answers, horizon_s=60.0):
    """Drive `req` on a fake clock: try n (0, 1, ...) is answered by answers(n) -> [(delay_s, msg)]
    (empty: lost). Returns the try times."""
    events, order, tries_at, t = [], itertools.count(), [], req.started_s
    while t <= req.started_s + horizon_s:
        if req.due(t):
            n = req.sent()
            tries_at.append(t)
            for delay_s, msg in answers(n):
                heapq.heappush(events, (t + delay_s, next(order), msg))
        if req.done or req.expired(t) or (isinstance(req, MessageRequest) and req.all_refused()):
            return tries_at
        t_next = min(req.next_event_s(), events[0][0] if events else float("inf"))
        t = max(t, t_next)
        while events and events[0][0] <= t:
            _, _, msg = heapq.heappop(events)
            if msg.get_type() == "COMMAND_ACK":
                req.on_ack(msg, t)
            elif hasattr(req, "on_message"):
                req.on_message(msg, t) if isinstance(req, StreamRequest) else req.on_message(msg)
    raise AssertionError("did not end within the horizon")


def test_schedule_backs_off_and_is_bounded():
    r = Retry(first_wait_s=0.25, backoff=2.0, max_wait_s=1.0, total_s=4.0)
    assert r.try_offsets_s() == [0.0, 0.25, 0.75, 1.75, 2.75, 3.75]
    assert all(t < Retry().total_s for t in Retry().try_offsets_s()) and len(Retry().try_offsets_s()) == 10
    with pytest.raises(ValueError):
        Retry(first_wait_s=0.0)
    with pytest.raises(ValueError):
        Retry(backoff=0.5)


def test_never_answered_fails_at_the_total_time_after_every_try():
    req = CommandRequest(Retry(), 100.0, command=ARM, target=AP, us=US)
    tries_at = run(req, lambda n: [])
    assert [t - 100.0 for t in tries_at] == Retry().try_offsets_s()
    assert req.result is None and req.expired(108.0) and not req.expired(107.99)


def test_ack_of_a_lost_first_try_comes_for_the_second():
    req = CommandRequest(Retry(), 0.0, command=ARM, target=AP, us=US)
    tries_at = run(req, lambda n: [] if n == 0 else [(0.04, ack(ARM))])
    assert req.done and req.result == ACCEPTED and tries_at == [0.0, 0.25]


def test_late_ack_of_an_earlier_try_counts_and_the_duplicate_is_ignored():
    """Try 0's ACK arrives after try 1 went out (0.3 s late): it answers the request; try 1's
    own ACK (a duplicate of the answer) is then ignored, not taken for anything else."""
    req = CommandRequest(Retry(), 0.0, command=ARM, target=AP, us=US)
    tries_at = run(req, lambda n: [(0.3, ack(ARM))] if n == 0 else [(0.2, ack(ARM, DENIED))])
    assert tries_at == [0.0, 0.25] and req.result == ACCEPTED  # the first ACK to come is the answer
    assert not req.on_ack(ack(ARM, DENIED), 0.45) and req.ignored == 1 and req.result == ACCEPTED


@pytest.mark.parametrize("stray", [ack(INTERVAL), ack(ARM, to=(255, 190)), ack(ARM, src=(2, 1)), ack(ARM, src=(1, 154))],
                         ids=["other command", "addressed to another", "from another system", "from another component"])  # fmt: skip
def test_acks_that_do_not_answer_are_not_taken(stray):
    req = CommandRequest(Retry(total_s=1.0), 0.0, command=ARM, target=AP, us=US)
    run(req, lambda n: [(0.01, stray)])
    assert req.result is None and req.tries == len(Retry(total_s=1.0).try_offsets_s())


def test_broadcast_ack_counts():
    assert ack_matches(ack(ARM, to=(0, 0)), ARM, AP, US)


def test_in_progress_stops_resending_and_waits_for_the_result():
    req = CommandRequest(Retry(total_s=5.0), 0.0, command=ARM, target=AP, us=US)
    tries_at = run(req, lambda n: [(0.1, ack(ARM, IN_PROGRESS)), (5.05, ack(ARM))])
    assert tries_at == [0.0] and req.result == ACCEPTED  # 5.05 s: beyond total_s, within total_s of IN_PROGRESS


def test_stream_confirmed_by_its_ack_or_by_arriving_at_the_rate():
    def lpn(t_ms):
        return from_ap(mavlink.MAVLink_local_position_ned_message(t_ms, 0, 0, 0, 0, 0, 0))

    # every ACK lost; the stream comes at 50 Hz (one lost): confirmed by its arrivals
    req = StreamRequest(Retry(), 0.0, command=INTERVAL, target=AP, us=US, msg_type="LOCAL_POSITION_NED", interval_us=20_000)
    run(req, lambda n: [(0.05 + 0.02 * k, lpn(1000 + 20 * k)) for k in (0, 1, 3)] if n == 0 else [])
    assert req.done and req.by == "arrivals" and req.tries == 1
    # the stream at its old 30 Hz rate proves nothing; the ACK (lost once) does
    req = StreamRequest(Retry(), 0.0, command=INTERVAL, target=AP, us=US, msg_type="LOCAL_POSITION_NED", interval_us=20_000)
    slow = [(0.01 + 0.033 * k, lpn(1000 + 33 * k)) for k in range(20)]
    run(req, lambda n: slow if n == 0 else [(0.05, ack(INTERVAL))])
    assert req.done and req.by == "ack" and req.tries == 2
    # a refusal is final
    req = StreamRequest(Retry(), 0.0, command=INTERVAL, target=AP, us=US, msg_type="LOCAL_POSITION_NED", interval_us=20_000)
    run(req, lambda n: [(0.05, ack(INTERVAL, DENIED))])
    assert req.done and req.result == DENIED


def test_message_request_alternates_and_gives_up_early_when_every_command_is_refused():
    version = from_ap(mavlink.MAVLink_autopilot_version_message(0, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0, [0] * 18))
    cmds = (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)
    req = MessageRequest(Retry(), 0.0, msg_type="AUTOPILOT_VERSION", commands=cmds, target=AP, us=US)
    sent = []
    run(req, lambda n: sent.append(req.command_for_try(n)) or ([(0.03, version)] if n == 3 else []))
    assert sent == [512, 520, 512, 520] and req.message is version
    req = MessageRequest(Retry(), 0.0, msg_type="AUTOPILOT_VERSION", commands=cmds, target=AP, us=US)
    run(req, lambda n: [(0.02, ack(req.command_for_try(n), mavlink.MAV_RESULT_UNSUPPORTED))])
    assert req.all_refused() and req.tries == 2 and req.message is None


# ---- the link's loop over a fake connection, on a fake clock -----------------------------------
class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def monotonic(self) -> float:
        return self.t


class FakeConnection:
    """What AutopilotLink uses of a pymavlink connection. `answer(msg, n)` scripts the
    autopilot: the n-th message the pilot sent -> [(delay_s, reply)]; recv_match advances the
    fake clock to the next reply (or by its timeout)."""

    def __init__(self, clock: FakeClock, answer) -> None:
        self.clock, self.answer = clock, answer
        self.sent: list = []
        self.pending: list = []
        self._order = itertools.count()
        self.mav = mavlink.MAVLink(self, srcSystem=US[0], srcComponent=US[1])

    def write(self, buf: bytes) -> None:  # mav.*_send packs through here
        msg = mavlink.MAVLink(None).parse_char(buf)
        self.sent.append((self.clock.t, msg))
        for delay_s, reply in self.answer(msg, len(self.sent) - 1):
            heapq.heappush(self.pending, (self.clock.t + delay_s, next(self._order), reply))

    def recv_match(self, blocking=False, timeout=None):
        if self.pending and self.pending[0][0] <= self.clock.t:
            return heapq.heappop(self.pending)[2]
        if not blocking:
            return None
        until = self.clock.t + (timeout or 0.0)
        if self.pending and self.pending[0][0] <= until:
            self.clock.t = max(self.clock.t, self.pending[0][0])
            return heapq.heappop(self.pending)[2]
        self.clock.t = until
        return None

    def close(self) -> None:
        pass


@pytest.fixture
def fake(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(link_module.time, "monotonic", clock.monotonic)

    def make(answer) -> tuple[AutopilotLink, FakeConnection]:
        link = AutopilotLink("udpin:127.0.0.1:1", log=lambda *_: None)
        link.conn = FakeConnection(clock, answer)
        link.target = AP
        return link, link.conn

    return clock, make


def test_command_retries_lost_tries_and_takes_a_late_ack(fake):
    clock, make = fake
    # try 0 lost, try 1's ACK lost, try 2 answered late (after try 3 went out), try 3 answered too
    script = {0: [], 1: [], 2: [(0.6, ack(ARM))], 3: [(0.1, ack(ARM, DENIED))]}
    link, conn = make(lambda msg, n: script.get(n, []))
    t0 = clock.t
    assert link.command(ARM, 1) == ACCEPTED
    confirmations = [m.confirmation for _, m in conn.sent]
    assert [m.command for _, m in conn.sent] == [ARM] * 4 and confirmations == [0, 1, 2, 3]
    assert [round(t - t0, 4) for t, _ in conn.sent] == Retry().try_offsets_s()[:4]


def test_command_without_ack_is_a_clear_bounded_error(fake):
    clock, make = fake
    link, conn = make(lambda msg, n: [])
    t0 = clock.t
    with pytest.raises(PilotError, match=r"no COMMAND_ACK for command 511 \(SET_MESSAGE_INTERVAL\) after 10 tries in 8 s"):
        link.command(INTERVAL, 32, 20000)
    assert clock.t - t0 == pytest.approx(8.0, abs=0.03) and len(conn.sent) == 10


def test_stale_ack_before_the_request_is_not_its_answer(fake):
    """An ACK of an earlier command with the same id that was already waiting when the request
    went out does not answer it (the link drops what came before the first try)."""
    clock, make = fake
    link, conn = make(lambda msg, n: [(0.05, ack(ARM))] if n == 1 else [])
    conn.pending.append((clock.t - 0.01, -1, ack(ARM, DENIED)))  # in the socket before the request
    assert link.command(ARM, 1) == ACCEPTED and len(conn.sent) == 2


def test_unanswered_autopilot_version_after_bounded_tries(fake):
    clock, make = fake
    link, conn = make(lambda msg, n: [(0.02, ack(msg.command, ACCEPTED))])  # ACKed, never sent
    t0 = clock.t
    version, asked = link.fetch_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                        alternates=(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,))  # fmt: skip
    assert version is None and asked == "10 requests in 8 s" and clock.t - t0 == pytest.approx(8.0, abs=0.03)
    assert [m.command for _, m in conn.sent] == [512, 520] * 5
    assert all(m.param1 == (148 if m.command == 512 else 1) for _, m in conn.sent)


def test_param_set_waits_for_its_own_echo_not_an_earlier_reads(fake):
    clock, make = fake

    def value(v):
        return from_ap(mavlink.MAVLink_param_value_message(b"MIS_TAKEOFF_ALT", v, mavlink.MAV_PARAM_TYPE_REAL32, 10, 3))

    def answer(msg, n):
        if msg.get_type() == "PARAM_SET":  # the first set's echo lost; an old read's answer comes meanwhile
            return [(0.01, value(2.5))] if n == 0 else [(0.02, value(msg.param_value))]
        return []

    link, conn = make(answer)
    assert link.set_param("MIS_TAKEOFF_ALT", 10.0) == 10.0 and len(conn.sent) == 2
    link2, _ = make(lambda msg, n: [])
    with pytest.raises(PilotError, match="no PARAM_VALUE echo for setting MIS_TAKEOFF_ALT"):
        link2.set_param("MIS_TAKEOFF_ALT", 10.0)
    assert link2.read_param("NO_SUCH") is None


def test_a_trip_hands_back_with_the_sooner_safety_retry():
    """After a safety trip the hand-back's commands are re-sent on PilotConfig.safety_retry (the
    vehicle flies the policy's last setpoint until the mode switch arrives); otherwise, and
    afterwards, on the ordinary schedule."""
    from arsquad.ars.policy import load
    from arsquad.sim.vehicle import load_vehicle
    from arsquad.tasks.config import load_task
    from bridge.pilot.pilot import Pilot, PilotConfig
    from tests.pilot.sim_helpers import ROOT

    config = PilotConfig()
    p = Pilot(load(ROOT / "policies/hover-x500-ctbr.yaml"), load_vehicle("x500"), load_task("hover"), config, log=lambda *_: None)
    seen = []

    class Sequence:
        def hand_back(self, tripped, on_trip, land_after, land_timeout_s):
            seen.append((tripped, p.link.retry))
            return True, True

    p.sequence = Sequence()
    assert p.hand_back("tilt 61.0 deg over the 60 deg limit") == (True, True)
    assert p.hand_back("duration") == (True, True)
    assert seen == [(True, config.safety_retry), (False, config.retry)] and p.link.retry == config.retry
    assert config.safety_retry.first_wait_s < config.retry.first_wait_s and config.safety_retry.total_s == config.retry.total_s


def test_hand_back_goes_on_to_land_when_the_hold_was_acked_but_not_yet_shown():
    """At 30 % loss the heartbeats that would show the hold can all be lost: the ACK is the
    autopilot's word, so the landing goes on (a refusal still ends the hand-back)."""
    from bridge.modes import Mode
    from bridge.pilot.link import ModeRefused
    from bridge.pilot.px4 import Px4Sequence

    class Link:
        def __init__(self, hold_result):
            self.hold_result, self.sent, self.events = hold_result, [], []
            self.mode, self.armed, self.landed_state, self.decode_mode = Mode.OFFBOARD, True, 0, None

        def command(self, command, *params, keep_alive=None, retry=None):
            self.sent.append(command)
            if command == mavlink.MAV_CMD_NAV_LAND:
                self.landed_state, self.armed = mavlink.MAV_LANDED_STATE_ON_GROUND, False
            return self.hold_result if command == mavlink.MAV_CMD_DO_SET_MODE else ACCEPTED

        def wait_mode_shown(self, mode, keep_alive=None, timeout_s=3.0):
            raise PilotError("timed out after 3 s waiting for the heartbeat to show AUTO.LOITER")

        def wait_for(self, predicate, timeout_s, what):
            if not predicate():
                raise PilotError(f"timed out after {timeout_s:g} s waiting for {what}")
            return True

        def event(self, text, level="INFO"):
            self.events.append((text, level))

    link = Link(ACCEPTED)
    assert Px4Sequence(link).hand_back(True, "hold", True, 60.0) == (True, True)
    assert link.sent == [mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_LAND]
    assert any("going on" in text and level == "WARN" for text, level in link.events)
    link = Link(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
    assert Px4Sequence(link).hand_back(True, "hold", True, 60.0) == (False, False)
    assert link.sent == [mavlink.MAV_CMD_DO_SET_MODE] and issubclass(ModeRefused, PilotError)
