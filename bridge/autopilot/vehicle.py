"""The simulated PX4-like flight controller: a small class that composes its units.

A `Vehicle` wraps the one dynamics function (arsquad.sim.dynamics.step) and owns what every unit
shares: simulated time, the physics state, the parameters, home, the battery and the outbox. The
units are named and split as PX4 splits its own flight controller, and call each other plainly:

    commander       arming, pre-arm checks, mode switches, failsafes, flight termination
    land_detector   landed / in air, the landed state of EXTENDED_SYS_STATE
    navigator       what the position and AUTO modes fly (hold, takeoff, land, RTL, mission)
    offboard        the offboard setpoint stream and its rules
    control         the command each mode gives the dynamics (position control, attitude, rates)
    commands        COMMAND_LONG / COMMAND_INT / SET_MODE: checks, one COMMAND_ACK each
    param_server    the parameter protocol
    mission_server  the mission protocol's handshakes (the plan it holds feeds the navigator)
    telemetry       the stream schedule and the messages of the vehicle's own state

It opens no sockets: `handle(msg, peer)` takes a decoded MAVLink message and the opaque address
it came from, and everything it wants to say goes into `outbox` as (message, peer) pairs, peer
None meaning every link. `server` moves bytes; the units decide.

Time (DESIGN.md "Time"): physics advances in steps of the vehicle's physics dt; the controller
(the mode logic, the built-in position controller, the offboard setpoint) acts every control
period of SIM_CTRL_DT. In real time the server calls `tick()` once per physics step, paced by the
wall clock and SIM_SPEED_FACTOR. In lockstep (SIM_LOCKSTEP=1) and OFFBOARD, every valid setpoint
received advances exactly one control period: one call of dynamics.step with that command and
n_steps = the period's physics steps, then the telemetry due at the new time goes out.
Heartbeats and streams are scheduled in simulated time.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import C, P, S
from arsquad.sim.vehicle import VehicleParams
from bridge import geo, messages
from bridge.autopilot import position_control as pc
from bridge.autopilot.battery import BatterySpec, BatteryState, electrical_power_w, step_battery
from bridge.autopilot.commander import Commander
from bridge.autopilot.commands import CommandReceiver
from bridge.autopilot.control import FlightControl
from bridge.autopilot.land_detector import LandDetector
from bridge.autopilot.mission_server import MissionProtocol
from bridge.autopilot.navigator import Navigator
from bridge.autopilot.offboard import Offboard
from bridge.autopilot.param_server import ParamServer
from bridge.autopilot.params import ParamStore, default_specs, physics_steps
from bridge.autopilot.telemetry import Telemetry
from bridge.modes import Mode

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1

Peer = Any  # where a message came from / a reply goes (opaque; the server's)


@dataclass(frozen=True)
class VehicleConfig:
    """What fixes a vehicle at start; everything that can change later is a parameter."""

    vehicle: VehicleParams
    sysid: int = 1
    origin: geo.Origin = geo.Origin(47.397742, 8.545594, 488.0)  # PX4 SITL's default home
    speed_factor: float = 1.0
    lockstep: bool = False
    control_period_s: float = 0.02
    initial_state: np.ndarray | None = None  # (S.SIZE,) ENU/FLU; None: on the ground at the origin
    hold_until_armed: bool = False  # keep initial_state frozen (physics paused) until arming
    start_mode: Mode = Mode.AUTO_LOITER
    unix_start_us: int = 0  # SYSTEM_TIME.time_unix_usec at simulated time 0
    # the world it flies in (`arsquad sim --wind-m-s --wind-dir-deg --mass-scale`): a constant
    # wind, ENU m/s (the air's velocity), and the true mass as a multiple of the vehicle file's
    # (its controllers, PX4's and a policy's, still assume the file's); see world_row
    wind_enu_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mass_scale: float = 1.0

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid must be in 1..255, got {self.sysid}")
        physics_steps(self.control_period_s, self.vehicle)  # raises if not a multiple
        wind = np.asarray(self.wind_enu_m_s, dtype=float)
        if wind.shape != (3,) or not np.all(np.isfinite(wind)) or np.linalg.norm(wind) > MAX_WIND_M_S:
            raise ValueError(f"the wind must be 3 finite ENU components of at most {MAX_WIND_M_S:g} m/s, got {self.wind_enu_m_s}")
        if not (np.isfinite(self.mass_scale) and MASS_SCALE_RANGE[0] <= self.mass_scale <= MASS_SCALE_RANGE[1]):
            raise ValueError(f"--mass-scale must lie in [{MASS_SCALE_RANGE[0]:g}, {MASS_SCALE_RANGE[1]:g}], got {self.mass_scale}")
        weight_n = self.mass_scale * self.vehicle.mass_kg * self.vehicle.gravity_m_s2
        if weight_n >= 4 * self.vehicle.max_rotor_thrust_n:
            raise ValueError(f"--mass-scale {self.mass_scale:g}: {weight_n:.1f} N of weight is more than the rotors' "
                             f"{4 * self.vehicle.max_rotor_thrust_n:.1f} N of thrust")  # fmt: skip

    @property
    def nominal_world(self) -> bool:
        return self.mass_scale == 1.0 and not any(self.wind_enu_m_s)

    def describe_world(self) -> str:
        """'wind 3 m/s from 90 deg, mass x1.2' (the compass direction the wind blows from)."""
        parts = []
        if any(self.wind_enu_m_s):
            east, north, up = self.wind_enu_m_s
            from_deg = float(np.degrees(np.arctan2(-east, -north)) % 360)
            parts.append(f"wind {float(np.linalg.norm(self.wind_enu_m_s)):.3g} m/s from {from_deg:.4g} deg"
                         + (f" ({up:+g} m/s up)" if up else ""))  # fmt: skip
        if self.mass_scale != 1.0:
            parts.append(f"mass x{self.mass_scale:g}")
        return ", ".join(parts) or "still air, nominal mass"


MAX_WIND_M_S = 30.0
MASS_SCALE_RANGE = (0.5, 2.0)


def wind_from(speed_m_s: float, from_deg: float) -> tuple[float, float, float]:
    """The ENU air velocity of a horizontal wind of speed_m_s blowing from compass direction
    from_deg (meteorological: 0 from the north, blowing south; 90 from the east)."""
    if not (np.isfinite(speed_m_s) and 0 <= speed_m_s <= MAX_WIND_M_S):
        raise ValueError(f"wind speed must lie in [0, {MAX_WIND_M_S:g}] m/s, got {speed_m_s}")
    if not np.isfinite(from_deg):
        raise ValueError(f"wind direction must be finite, got {from_deg}")
    a = np.radians(from_deg)
    return (float(-speed_m_s * np.sin(a)), float(-speed_m_s * np.cos(a)), 0.0)


def world_row(params: VehicleParams, mass_scale: float = 1.0, wind_enu_m_s=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The dynamics' parameter row of a vehicle in this world, as training builds an episode's
    (tasks.core.world_from_noise: the mass scaled, P.WIND the air's velocity; tasks.kernels.wind_row):
    one dynamics, the same numbers."""
    row = params.kernel_array.copy()
    row[P.MASS] *= mass_scale
    row[P.WIND] = wind_enu_m_s
    return row


