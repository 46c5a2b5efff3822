"""pilot.takeoff: the end of a takeoff judged on the autopilot's positions (height band, steady by
their slope), not its velocity estimate; the error names what was last seen."""

import math
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.modes import Mode
from bridge.pilot.link import PilotError
from bridge.pilot.takeoff import START_HEIGHT_TOLERANCE_M, STEADY_SPAN_S, StartCheck, wait_at_start


def lpn(t_ms, up_m, east_m=0.0, claimed_v=(0.0, 0.0, 0.0)):
    return mavlink.MAVLink_local_position_ned_message(t_ms, 0.0, east_m, -up_m, *claimed_v)


def feed(check, samples):
    return [check.update(m) for m in samples]


def test_a_steady_hold_off_the_start_height_but_within_the_band_is_the_start():
    check = StartCheck(10.0)
    # PX4 SIH: holds 0.7 m above, its velocity estimate saying 0.5 m/s east while it stays put
    done = feed(check, [lpn(t, 10.7, claimed_v=(0.0, 0.5, 0.0)) for t in range(0, 1000, 20)])
    assert not any(done[: int(STEADY_SPAN_S / 0.02)])  # not before a span of positions is seen
    assert done[-1] and math.isclose(check.speed_m_s, 0.0, abs_tol=1e-12)


def test_moving_or_outside_the_height_band_is_not_the_start():
    climbing = StartCheck(10.0)
    assert not any(feed(climbing, [lpn(t, 9.5 + 0.001 * t) for t in range(0, 1000, 20)]))  # 1 m/s up
    assert climbing.speed_m_s == pytest.approx(1.0)
    high = StartCheck(10.0)
    assert not any(feed(high, [lpn(t, 10.0 + START_HEIGHT_TOLERANCE_M + 0.05) for t in range(0, 1000, 20)]))
    drifting = StartCheck(10.0)
    assert not any(feed(drifting, [lpn(t, 10.0, east_m=0.0005 * t) for t in range(0, 1000, 20)]))  # 0.5 m/s east


class FakeLink:
    def __init__(self, samples, mode):
        self.samples, self.mode, self.latest = iter(samples), mode, {}

    def wait_for(self, predicate, timeout_s, what):
        for m in self.samples:  # one message per pump, the real link's loop without its clock
            self.latest["LOCAL_POSITION_NED"] = m
            if predicate():
                return True
        raise PilotError(f"timed out after {timeout_s:g} s waiting for {what}")


def test_wait_ends_in_the_hold_mode_only_and_a_timeout_says_what_it_saw():
    steady = [lpn(t, 10.2) for t in range(0, 2000, 20)]
    wait_at_start(FakeLink(steady, Mode.AUTO_LOITER), 10.0, Mode.AUTO_LOITER, 90.0)
    with pytest.raises(PilotError) as err:
        wait_at_start(FakeLink(steady, Mode.AUTO_TAKEOFF), 10.0, Mode.AUTO_LOITER, 90.0)
    text = str(err.value)
    assert "timed out after 90 s" in text and "steady hold in" in text
    assert "last seen 10.20 m up, moving 0.00 m/s" in text and "mode " + Mode.AUTO_TAKEOFF.label in text
