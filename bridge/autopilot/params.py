"""The vehicle's parameters: PX4 names, PX4's wire encoding, and a small typed store.

Only parameters the vehicle really uses are listed; changing one changes the behaviour (the
position controller, the failsafes and the rate controller read them every control step).
Units follow PX4 except the MC_*RATE_P/I/D gains, which are those of this simulator's rate
controller (angular acceleration per rate error, see arsquad.sim.vehicle.RateController), not
PX4's normalised torque gains.

PX4 sends INT32 values "bytewise": the four bytes of the int32 go out as the bytes of the float
PARAM_VALUE.param_value (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); REAL32 values go out
as themselves.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from dataclasses import dataclass
from typing import Iterable, Literal

from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim.vehicle import VehicleParams

ParamType = Literal["INT32", "REAL32"]
MAV_TYPE_OF = {"INT32": mavlink.MAV_PARAM_TYPE_INT32, "REAL32": mavlink.MAV_PARAM_TYPE_REAL32}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (at most 16 characters), type, default, allowed range, meaning."""

    name: str
    type: ParamType
    default: float
    min: float
    max: float
    description: str

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"parameter name {self.name!r} must have 1..16 characters")
        if not self.min <= self.default <= self.max:
            raise ValueError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")


# ---- the wire encoding ------------------------------------------------------------------------
def encode_value(value: float, ptype: ParamType) -> float:
    """PARAM_VALUE.param_value of a value: INT32 bytewise (PX4), REAL32 as float32."""
    if ptype == "INT32":
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return struct.unpack("<f", struct.pack("<f", float(value)))[0]


def decode_value(wire: float, ptype: ParamType) -> float | int:
    """The value a PARAM_SET/PARAM_VALUE param_value carries for a parameter of type ptype."""
    if ptype == "INT32":
        return struct.unpack("<i", struct.pack("<f", wire))[0]
    return float(wire)


# ---- what the vehicle uses --------------------------------------------------------------------
def _f(name, default, lo, hi, description) -> ParamSpec:
    return ParamSpec(name, "REAL32", float(default), float(lo), float(hi), description)


def _i(name, default, lo, hi, description) -> ParamSpec:
    return ParamSpec(name, "INT32", int(default), int(lo), int(hi), description)


def battery_defaults(vehicle: VehicleParams) -> tuple[int, float]:
    """(cells, capacity mAh) of a plausible battery for the airframe's mass: 1S 250 mAh for a
    Crazyflie-sized vehicle, 3S 2200 mAh below 1.5 kg, 4S 5000 mAh above (the x500's pack)."""
    if vehicle.mass_kg < 0.1:
        return 1, 250.0
    if vehicle.mass_kg < 1.5:
        return 3, 2200.0
    return 4, 5000.0


