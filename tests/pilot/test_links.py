"""The pilot through bad links (issue 12, items 1 and 7): `arsquad sim --link-loss
--link-delay-ms --link-jitter-ms --link-seed` (seeded; its delays run on the wall clock), and the
PX4 stand-in for an autopilot that never sends AUTOPILOT_VERSION. The pilot decides from what
arrived: arsquad's vehicle is recognised through 10 % loss, an autopilot whose version never came
is "unconfirmed" (never "PX4"), and at 30 % loss a flight either flies or ends safely, never
crashes, never refuses blaming the wrong cause. Every wait is bounded."""

from __future__ import annotations

import re
import time

import pytest

from arsquad.ars.policy import load
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks.config import load_task
from bridge.pilot.link import PilotError
from bridge.pilot.pilot import Pilot, PilotConfig
from bridge.pilot.requests import Retry
from tests.pilot.px4_side import Px4Side
from tests.pilot.sim_helpers import ROOT, free_udp_port, sim_process

POLICIES = ROOT / "policies"
LINK_COUNTS = re.compile(r"sent (\d+) dropped, \d+ delayed; received (\d+) dropped")
# what a refusal through a bad link may blame: the link's evidence that did not come
LINK_CAUSES = ("no COMMAND_ACK", "was not confirmed", "and none came", "no PARAM_VALUE echo", "timed out",
               "heartbeat", "not arriving at")  # fmt: skip


def quiet(*_):
    pass


def link_args(loss: float, delay_ms: float, jitter_ms: float, seed: int) -> tuple[str, ...]:
    return ("--link-loss", str(loss), "--link-delay-ms", str(delay_ms), "--link-jitter-ms", str(jitter_ms),
            "--link-seed", str(seed))  # fmt: skip


def pilot(policy: str, port: int, duration_s: float = 5.0, **config) -> Pilot:
    task = load_task("hover", runtime_s=duration_s)
    cfg = PilotConfig(connect=f"udpin:127.0.0.1:{port}", duration_s=duration_s, **config)
    return Pilot(load(POLICIES / f"{policy}.yaml"), load_vehicle("x500"), task, cfg, log=quiet)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_arsquad_vehicle_is_recognised_through_10_percent_loss(seed):
    """The failure of issue 12: a motors policy refused "on PX4" because one AUTOPILOT_VERSION
    request was lost. Now every request is re-sent until its evidence comes."""
    port = free_udp_port()
    with sim_process(port, *link_args(0.1, 20, 10, seed)) as proc:
        p = pilot("hover-x500-motors", port)
        p.open()
        try:
            t0 = time.monotonic()
            p.connect_and_check()
            took_s = time.monotonic() - t0
        finally:
            p.close()
    counts = LINK_COUNTS.search(proc.stdout.read())
    assert counts and int(counts[1]) > 0  # the link did lose datagrams
    assert p.identity.confirmed and p.identity.name == "arsquad sim" and "motors" in p.identity.controls
    assert p.lockstep is False and took_s < 30


def test_an_autopilot_without_autopilot_version_is_unconfirmed_not_px4():
    """The PX4 stand-in ACKs every AUTOPILOT_VERSION request and never sends it: a motors policy
    is refused naming the missing version (not "cannot be flown on PX4"), after the bounded tries."""
    port = free_udp_port()
    px4 = Px4Side(port, sends_version=False)
    px4.start()
    try:
        p = pilot("hover-x500-motors", port, retry=Retry(total_s=1.5))
        t0 = time.monotonic()
        with pytest.raises(PilotError) as err:
            p.fly()
        assert time.monotonic() - t0 < 10
    finally:
        px4.stop()
    text = str(err.value)
    assert "needs arsquad's own vehicle, known by its AUTOPILOT_VERSION, and none came" in text
    assert "requests in 1.5 s" in text and "heartbeat says PX4" in text and "cannot be flown on PX4" not in text
    asked = [e for e in px4.log if e[0] == "version_requested"]
    assert len(asked) >= 2 and not px4.armed  # re-sent (alternating with command 520), and refused before arming


def test_a_ctbr_policy_flies_an_unconfirmed_px4_by_its_heartbeat_and_says_so():
    port = free_udp_port()
    px4 = Px4Side(port, sends_version=False)
    px4.start()
    try:
        p = pilot("hover-x500-ctbr", port, duration_s=2.0, retry=Retry(total_s=1.5))
        p.task = load_task("hover", start_position_enu_m=(0.0, 0.0, 3.0), target_position_enu_m=(0.0, 0.0, 3.0),
                           runtime_s=2.0)  # fmt: skip
        result = p.fly()
    finally:
        px4.stop()
    assert result.autopilot == "PX4" and not result.autopilot_confirmed
    assert result.reason == "duration" and result.landed and result.disarmed
    warned = [text for _, text, level in result.events if level == "WARN" and "AUTOPILOT_VERSION never came" in text]
    assert warned and "flying PX4's sequence on the heartbeat's word" in warned[0]
    assert any("heartbeat only; AUTOPILOT_VERSION unconfirmed" in text for _, text, _ in result.events)


@pytest.mark.parametrize("policy,seed", [("hover-x500-ctbr", 30), ("hover-x500-motors", 31)])
def test_at_30_percent_loss_the_pilot_flies_or_ends_safely(policy, seed):
    """30 % loss each way, 20 +- 10 ms: the whole flight, or a trip that holds, lands and
    disarms; a refusal only naming what the link did not deliver; never a crash. The default
    limits: the nominal motors policy flips at about 500 deg/s here, which the tilt lookahead
    trips at 15-20 deg (a trip at the 60 deg tilt alone came too late in 2 of 15 bench flights;
    docs/robustness.md)."""
    port = free_udp_port()
    t0 = time.monotonic()
    with sim_process(port, *link_args(0.3, 20, 10, seed)) as proc:
        p = pilot(policy, port, duration_s=5.0)
        try:
            result = p.fly()
            error = None
        except PilotError as exc:
            result, error = None, str(exc)
    assert time.monotonic() - t0 < 240
    sim_output = proc.stdout.read()
    assert "; crashed" not in sim_output, sim_output[-400:]
    counts = LINK_COUNTS.search(sim_output)
    assert counts and int(counts[1]) > 0 and int(counts[2]) > 0
    if error is not None:  # refused before arming: only for what the link did not deliver
        assert any(cause in error for cause in LINK_CAUSES) and "cannot be flown on PX4" not in error, error
        assert p.link.armed is False
        return
    assert result.autopilot == "arsquad sim"  # identified from its AUTOPILOT_VERSION, through the loss
    if result.reason == "duration":
        assert len(result.trace) == 251
    else:  # a trip (tilt, stale telemetry, heartbeat): held, landed, disarmed
        assert any(f"safety: {result.reason}" in text for _, text, _ in result.events)
    assert result.landed and result.disarmed