class Vehicle:
    """One simulated vehicle (see the module docstring)."""

    def __init__(self, config: VehicleConfig, params: ParamStore | None = None) -> None:
        self.config = config
        self.sysid = config.sysid
        self.origin = config.origin
        self.params = params or ParamStore(
            default_specs(config.vehicle, config.speed_factor, config.lockstep, config.control_period_s)
        )
        self.log = logging.getLogger(f"bridge.vehicle.{self.sysid}")
        self.outbox: list[tuple[Any, Peer]] = []
        self.bad_input: collections.Counter[str] = collections.Counter()
        self.ignored: collections.Counter[str] = collections.Counter()
        # datagrams the link emulation (bridge.link_emulation, `--link-*`) dropped and delayed, each way
        self.link_emulation: collections.Counter[str] = collections.Counter()
        self.link_settings = None  # its LinkSettings, when the server emulates a bad link
        self.load_permille = 0
        # simulated time and physics
        self.step_count = 0
        state = dynamics.make_state(1)[0] if config.initial_state is None else np.array(config.initial_state, dtype=float)
        if state.shape != (S.SIZE,):
            raise ValueError(f"initial_state must have shape ({S.SIZE},), got {state.shape}")
        self.state = state
        self.accel_enu_m_s2 = np.zeros(3)
        self.held = bool(config.hold_until_armed)
        self.level = "motors"
        self.command = np.zeros(C.SIZE)
        self.battery = BatteryState()
        self.home_ned_m = np.zeros(3)
        self._truth: messages.Truth | None = None
        self.step_telemetry: list = []  # lockstep: what the latest step sent
        # derived from parameters (refreshed when params.version changes)
        self._derived_version = -1
        self.vehicle_params = config.vehicle
        self.refresh_derived()
        # the units (module docstring); the navigator enters the start mode last
        self.land_detector = LandDetector(self)
        self.commander = Commander(self, config.start_mode)
        self.offboard = Offboard(self)
        self.control = FlightControl(self)
        self.mission_server = MissionProtocol()
        self.navigator = Navigator(self)
        self.param_server = ParamServer(self)
        self.commands = CommandReceiver(self)
        self.telemetry = Telemetry(self)
        self._message_handlers = self._handlers()
        self.navigator.enter(self.commander.mode)

    # ---- what the units report (read-only views) ----------------------------------------------
    @property
    def mode(self) -> Mode:
        return self.commander.mode

    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def terminated(self) -> bool:
        return self.commander.terminated

    @property
    def landed(self) -> bool:
        return self.land_detector.landed

    @property
    def crashed(self) -> bool:
        return bool(self.state[S.CRASHED] > 0.5)

    def landed_state(self) -> int:
        return self.land_detector.landed_state()

    def here_ned_m(self) -> np.ndarray:
        return frames.enu_to_ned(self.state[S.POS])

    def yaw_enu(self) -> float:
        return float(frames.euler_from_quat(self.state[S.QUAT])[2])

    # ---- time ---------------------------------------------------------------------------------
    @property
    def physics_dt_s(self) -> float:
        return self.vehicle_params.physics_dt_s

    @property
    def t_s(self) -> float:
        """Simulated time since boot (s)."""
        return self.step_count * self.physics_dt_s

    @property
    def t_us(self) -> int:
        return int(round(self.step_count * self.physics_dt_s * 1e6))

    @property
    def control_period_s(self) -> float:
        return self.steps_per_control * self.physics_dt_s

    @property
    def lockstep_active(self) -> bool:
        """Time advances per setpoint (SIM_LOCKSTEP and OFFBOARD), not with the wall clock."""
        return bool(self.params["SIM_LOCKSTEP"]) and self.mode is Mode.OFFBOARD

    @property
    def speed_factor(self) -> float:
        return float(self.params["SIM_SPEED_FACTOR"])

    def tick(self) -> None:
        """Real time: one physics step; the controller acts at each control-period boundary."""
        if self.step_count % self.steps_per_control == 0:
            self._control_step()
        self._physics(1)
        self.telemetry.send_due()

    def step_control_period(self) -> None:
        """One whole control period as one call of the dynamics (lockstep), then telemetry (kept,
        to answer a repeated setpoint with it: offboard.py)."""
        self._control_step()
        self._physics(self.steps_per_control)
        first = len(self.outbox)
        self.telemetry.send_due()
        self.step_telemetry = [msg for msg, _ in self.outbox[first:]]

    def repeat_step_telemetry(self) -> None:
        """Lockstep: the telemetry of the latest step again (its setpoint came again: the client
        did not get it), to every link as the first time."""
        for msg in self.step_telemetry:
            self.send(msg)

    def _physics(self, n_steps: int) -> None:
        dt = n_steps * self.physics_dt_s
        if not self.held:
            v_before = self.state[S.VEL].copy()
            new = dynamics.step(self.state[None], self.command[None], self.vehicle_params, self.level, n_steps=n_steps,
                                param_rows=self.world_rows)  # fmt: skip
            self.state = new[0]
            self.accel_enu_m_s2 = (self.state[S.VEL] - v_before) / dt
        self.battery = step_battery(self.battery_spec, self.battery, electrical_power_w(self.vehicle_params, self.state), dt)
        self.step_count += n_steps
        self._truth = None

    def _control_step(self) -> None:
        """Once per control period, in PX4's order: failsafes, land detector, auto-disarm, the
        command of the mode, the mission's progress."""
        self.refresh_derived()
        self.commander.check_offboard_signal()
        self.land_detector.update()
        self.commander.report_crash()
        self.commander.auto_disarm()
        self.level, self.command = self.control.command()
        self.navigator.mission.report_progress()

    # ---- derived values -----------------------------------------------------------------------
    def refresh_derived(self) -> None:
        p = self.params
        if self._derived_version == p.version:
            return
        v = self.config.vehicle
        rc = dataclasses.replace(
            v.rate_controller,
            p_per_s=(p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]),
            i_per_s2=(p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"]),
            d=(p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"]),
        )
        # keep the very instance (and its kernel array) while the gains are the vehicle file's
        self.vehicle_params = v if rc == v.rate_controller else dataclasses.replace(v, rate_controller=rc)
        self.gains = pc.Gains.from_params(p, v.gravity_m_s2)
        self.battery_spec = BatterySpec(
            int(p["BAT1_N_CELLS"]), p["BAT1_CAPACITY"], p["BAT1_V_CHARGED"], p["BAT1_V_EMPTY"], p["BAT1_R_INTERNAL"]
        )
        self.steps_per_control = physics_steps(p["SIM_CTRL_DT"], v)
        # the world's parameter row (None in the nominal world: the vehicle's own, as before)
        c = self.config
        self.world_rows = None if c.nominal_world else world_row(self.vehicle_params, c.mass_scale, c.wind_enu_m_s)[None]
        self._derived_version = p.version

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter (ValueError with the reason if it is unknown or not allowed)."""
        self.param_server.set(name, value)

    # ---- input --------------------------------------------------------------------------------
    def reject(self, kind: str, detail: str) -> None:
        """Count a dropped or refused input; log the first of each kind (the rest are counted)."""
        self.bad_input[kind] += 1
        if self.bad_input[kind] == 1:
            self.log.warning("sysid %d: dropped %s: %s (further ones are counted, not logged)", self.sysid, kind, detail)

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, self.sysid):
            self.reject("other_sysid", f"{msg.get_type()} for system {ts}")
            return False
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, COMPONENT_ID):
            self.reject("other_component", f"{msg.get_type()} for component {tc}")
            return False
        return True

    def handle(self, msg, peer: Peer, wall_s: float = 0.0) -> None:
        """React to one decoded message from `peer` (replies go to the outbox)."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.reject(_bad_data_kind(msg), str(getattr(msg, "reason", "bad data")))
            return
        if mtype.startswith("UNKNOWN"):
            self.reject("unknown_msgid", mtype.replace("UNKNOWN_", "message id "))
            return
        if not self._for_us(msg):
            return
        handler = self._message_handlers.get(mtype)
        if handler is None:
            self.ignored[mtype] += 1
            return
        try:
            handler(msg, peer, wall_s)
        except (ValueError, OverflowError, TypeError) as exc:  # a malformed field we did not foresee
            self.reject("malformed", f"{mtype}: {exc}")

    def _handlers(self) -> dict[str, Callable]:
        """Message type -> the unit that serves it (PX4's mavlink_receiver routing)."""
        ms, mission = self.mission_server, self.navigator.mission
        return {
            "HEARTBEAT": lambda m, p, w: None,
            "COMMAND_LONG": self.commands.on_command_long,
            "COMMAND_INT": self.commands.on_command_int,
            "SET_MODE": self.commands.on_set_mode,
            "PARAM_REQUEST_LIST": self.param_server.on_request_list,
            "PARAM_REQUEST_READ": self.param_server.on_request_read,
            "PARAM_SET": self.param_server.on_set,
            "MISSION_COUNT": lambda m, p, w: mission.serve(ms.on_count(m, p, w)),
            "MISSION_ITEM_INT": lambda m, p, w: mission.serve(ms.on_item(m, p, w)),
            "MISSION_ITEM": lambda m, p, w: mission.serve(ms.on_item(m, p, w)),
            "MISSION_REQUEST_LIST": lambda m, p, w: mission.serve(ms.on_request_list(m, p)),
            "MISSION_REQUEST_INT": lambda m, p, w: mission.serve(ms.on_request(m, p)),
            "MISSION_REQUEST": lambda m, p, w: mission.serve(ms.on_request(m, p)),
            "MISSION_CLEAR_ALL": lambda m, p, w: mission.serve(ms.on_clear_all(m, p)),
            "MISSION_ACK": lambda m, p, w: None,  # end of a download
            "MISSION_SET_CURRENT": mission.on_set_current,
            "SET_POSITION_TARGET_LOCAL_NED": self.offboard.on_setpoint,
            "SET_POSITION_TARGET_GLOBAL_INT": self.offboard.on_setpoint,
            "SET_ATTITUDE_TARGET": self.offboard.on_setpoint,
            "SET_ACTUATOR_CONTROL_TARGET": self.offboard.on_setpoint,
            "TIMESYNC": self.telemetry.on_timesync,
            "PING": self.telemetry.on_ping,
        }

    def poll(self, wall_s: float) -> None:
        """Wall-clock duties between messages: mission upload retries."""
        self.navigator.mission.serve(self.mission_server.poll(wall_s))

    # ---- output -------------------------------------------------------------------------------
    def send(self, msg, peer: Peer = None) -> None:
        self.outbox.append((msg, peer))

    def statustext(self, severity: int, text: str) -> None:
        self.log.info("sysid %d: %s", self.sysid, text)
        self.send(messages.statustext(severity, text))

    def truth(self) -> messages.Truth:
        if self._truth is None:
            v = self.vehicle_params
            self._truth = messages.truth_ned_frd(self.t_us, self.state, self.accel_enu_m_s2, v.gravity_m_s2, v.max_rotor_speed_rad_s)
        return self._truth

    def summary(self) -> str:
        """One line on what was dropped, for the log at exit."""
        if not self.bad_input:
            line = f"sysid {self.sysid}: no bad input"
        else:
            counts = ", ".join(f"{k} {v}" for k, v in sorted(self.bad_input.items()))
            line = f"sysid {self.sysid}: bad input dropped: {counts}"
        if not self.config.nominal_world:
            line += f"; world: {self.config.describe_world()}"
        if self.commander.crash_reported:
            line += "; crashed"
        if self.offboard.repeats:
            line += f"; lockstep: {self.offboard.repeats} repeated setpoints not stepped again"
        if self.link_settings is not None:
            e = self.link_emulation
            line += (f"; {self.link_settings.describe()}: sent {e['sent_dropped']} dropped, {e['sent_delayed']} delayed; "
                     f"received {e['received_dropped']} dropped, {e['received_delayed']} delayed")  # fmt: skip
        return line


def _bad_data_kind(msg) -> str:
    """The bad-input counter for pymavlink's MAVLink_bad_data reasons."""
    reason = str(getattr(msg, "reason", "")).lower()
    if "crc" in reason:
        return "bad_crc"
    if "prefix" in reason:
        return "bad_prefix"
    if "length" in reason:
        return "bad_length"
    if "incompat" in reason or "signature" in reason:
        return "bad_header"
    if reason == "mavlink1":
        return "mavlink1"
    if reason == "truncated":
        return "truncated"
    return "bad_payload"