def default_specs(
    vehicle: VehicleParams,
    speed_factor: float = 1.0,
    lockstep: bool = False,
    control_period_s: float = 0.02,
) -> tuple[ParamSpec, ...]:
    """Every parameter, with defaults from PX4 (v1.14), the vehicle file and the command line."""
    rc = vehicle.rate_controller
    cells, capacity = battery_defaults(vehicle)
    rate_gains = []
    for axis, name in enumerate(("ROLL", "PITCH", "YAW")):
        rate_gains += [
            _f(f"MC_{name}RATE_P", rc.p_per_s[axis], 0, 1000, f"{name.lower()} rate P, rad/s^2 per rad/s"),
            _f(f"MC_{name}RATE_I", rc.i_per_s2[axis], 0, 1000, f"{name.lower()} rate I, rad/s^2 per rad"),
            _f(f"MC_{name}RATE_D", rc.d[axis], 0, 10, f"{name.lower()} rate D, rad/s^2 per rad/s^2"),
        ]
    specs = [
        # commander: offboard loss, failsafe action, auto-disarm
        _f("COM_OF_LOSS_T", 1.0, 0, 60, "offboard setpoints lost after this long (s)"),
        _i("COM_OBL_RC_ACT", 0, 0, 7, "offboard loss action: 0 position, 1 altitude, 2 stabilized, "
           "3 return, 4 land, 5 hold, 6 terminate, 7 disarm"),
        _f("COM_DISARM_LAND", 2.0, -1, 20, "auto-disarm this long after landing (s); <= 0 disables"),
        _f("COM_DISARM_PRFLT", 10.0, -1, 20, "auto-disarm if no takeoff this long after arming (s)"),
        # navigator: takeoff, missions, return
        _f("MIS_TAKEOFF_ALT", 2.5, 0, 80, "takeoff altitude above home (m)"),
        _f("NAV_ACC_RAD", 2.0, 0.05, 200, "mission waypoint acceptance radius when an item gives 0 (m)"),
        _f("NAV_MC_ALT_RAD", 0.8, 0.05, 200, "mission altitude acceptance radius (m)"),
        _f("RTL_RETURN_ALT", 30.0, 0, 150, "return altitude above home (m)"),
        _f("RTL_DESCEND_ALT", 10.0, 0, 100, "return: descend to this altitude above home before landing (m)"),
        # multicopter position control
        _f("MPC_XY_VEL_MAX", 12.0, 0.5, 20, "maximum horizontal velocity (m/s)"),
        _f("MPC_XY_CRUISE", 5.0, 0.5, 20, "horizontal speed in missions and return (m/s)"),
        _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8, "maximum ascent velocity (m/s)"),
        _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4, "maximum descent velocity (m/s)"),
        _f("MPC_TKO_SPEED", 1.5, 0.5, 5, "takeoff climb rate (m/s)"),
        _f("MPC_LAND_SPEED", 0.7, 0.3, 4, "landing descent rate below MPC_LAND_ALT2 (m/s)"),
        _f("MPC_LAND_ALT1", 10.0, 0, 122, "landing: slow down below this altitude (m)"),
        _f("MPC_LAND_ALT2", 5.0, 0, 122, "landing: land speed below this altitude (m)"),
        _f("MPC_ACC_HOR", 3.0, 2, 15, "horizontal acceleration limit of the velocity setpoint (m/s^2)"),
        _f("MPC_ACC_UP_MAX", 4.0, 2, 15, "upward acceleration limit (m/s^2)"),
        _f("MPC_ACC_DOWN_MAX", 3.0, 2, 15, "downward acceleration limit (m/s^2)"),
        _f("MPC_XY_P", 0.95, 0, 2, "horizontal position gain (1/s)"),
        _f("MPC_Z_P", 1.0, 0, 2, "vertical position gain (1/s)"),
        _f("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5, "horizontal velocity P (m/s^2 per m/s)"),
        _f("MPC_XY_VEL_I_ACC", 0.4, 0, 60, "horizontal velocity I (m/s^2 per m)"),
        _f("MPC_XY_VEL_D_ACC", 0.2, 0, 2, "horizontal velocity D (m/s^2 per m/s^2)"),
        _f("MPC_Z_VEL_P_ACC", 4.0, 2, 15, "vertical velocity P (m/s^2 per m/s)"),
        _f("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3, "vertical velocity I (m/s^2 per m)"),
        _f("MPC_Z_VEL_D_ACC", 0.0, 0, 2, "vertical velocity D (m/s^2 per m/s^2)"),
        _f("MPC_TILTMAX_AIR", 45.0, 20, 89, "maximum tilt in position-controlled flight (deg)"),
        _f("MPC_THR_HOVER", round(vehicle.hover_collective_thrust, 4), 0.05, 0.95,
           "collective thrust at hover, fraction of the four rotors' maximum"),
        _f("MPC_THR_MIN", 0.12, 0.05, 0.5, "minimum collective thrust in position control"),
        _f("MPC_THR_MAX", 1.0, 0.1, 1, "maximum collective thrust in position control"),
        # multicopter attitude control
        _f("MC_ROLL_P", 6.5, 0, 12, "roll angle gain (rad/s per rad)"),
        _f("MC_PITCH_P", 6.5, 0, 12, "pitch angle gain (rad/s per rad)"),
        _f("MC_YAW_P", 2.8, 0, 5, "yaw angle gain (rad/s per rad)"),
        _f("MC_ROLLRATE_MAX", 220.0, 0, 1800, "maximum roll rate (deg/s)"),
        _f("MC_PITCHRATE_MAX", 220.0, 0, 1800, "maximum pitch rate (deg/s)"),
        _f("MC_YAWRATE_MAX", 200.0, 0, 1800, "maximum yaw rate (deg/s)"),
        _f("MPC_YAWRAUTO_MAX", 45.0, 5, 360, "maximum yaw rate in position-controlled flight (deg/s)"),
        *rate_gains,
        # battery model
        _i("BAT1_N_CELLS", cells, 1, 14, "cells in series"),
        _f("BAT1_CAPACITY", capacity, 10, 100000, "capacity (mAh)"),
        _f("BAT1_V_CHARGED", 4.05, 3.0, 4.4, "cell voltage when full (V)"),
        _f("BAT1_V_EMPTY", 3.5, 2.5, 4.0, "cell voltage when empty (V)"),
        _f("BAT1_R_INTERNAL", 0.005 * cells, 0, 0.5, "pack internal resistance (ohm)"),
        # the simulator
        _f("SIM_SPEED_FACTOR", speed_factor, 0.01, 1000, "simulated seconds per wall-clock second"),
        _i("SIM_LOCKSTEP", int(bool(lockstep)), 0, 1,
           "1: in OFFBOARD, simulated time advances one control period per setpoint received"),
        _f("SIM_CTRL_DT", control_period_s, 0.001, 1.0,
           "control period (s): a multiple of the physics step; one lockstep step"),
    ]
    return tuple(sorted(specs, key=lambda s: s.name))  # PX4 lists its parameters by name


def _stored(spec: ParamSpec, value: float) -> float | int:
    """The value as the vehicle holds it: an int, or the float itself. Defaults keep their full
    precision (the vehicle file's rate gains must reach the dynamics bit for bit, or a MAVLink
    flight would not reproduce the pure-sim rollout); values set over MAVLink are float32 anyway."""
    if spec.type == "INT32":
        return int(value)
    return float(value)


class ParamStore:
    """Current values of the parameters, in PX4's index order (sorted by name).

    `version` increases with every change, so users can cache what they derive from values.
    """

    def __init__(self, specs: Iterable[ParamSpec]) -> None:
        self.specs: tuple[ParamSpec, ...] = tuple(specs)
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        if len(self._index) != len(self.specs):
            raise ValueError("duplicate parameter names")
        self._values: dict[str, float | int] = {s.name: _stored(s, s.default) for s in self.specs}
        self.version = 0

    def __len__(self) -> int:
        return len(self.specs)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> float | int:
        return self._values[name]

    def index(self, name: str) -> int:
        return self._index[name]

    def spec(self, name: str) -> ParamSpec:
        return self.specs[self._index[name]]

    def check(self, name: str, value: float) -> str | None:
        """Why `value` cannot be set (a one-line reason), or None when it can."""
        if name not in self._index:
            return f"unknown parameter {name!r}"
        spec = self.spec(name)
        if not math.isfinite(value):
            return f"{name}: value must be finite, got {value}"
        if spec.type == "INT32" and value != int(value):
            return f"{name}: INT32 parameter needs an integer, got {value}"
        if not spec.min <= value <= spec.max:
            return f"{name}: {value} outside [{spec.min:g}, {spec.max:g}]"
        return None

    def set(self, name: str, value: float) -> None:
        """Set a value; ValueError (with the reason) if it is not allowed."""
        reason = self.check(name, value)
        if reason is not None:
            raise ValueError(reason)
        new = _stored(self.spec(name), value)
        if new != self._values[name]:
            self._values[name] = new
            self.version += 1

    def wire(self, name: str) -> tuple[float, int]:
        """(param_value, param_type) as PARAM_VALUE carries them."""
        spec = self.spec(name)
        return encode_value(self._values[name], spec.type), MAV_TYPE_OF[spec.type]

    def as_dict(self) -> dict[str, float | int]:
        return dict(self._values)

    def replace_defaults(self, **defaults: float) -> "ParamStore":
        """A fresh store whose named parameters default to new values (the rest unchanged)."""
        specs = [dataclasses.replace(s, default=defaults[s.name]) if s.name in defaults else s for s in self.specs]
        return ParamStore(specs)


def physics_steps(control_period_s: float, vehicle: VehicleParams) -> int:
    """Physics steps in one control period; ValueError unless the period is a whole multiple."""
    ratio = control_period_s * vehicle.physics_rate_hz
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-6:
        raise ValueError(
            f"control period {control_period_s} s is not a whole multiple of the physics step "
            f"{vehicle.physics_dt_s} s of vehicle {vehicle.name!r}"
        )
    return k
