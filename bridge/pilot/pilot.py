"""The policy pilot: flies a policy file through MAVLink against a real or simulated autopilot.

The flight, autopilot-neutral: wait for an autopilot heartbeat (a quadrotor), ask for
AUTOPILOT_VERSION (is it arsquad's vehicle? only that one takes `motors` setpoints; one that never
came leaves the autopilot unconfirmed: `identify`), check the policy's control level can be
flown, request the telemetry it needs at its control rate (every request re-sent until its
evidence comes, within a bounded time: `requests`); then
the autopilot's own sequence (`px4.Px4Sequence`) arms, takes off to the task's start height and
switches to offboard control, and the policy flies: each new pair of LOCAL_POSITION_NED +
ATTITUDE_QUATERNION becomes the observation (`telemetry`, through the frames module), the one
policy `act` gives the action, the action goes out as its setpoint (`setpoint`). At the end
(duration, Ctrl-C or a safety trip, `safety`) the sequence hands back to the autopilot's hold or
landing, lands and disarms.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.ars.policy import Policy, act
from arsquad.sim.vehicle import VehicleParams
from arsquad.tasks import core
from arsquad.tasks.config import TaskConfig
from arsquad.tasks.trace import Trace, TraceRecorder
from bridge.pilot.ardupilot import ArduCopterSequence
from bridge.pilot.identify import Identity, identify, is_autopilot_heartbeat
from bridge.pilot.link import DEFAULT_CONNECT, AutopilotLink, PilotError
from bridge.pilot.px4 import Px4Sequence
from bridge.pilot.requests import Request, Retry
from bridge.pilot.safety import SafetyLimits, safety_trip
from bridge.pilot.setpoint import checked_action, setpoint_message, thrust_scale
from bridge.pilot.telemetry import PositionHistory, heading_aligned, state_from_telemetry, yaw_enu_rad

POSITION_HISTORY = 16  # LOCAL_POSITION_NED samples kept for velocity "position" (0.3 s at 50 Hz)
HOVER_SAMPLE_S = 1.0  # autopilot seconds of steady hold whose thrust setpoints give PX4's hover thrust
SEQUENCES = {"PX4": Px4Sequence, "arsquad sim": Px4Sequence, "ArduCopter": ArduCopterSequence}


@dataclass
class FlightResult:
    reason: str  # why the policy's control ended: "duration", "interrupted", or a safety trip
    trace: Trace  # per control step, from telemetry (ENU/FLU), with actions and task rewards
    success: bool  # the task's criterion over the flight (false unless it ran its duration)
    events: list = field(default_factory=list)  # (sim time s, text, level)
    landed: bool = False
    disarmed: bool = False
    lockstep: bool = False
    autopilot: str = ""
    latencies_s: list = field(default_factory=list)  # telemetry received -> setpoint sent
    thrust_scale: float = 1.0  # autopilot's hover thrust / the trained vehicle's (ctbr)
    heading_offset_deg: float = 0.0  # vehicle's heading at the policy's start - the task's (ENU)
    autopilot_confirmed: bool = False  # by its AUTOPILOT_VERSION (else the heartbeat's word only)
    setpoint_resends: int = 0  # lockstep: setpoints sent again because the next telemetry was late

    def summary(self, target_enu_m) -> dict:
        tr = self.trace
        err = np.linalg.norm(tr.position_enu_m - np.asarray(target_enu_m), axis=1) if len(tr) else np.zeros(1)
        half = err[len(err) // 2 :]
        return {
            "autopilot": self.autopilot,
            "lockstep": self.lockstep,
            "duration_s": float(tr.time_s[-1] - tr.time_s[0]) if len(tr) > 1 else 0.0,
            "steps": max(len(tr) - 1, 0),
            "rms_position_error_m": float(np.sqrt(np.mean(half**2))),
            "max_position_error_m": float(err.max()),
            "return": tr.total_reward,
            "success": bool(self.success),
            "landed": self.landed,
            "disarmed": self.disarmed,
            "end_reason": self.reason,
            "thrust_scale": self.thrust_scale,
            "heading_offset_deg": self.heading_offset_deg,
            "autopilot_confirmed": self.autopilot_confirmed,
            "setpoint_resends": self.setpoint_resends,
        }


@dataclass(frozen=True)
class PilotConfig:
    connect: str = DEFAULT_CONNECT
    duration_s: float = 10.0
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    heartbeat_wait_s: float = 10.0  # for the first autopilot heartbeat
    takeoff_timeout_s: float = 90.0  # wall s for pre-arm health (ArduCopter: 41 s simulated), and then the climb
    land_timeout_s: float = 60.0
    pre_offboard_setpoints_s: float = 0.5  # the stream PX4 wants before the switch
    land_after: bool = True
    # "policy": the policy's yaw-rate action flies, in the task's frame turned once at its start;
    # "hold": the frame turns with the vehicle every step (the policy sees no heading error) and
    # the yaw-rate setpoint is 0, the autopilot's own rate loop holding the heading (real
    # autopilots: their yaw loops are slower than the one the policies were trained on, and the
    # policy's yaw action oscillated there; bridge/pilot/README.md); "auto": hold on PX4 and
    # ArduCopter, policy on arsquad's own vehicle
    yaw: str = "auto"
    # "estimate": LOCAL_POSITION_NED's own velocity; "position": under the policy, the slope of its
    # last 0.1 s of positions (telemetry.position_velocity_ned; PX4 SIH's EKF2 velocity is biased
    # by up to 0.5 m/s against its own position and the truth: bridge/pilot/README.md, "PX4 SIH")
    velocity: str = "estimate"
    retry: Retry = field(default_factory=Retry)  # commands, streams, AUTOPILOT_VERSION, parameters
    # the hand-back's commands after a trip: re-sent sooner (a mode switch is idempotent, and the
    # vehicle flies the policy's last setpoint until it comes)
    safety_retry: Retry = field(default_factory=lambda: Retry(first_wait_s=0.05, max_wait_s=0.5))
    # lockstep: the last setpoint goes again when the telemetry it steps to has not come within
    # this (a lost setpoint or a lost step; the vehicle knows a repeat by its time stamp)
    lockstep_resend_s: float = 0.05


class Pilot:
    """One flight of one policy over one MAVLink connection. The constructor opens nothing."""

    def __init__(self, policy: Policy, params: VehicleParams, task: TaskConfig, config: PilotConfig,
                 log=print, on_step=None, on_event=None) -> None:  # fmt: skip
        """on_step(time_s, state_row, action, reward) sees every control step, on_event(time_s,
        text, level) every event, as they happen (e.g. a live Rerun stream); both must be cheap."""
        if task.control_rate_hz != policy.control_rate_hz:
            raise PilotError(f"task control rate {task.control_rate_hz} Hz != policy's {policy.control_rate_hz} Hz")
        self.policy = policy
        self.params = params
        self.config = config
        steps = max(int(round(config.duration_s * task.control_rate_hz)), 2)
        # the task judged over the flight's own length (its halves and windows scale with it)
        self.task = dataclasses.replace(task, runtime_s=steps * task.control_dt_s)
        self.on_step = on_step
        self.link = AutopilotLink(config.connect, log, on_event)
        self.link.retry = config.retry
        self.identity: Identity | None = None
        self.sequence = Px4Sequence(self.link)
        self.autopilot = ""
        self.autopilot_version = None
        self.thrust_scale = 1.0
        self.heading_offset_rad: float | None = None  # set at the policy's start
        if config.velocity not in ("estimate", "position"):
            raise PilotError(f"velocity must be estimate or position (got {config.velocity!r})")
        self._positions = PositionHistory(POSITION_HISTORY)
        if config.yaw not in ("auto", "policy", "hold"):
            raise PilotError(f"yaw must be auto, policy or hold (got {config.yaw!r})")
        self.lockstep = False
        self.latencies: list = []  # telemetry in -> setpoint handed to the OS, per step
        self.send_latencies: list = []  # the same until sendto returned
        self.success = False
        self._received_at = None
        self._last_setpoint = None  # the message of the latest action, and when it went out
        self._last_sent_s = 0.0
        self.setpoint_resends = 0

    @property
    def events(self) -> list:
        return self.link.events

    @property
    def mode(self):
        return self.link.mode

    def open(self) -> None:
        self.link.open()

    def close(self) -> None:
        self.link.close()

    def set_mode(self, mode, keep_alive=None) -> None:
        """The autopilot's mode switch, by its own sequence's rules."""
        self.sequence.set_mode(mode, keep_alive, lockstep=self.lockstep)

    # -- before the flight ------------------------------------------------------------------------
    def connect_and_check(self) -> None:
        """Heartbeat, vehicle type, AUTOPILOT_VERSION, control level, streams, fresh telemetry."""
        link = self.link
        link.target = (0, 0)
        end = time.monotonic() + self.config.heartbeat_wait_s
        hb = None
        while hb is None:
            if time.monotonic() >= end:
                raise PilotError(f"no autopilot heartbeat on {self.config.connect} within {self.config.heartbeat_wait_s:g} s")
            hb = next((msg for msg in link.pump(0.2) if is_autopilot_heartbeat(msg)), None)
        link.target = (hb.get_srcSystem(), hb.get_srcComponent())
        link.dispatch(hb)
        if hb.type != mavlink.MAV_TYPE_QUADROTOR:
            raise PilotError(f"system {link.target[0]} is MAV_TYPE {hb.type}, not a quadrotor")
        # who it is, from what it sends: AUTOPILOT_VERSION (REQUEST_MESSAGE, alternating with the
        # legacy REQUEST_AUTOPILOT_CAPABILITIES as MAVSDK does), re-sent until it comes
        version, asked = link.fetch_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                            alternates=(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,))  # fmt: skip
        self.autopilot_version = version
        ident = self.identity = identify(hb, version, asked)
        who = self.autopilot = ident.name
        if who not in SEQUENCES:
            raise PilotError(f"{ident.label} is not an autopilot the pilot knows (PX4, ArduCopter, arsquad sim)")
        self.sequence = SEQUENCES[who](link)
        link.dispatch(hb)  # its mode, in the sequence's terms
        refusal = ident.refusal(self.policy.control)
        if refusal:
            raise PilotError(refusal)
        if not ident.confirmed:
            link.event(f"AUTOPILOT_VERSION never came ({asked}): flying {who}'s sequence on the heartbeat's word "
                       f"(autopilot {hb.autopilot}); which {ident.family} autopilot this is stays unconfirmed", "WARN")  # fmt: skip
        interval_us = int(round(1e6 / self.policy.control_rate_hz))
        streams = [(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, interval_us),
                   (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, interval_us),
                   (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 200_000),
                   *self.sequence.extra_streams_us.items()]  # fmt: skip
        if who == "arsquad sim":  # its ACTUATOR_OUTPUT_STATUS carries the rotor speeds
            streams.append((mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, interval_us))
        for msg_id, us in streams:
            link.request_stream(msg_id, us)
        self.sequence.wait_ready(self.config.takeoff_timeout_s)  # ArduCopter: its position only then
        link.wait_for(lambda: link.fresh(1.0), 3.0, "fresh LOCAL_POSITION_NED and ATTITUDE_QUATERNION")
        self._check_policy_streams(interval_us)
        self.lockstep = self._lockstep()
        link.event(f"connected to {ident.label} (system {link.target[0]}), {'lockstep' if self.lockstep else 'real time'}")

    def _lockstep(self) -> bool:
        """Whether the autopilot steps time per setpoint: arsquad's SIM_LOCKSTEP. Only arsquad's
        vehicle has it (PX4's lockstep is with its simulator, not with API clients), so it is read
        where the autopilot is, or may be, arsquad's; arsquad's own must answer."""
        link, ident = self.link, self.identity
        if ident.name != "arsquad sim" and (ident.confirmed or ident.family != "PX4"):
            return False
        value = link.read_param("SIM_LOCKSTEP")
        if value is None and ident.name == "arsquad sim":
            raise PilotError(f"arsquad's vehicle did not answer for SIM_LOCKSTEP within {link.retry.total_s:g} s "
                             "(lockstep or real time is unknown)")  # fmt: skip
        return value == 1.0

    def _check_policy_streams(self, interval_us: int, window_s: float = 0.5, tries: int = 3) -> None:
        """Position and attitude arrive at the control rate (their shortest time_boot_ms gap over
        window_s at most 1.5 intervals), else their stream is asked for again, `tries` times: an
        ACK cannot say which SET_MESSAGE_INTERVAL it answers (requests module docstring)."""
        link = self.link
        kinds = {"LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                 "ATTITUDE_QUATERNION": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION}  # fmt: skip
        for _ in range(tries):
            times: dict[str, set] = {k: set() for k in kinds}
            end = time.monotonic() + window_s
            while time.monotonic() < end:
                for msg in link.pump(min(0.02, max(0.0, end - time.monotonic()))):
                    if msg.get_type() in times and msg.get_srcSystem() == link.target[0]:
                        times[msg.get_type()].add(msg.time_boot_ms)
            gaps = {k: min(np.diff(sorted(t)), default=math.inf) / 1000.0 for k, t in times.items()}
            slow = [k for k, gap in gaps.items() if gap > 1.5 * interval_us * 1e-6]
            if not slow:
                return
            for k in slow:
                link.request_stream(kinds[k], interval_us)
        raise PilotError(f"{', '.join(slow)} not arriving at {1e6 / interval_us:g} Hz after {tries} requests "
                         f"(shortest gaps {', '.join(f'{gaps[k] * 1e3:.0f} ms' for k in slow)})")  # fmt: skip

    @property
    def yaw_hold(self) -> bool:
        """Whether the autopilot holds the heading (yaw rate 0) instead of the policy's yaw action."""
        return self.config.yaw == "hold" or (self.config.yaw == "auto" and self.autopilot in ("PX4", "ArduCopter"))

    def state(self) -> np.ndarray:
        """The latest telemetry as a state row; under the policy, in the task's frame (turned
        about the vertical so that the policy's start heading is the task's)."""
        latest = self.link.latest
        actuators = latest.get("ACTUATOR_OUTPUT_STATUS") if self.autopilot == "arsquad sim" else None
        lpn = latest["LOCAL_POSITION_NED"]
        velocity_ned = None
        if self.config.velocity == "position":
            self._positions.add(lpn)
            if self.heading_offset_rad is not None:  # under the policy only: the takeoff's hold is judged as PX4 sees it
                velocity_ned = self._positions.velocity_ned()  # None until 3 samples: the estimate's
        s = state_from_telemetry(lpn, latest["ATTITUDE_QUATERNION"], actuators, self.params.max_rotor_speed_rad_s,
                                 velocity_ned_m_s=velocity_ned)  # fmt: skip
        if self.heading_offset_rad is None:
            return s
        if self.yaw_hold:
            self.heading_offset_rad = yaw_enu_rad(s) - math.radians(self.task.start_euler_deg[2])
        return heading_aligned(s, self.heading_offset_rad, self.task.target_position_enu_m)

    def arm_and_take_off(self) -> None:
        start_up_m = self.task.start_position_enu_m[2]
        self.sequence.arm_and_take_off(start_up_m, self.config.takeoff_timeout_s)
        self.link.event(f"holding at {start_up_m:g} m, the task's start")

    # -- the policy's flight ----------------------------------------------------------------------
    def send_action(self, action: np.ndarray) -> float:
        """Send the setpoint of an action; returns the perf_counter time it was handed to the OS."""
        t_ms = int(self.link.latest["LOCAL_POSITION_NED"].time_boot_ms)
        if self.yaw_hold and self.policy.control == "ctbr":
            action = np.array([action[0], action[1], action[2], 0.0])
        msg = setpoint_message(action, self.policy.control, self.params, t_ms, *self.link.target, self.thrust_scale)
        self._last_setpoint, self._last_sent_s = msg, time.monotonic()
        return self.link.write(msg)

    def fly_policy(self) -> tuple[str, Trace]:
        """Offboard control by the policy until the duration, Ctrl-C or a safety trip."""
        link = self.link
        limits = self.config.limits
        hover = self.policy.action_offset
        period = 1.0 / self.policy.control_rate_hz
        last_sent = [0.0]

        def stream_hover():  # the setpoint stream PX4 wants before and during the switch
            if time.monotonic() - last_sent[0] >= period:
                self.send_action(hover)
                last_sent[0] = time.monotonic()

        if self.policy.control == "ctbr":  # the same multiple of the weight on the autopilot's airframe
            hover_thrust, source = self._hover_thrust()
            self.thrust_scale = thrust_scale(hover_thrust, self.params.hover_collective_thrust)
            if self.thrust_scale != 1.0:
                link.event(f"thrust scaled by {self.thrust_scale:.4f}: the autopilot hovers at {hover_thrust:.4f} ({source}), "
                           f"the policy's {self.params.name} at {self.params.hover_collective_thrust:.4f}")
        # the task's compiled kernels loaded (or compiled: seconds on a cold numba cache) before the
        # policy has control, not in its first step while the autopilot flies a stale setpoint
        warm = self.state()
        core.step_reward(self.task, warm, core.initial_memory(self.task, warm), np.array([False]))
        act(self.policy, core.observation(self.task, warm))
        if self.sequence.stream_before_switch:
            end = time.monotonic() + self.config.pre_offboard_setpoints_s
            while time.monotonic() < end:
                stream_hover()
                link.pump(period / 2)
        # in lockstep, a setpoint in OFFBOARD advances time: none until the policy's first
        self.sequence.start_offboard(stream_hover, self.lockstep)
        if self.lockstep:
            self._request_current_telemetry()
        recorder = TraceRecorder()
        start_yaw_rad = math.radians(self.task.start_euler_deg[2])
        self.heading_offset_rad = yaw_enu_rad(self.state()) - start_yaw_rad
        if self.yaw_hold:
            link.event("yaw held by the autopilot (yaw-rate setpoint 0); the policy flies thrust, roll and pitch")
        if abs(self.heading_offset_rad) > math.radians(1.0):
            link.event(f"heading {math.degrees(self.heading_offset_rad):+.1f} deg from the task's start: "
                       "the policy flies in the task's frame turned with it")
        state = self.state()
        memory = core.initial_memory(self.task, state)
        recorder.add(link.latest_time_s(), state[0])
        if self.on_step is not None:
            self.on_step(link.latest_time_s(), state[0], None, None)
        self.latencies, self.send_latencies = [], []
        self.setpoint_resends = 0
        self._received_at = None  # the first action answers no fresh telemetry: no latency
        reason = "duration"
        try:
            for _ in range(self.task.max_steps):
                trip = safety_trip(state, limits)
                if trip:
                    reason = trip
                    break
                action = checked_action(act(self.policy, core.observation(self.task, state))[0])
                handed_s = self.send_action(action)
                if self._received_at is not None:
                    self.latencies.append(handed_s - self._received_at)
                    self.send_latencies.append(time.perf_counter() - self._received_at)
                t_prev = (link.latest["LOCAL_POSITION_NED"].time_boot_ms, link.latest["ATTITUDE_QUATERNION"].time_boot_ms)
                try:
                    self._wait_new_telemetry(*t_prev)
                except PilotError as exc:
                    reason = str(exc)
                    break
                left = self.sequence.left_offboard()
                if left:
                    reason = left
                    break
                state = self.state()
                reward, memory = core.step_reward(self.task, state, memory, np.array([False]))
                recorder.add(link.latest_time_s(), state[0], action, reward[0])
                if self.on_step is not None:
                    self.on_step(link.latest_time_s(), state[0], action, reward[0])
        except KeyboardInterrupt:
            reason = "interrupted"
        trace = recorder.trace()
        self.success = reason == "duration" and bool(core.success(self.task, state, memory, np.array([False]))[0])
        return reason, trace

    def _hover_thrust(self) -> tuple[float | None, str]:
        """The autopilot's normalised hover thrust and where it came from. On PX4, the mean
        thrust setpoint (ATTITUDE_TARGET) of its steady hold over HOVER_SAMPLE_S: MPC_THR_HOVER
        is the airframe's nominal figure (SIH: 0.5 where it holds at 0.49), which PX4's hover
        thrust estimator corrects in flight. Elsewhere the sequence's parameter (ArduCopter's
        MOT_THST_HOVER is learned in flight; arsquad's MPC_THR_HOVER is its vehicle's)."""
        link = self.link
        name = self.sequence.hover_thrust_param
        if self.autopilot != "PX4":
            value = link.read_param(name)
            if value is None:
                link.event(f"no answer for {name}: thrust not scaled", "WARN")
            return value, name
        interval_us = int(round(1e6 / self.policy.control_rate_hz))
        link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, interval_us)
        samples: dict[int, float] = {}

        def sampled():
            m = link.latest.get("ATTITUDE_TARGET")
            if m is not None:
                samples[m.time_boot_ms] = m.thrust
            return len(samples) > 1 and (max(samples) - min(samples)) / 1000.0 >= HOVER_SAMPLE_S

        try:
            link.wait_for(sampled, 3.0 * HOVER_SAMPLE_S + 1.0, "PX4's thrust setpoints in the hold")
        except PilotError:
            return link.read_param(name), name
        finally:
            link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, 0)  # its default
        return float(np.mean(list(samples.values()))), f"mean thrust setpoint of the hold over {HOVER_SAMPLE_S:g} s"

    def _request_current_telemetry(self) -> None:
        """REQUEST_MESSAGE the telemetry of now, re-sent on the retry schedule for what has not
        come: in lockstep, time stands still until the first setpoint, and the policy's first
        action must answer the state it starts from."""
        link = self.link
        kinds = {"LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                 "ATTITUDE_QUATERNION": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION}  # fmt: skip
        if self.autopilot == "arsquad sim":
            kinds["ACTUATOR_OUTPUT_STATUS"] = mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
        before = {k: link.arrivals.get(k, 0) for k in kinds}
        missing = lambda: [k for k, n in before.items() if link.arrivals.get(k, 0) <= n]  # noqa: E731
        req = Request(link.retry, time.monotonic())
        while missing():
            now = time.monotonic()
            if req.expired(now):
                raise PilotError(f"no {', '.join(missing())} after {link.retry.describe(req.tries)} "
                                 "of REQUEST_MESSAGE at the OFFBOARD start")  # fmt: skip
            if req.due(now):
                req.sent()
                for k in missing():
                    link.request_message(kinds[k])
            link.pump(min(0.02, max(0.0, req.next_event_s() - time.monotonic())))

    def _wait_new_telemetry(self, lpn_prev_ms: int, aq_prev_ms: int) -> None:
        """Until both position and attitude are newer than those of the last step (one control
        period on: the loop runs on the autopilot's clock, whatever its speed). Either may come
        first (ArduCopter sends its attitude a little before its position)."""
        link = self.link
        limits = self.config.limits
        end = time.monotonic() + limits.telemetry_timeout_s
        while True:
            lpn, aq = link.latest.get("LOCAL_POSITION_NED"), link.latest.get("ATTITUDE_QUATERNION")
            if lpn.time_boot_ms > lpn_prev_ms and aq.time_boot_ms > aq_prev_ms:
                self._received_at = time.perf_counter()
                return
            now = time.monotonic()
            if self.lockstep and self._last_setpoint is not None and now - self._last_sent_s >= self.config.lockstep_resend_s:
                # the same message, the same time stamp: the vehicle steps on it once, and
                # answers a repeat with the step's telemetry again (bridge/autopilot/offboard.py)
                link.write(self._last_setpoint)
                self._last_sent_s = now
                self.setpoint_resends += 1
            if now - link.last_heartbeat_s > limits.heartbeat_timeout_s:
                raise PilotError(f"heartbeat lost: none for {now - link.last_heartbeat_s:.1f} s")
            if now >= end:
                raise PilotError(f"stale telemetry: nothing new for {limits.telemetry_timeout_s:g} s")
            link.pump(max(0.0, min(0.02, end - now)))

    # -- after it -----------------------------------------------------------------------------------
    def hand_back(self, reason: str) -> tuple[bool, bool]:
        """Hold or land after the policy, then land and disarm; returns (landed, disarmed)."""
        tripped = reason not in ("duration", "interrupted")
        if tripped:
            self.link.event(f"safety: {reason}", "WARN")
        c = self.config
        if tripped:
            self.link.retry = c.safety_retry
        try:
            return self.sequence.hand_back(tripped, c.limits.on_trip, c.land_after, c.land_timeout_s)
        except PilotError as exc:  # e.g. no ACK through a dead link: say so, report what is known
            self.link.event(f"hand-back: {exc}", "ERROR")
            return False, not self.link.armed
        finally:
            self.link.retry = c.retry

    def fly(self) -> FlightResult:
        """The whole flight; opens and closes the connection."""
        self.open()
        try:
            self.connect_and_check()  # an error here: nothing armed, nothing to hand back
            try:
                self.arm_and_take_off()
                reason, trace = self.fly_policy()
            except PilotError as exc:
                if not self.link.armed:
                    raise
                reason, trace = str(exc), TraceRecorder().trace()  # armed, in the air maybe: hand back
            landed, disarmed = self.hand_back(reason)
            return FlightResult(reason, trace, self.success, self.events, landed, disarmed, self.lockstep,
                                self.autopilot, list(self.latencies), self.thrust_scale,
                                math.degrees(self.heading_offset_rad or 0.0), self.identity.confirmed,
                                self.setpoint_resends)  # fmt: skip
        finally:
            try:
                if self.link.conn is not None:
                    self.sequence.restore()  # what the sequence changed for the flight (ArduCopter's GUID_OPTIONS)
            finally:
                self.close()
