"""PX4 airframes for arsquad's vehicles, derived from the vehicle file (pure; no PX4 needed).

An airframe is a POSIX shell script PX4's rcS sources at boot (etc/init.d-posix/airframes/
<SYS_AUTOSTART>_<name>); ours sets, from `VehicleParams`:
- geometry and control allocation: CA_ROTOR_COUNT and CA_ROTORn_PX/PY (FRD, m) in the vehicle
  file's rotor order, CA_ROTORn_KM = spin * yaw torque per thrust (m; > 0 counter-clockwise seen
  from above, as PX4), CA_ROTORn_CT = the rotor's maximum static thrust (N);
- the thrust model: our motor command is a fraction of the maximum rotor speed and thrust grows
  with its square, so THR_MDL_FAC = 1 (PX4 then outputs sqrt(normalised thrust)) and the hover
  thrust MPC_THR_HOVER is the normalised collective at hover, 1 / thrust-to-weight;
- rate gains: PX4's rate PID outputs a normalised torque; `allocation(...)` repeats PX4's control
  allocation (pseudo-inverse of the effectiveness matrix, normalised as
  ControlAllocationPseudoInverse does) to find the torque in N m of one normalised unit, so the
  vehicle's own rate gains (rad/s^2 per rad/s) become PX4's: MC_ROLLRATE_P = p * Ixx / G_roll;
  attitude P gains a quarter of the rate P (the attitude loop four times slower than the rate
  loop); rate limits from the vehicle's max_rate_rad_s;
- the landing speed MPC_LAND_SPEED: the dynamics' ground contact stops the vehicle within one
  4 ms step, which the accelerometer reads as v / 4 ms; 0.5 m/s keeps that under PX4's 16 g range;
- what airframe 10016 (none_iris) and px4-rc.mavlinksim set for an external simulator
  (PWM_MAIN_FUNCn = motor n, EKF2_GPS_DELAY, EKF2_MULTI_IMU, SENS_IMU_MODE), and what an
  RC-less offboard flight needs (COM_RCL_EXCEPT 4, NAV_RCL_ACT 0, NAV_DLL_ACT 0).
The shipped files in bridge/sitl/px4_airframes/ are this module's output (tests compare them);
regenerate with `python -m bridge.sitl.px4_airframe --write`.
"""

from __future__ import annotations

import argparse
import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arsquad.sim import frames
from arsquad.sim.vehicle import VehicleParams, load_vehicle

AIRFRAMES_DIR = Path(__file__).with_name("px4_airframes")
# SYS_AUTOSTART ids of the shipped airframes (unused by PX4's own airframes); any other vehicle
# file gets GENERIC_AIRFRAME_ID in the private runtime folder `arsquad sitl px4 --px4` lays out
AIRFRAME_IDS = {"x500": 22101, "udacity": 22102, "crazyflie": 22103, "px4-sih": 22104, "ardupilot-quad": 22105}
GENERIC_AIRFRAME_ID = 22100
ATTITUDE_TO_RATE_P = 0.25  # attitude P (1/s) as a share of the rate P (1/s)
PWM_MOTOR_FUNCTION_1 = 101  # PX4 output function "Motor 1"
IMU_PERIOD_US = 4000  # PX4 SITL's IMU (IMU_INTEG_RATE 250 Hz): one simulator step
PX4_ACCEL_RANGE_M_S2 = 16 * 9.80665  # simulator_mavlink's accel FIFO range: PX4 clips beyond it
# the dynamics stop a touchdown within one step, so the accelerometer reads v / step; above PX4's
# range the clipped sample corrupts the EKF's height (measured: 0.7 m/s, 18 g, four bounces)
LAND_SPEED_M_S = round(0.8 * PX4_ACCEL_RANGE_M_S2 * IMU_PERIOD_US * 1e-6, 2)
ARM_MATCH_CHORD = 2 * math.sin(math.radians(30.0) / 2)  # arms up to 30 deg apart match (a quad's are 90 apart)


@dataclass(frozen=True)
class Allocation:
    """PX4's control allocation for a vehicle, in physical units.

    rotor_positions_frd_m: (4, 2) CA_ROTORn_PX/PY; km_m: (4,) CA_ROTORn_KM;
    torque_per_unit_n_m: (3,) roll, pitch, yaw torque (N m) of one unit of PX4's normalised
    torque setpoint; mix: (4, 4) normalised actuator thrust per unit of [roll, pitch, yaw,
    collective] setpoint (collective along -z, so hover is mix @ (0, 0, 0, MPC_THR_HOVER))."""

    rotor_positions_frd_m: np.ndarray
    km_m: np.ndarray
    max_thrust_n: float
    torque_per_unit_n_m: np.ndarray
    mix: np.ndarray


def rotor_positions_frd_m(params: VehicleParams) -> np.ndarray:
    """(4, 2) rotor hub positions (x, y) in the body FRD frame, in the vehicle file's order."""
    xy_flu = np.asarray(params.rotor_positions_flu_m, dtype=float)
    p_flu = np.column_stack([xy_flu, np.zeros(len(xy_flu))])
    return frames.flu_to_frd(p_flu)[:, :2]


def allocation(params: VehicleParams) -> Allocation:
    """PX4's effectiveness matrix and its normalised pseudo-inverse for this vehicle (ActuatorEffectivenessRotors,
    ControlAllocationPseudoInverse::updateControlAllocationMatrixScale), with CT = max rotor thrust."""
    p_frd = rotor_positions_frd_m(params)
    km = np.asarray(params.rotor_spin, dtype=float) * params.yaw_torque_per_thrust_m
    ct = params.max_rotor_thrust_n
    n = len(p_frd)
    # moment = ct * (p x axis) - ct * km * axis, thrust = ct * axis, axis = (0, 0, -1) (FRD up)
    effectiveness = np.zeros((6, n))
    effectiveness[0] = -ct * p_frd[:, 1]
    effectiveness[1] = ct * p_frd[:, 0]
    effectiveness[2] = ct * km
    effectiveness[5] = -ct
    mix = np.linalg.pinv(effectiveness)  # (n, 6)
    roll_pitch = math.sqrt(max(np.sum(mix[:, 0] ** 2), np.sum(mix[:, 1] ** 2)) / (n / 2.0))
    scale = np.array([roll_pitch, roll_pitch, mix[:, 2].max(), 0.0, 0.0, 0.0])
    scale[3:] = np.mean(np.linalg.norm(mix[:, 3:6], axis=1))
    mix_norm = mix / scale
    wrench = effectiveness @ mix_norm  # physical wrench per unit normalised setpoint
    return Allocation(
        rotor_positions_frd_m=p_frd,
        km_m=km,
        max_thrust_n=ct,
        torque_per_unit_n_m=np.diag(wrench)[:3].copy(),
        mix=mix_norm[:, [0, 1, 2, 5]] * np.array([1.0, 1.0, 1.0, -1.0]),
    )


@dataclass(frozen=True)
class MotorMap:
    """PX4 motor i (HIL_ACTUATOR_CONTROLS controls[i], the rotor at CA_ROTORi) drives the vehicle
    file's rotor `vehicle_rotor[i]`."""

    vehicle_rotor: tuple[int, ...]

    def motor_commands(self, controls) -> np.ndarray:
        """(4,) motor commands (fraction of max rotor speed, 0..1) in the vehicle's rotor order;
        non-finite outputs (PX4's disarmed NaN) count as 0."""
        out = np.zeros(len(self.vehicle_rotor))
        for i, j in enumerate(self.vehicle_rotor):  # plain floats: 4 values, every 4 ms
            u = float(controls[i])
            out[j] = min(max(u, 0.0), 1.0) if math.isfinite(u) else 0.0
        return out


def motor_map(params: VehicleParams, ca_rotor_positions_frd_m, ca_rotor_km) -> MotorMap:
    """Match each PX4 rotor (CA_ROTORn position, FRD, and KM sign) to the vehicle rotor on the
    same arm direction; the spin directions must agree. Positions may differ in scale (PX4's own
    airframes are not our vehicles), so arms are compared by direction only."""
    ca = np.asarray(ca_rotor_positions_frd_m, dtype=float)
    km = np.asarray(ca_rotor_km, dtype=float)
    ours = rotor_positions_frd_m(params)
    n = len(ours)
    if ca.shape != (n, 2) or km.shape != (n,):
        raise ValueError(f"the airframe needs {n} rotors (positions (n, 2) and KM (n,)), got {ca.shape} and {km.shape}")
    unit = lambda p: p / np.linalg.norm(p, axis=1, keepdims=True)  # noqa: E731
    cost = np.linalg.norm(unit(ca)[:, None, :] - unit(ours)[None, :, :], axis=2)  # (px4 i, vehicle j)
    best = min(itertools.permutations(range(n)), key=lambda perm: sum(cost[i, j] for i, j in enumerate(perm)))
    spin = np.asarray(params.rotor_spin)
    for i, j in enumerate(best):
        if cost[i, j] > ARM_MATCH_CHORD:
            raise ValueError(f"PX4 rotor {i} at {ca[i].tolist()} (FRD) has no vehicle rotor on its arm")
        if np.sign(km[i]) != spin[j]:
            raise ValueError(f"PX4 rotor {i} spins the other way from vehicle rotor {j} (KM {km[i]}, spin {spin[j]})")
    return MotorMap(tuple(int(j) for j in best))


def vehicle_motor_map(params: VehicleParams) -> MotorMap:
    """The map for the airframe generated from `params` itself."""
    alloc = allocation(params)
    return motor_map(params, alloc.rotor_positions_frd_m, alloc.km_m)


def airframe_id(params: VehicleParams) -> int:
    return AIRFRAME_IDS.get(params.name, GENERIC_AIRFRAME_ID)


def airframe_file_name(params: VehicleParams, autostart_id: int | None = None) -> str:
    """`<SYS_AUTOSTART>_arsquad_<vehicle>`; no dots (rcS skips names with a dot)."""
    ident = airframe_id(params) if autostart_id is None else autostart_id
    return f"{ident}_arsquad_{re.sub(r'[^A-Za-z0-9_-]', '_', params.name)}"


def airframe_params(params: VehicleParams) -> list[tuple[str, float | int, str]]:
    """The airframe's parameters in order: (name, value, why)."""
    alloc = allocation(params)
    rc = params.rate_controller
    inertia = np.asarray(params.inertia_kg_m2)
    # PX4's normalised torque per rad/s^2 of angular acceleration, per axis
    per_accel = inertia / alloc.torque_per_unit_n_m
    out: list[tuple[str, float | int, str]] = [
        ("CA_AIRFRAME", 0, "multirotor"),
        ("CA_ROTOR_COUNT", len(alloc.km_m), "rotors in the vehicle file's order"),
    ]
    for i, ((px, py), km) in enumerate(zip(alloc.rotor_positions_frd_m, alloc.km_m)):
        out += [
            (f"CA_ROTOR{i}_PX", px, "m, FRD"),
            (f"CA_ROTOR{i}_PY", py, "m, FRD"),
            (f"CA_ROTOR{i}_KM", km, "yaw torque per thrust (m), > 0 counter-clockwise"),
            (f"CA_ROTOR{i}_CT", alloc.max_thrust_n, "N at full rotor speed"),
        ]
    out += [(f"PWM_MAIN_FUNC{i + 1}", PWM_MOTOR_FUNCTION_1 + i, f"output {i + 1} = motor {i + 1}") for i in range(len(alloc.km_m))]
    out += [
        ("THR_MDL_FAC", 1.0, "thrust ~ (fraction of max rotor speed)^2"),
        ("MPC_THR_HOVER", params.hover_collective_thrust, "1 / thrust-to-weight"),
        ("MPC_LAND_SPEED", LAND_SPEED_M_S, "m/s: the touchdown stays within PX4's accel range"),
    ]
    axes = (("ROLL", "ROLLRATE", 0), ("PITCH", "PITCHRATE", 1), ("YAW", "YAWRATE", 2))
    for att, rate, a in axes:
        out += [
            (f"MC_{rate}_P", rc.p_per_s[a] * per_accel[a], "vehicle rate P * I / G"),
            (f"MC_{rate}_I", rc.i_per_s2[a] * per_accel[a], "vehicle rate I * I / G"),
            (f"MC_{rate}_D", rc.d[a] * per_accel[a], "vehicle rate D * I / G"),
            (f"MC_{rate}_K", 1.0, ""),
            (f"MC_{att}_P", ATTITUDE_TO_RATE_P * rc.p_per_s[a], "1/s"),
        ]
    out += [
        ("MC_ROLLRATE_MAX", math.degrees(rc.max_rate_rad_s[0]), "deg/s"),
        ("MC_PITCHRATE_MAX", math.degrees(rc.max_rate_rad_s[1]), "deg/s"),
        ("MC_YAWRATE_MAX", math.degrees(rc.max_rate_rad_s[2]), "deg/s"),
        ("MC_ACRO_R_MAX", math.degrees(rc.max_rate_rad_s[0]), "deg/s"),
        ("MC_ACRO_P_MAX", math.degrees(rc.max_rate_rad_s[1]), "deg/s"),
        ("MC_ACRO_Y_MAX", math.degrees(rc.max_rate_rad_s[2]), "deg/s"),
        # external simulator (airframe 10016 with px4-rc.mavlinksim)
        ("EKF2_GPS_DELAY", 10.0, "ms"),
        ("EKF2_MULTI_IMU", 3, ""),
        ("SENS_IMU_MODE", 0, ""),
        # RC-less offboard flight
        ("COM_RCL_EXCEPT", 4, "no RC-loss failsafe in offboard"),
        ("NAV_RCL_ACT", 0, "RC loss: no action"),
        ("NAV_DLL_ACT", 0, "data link loss: no action"),
    ]
    return out


def _value(v: float | int) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    # rounded to 12 digits first: the last bits of a gain from a matrix inverse differ between
    # numpy/LAPACK builds, and a value near a 6-digit boundary (0.2000025) must not flip with them
    text = f"{float(f'{float(v):.12g}') + 0.0:.6g}"  # + 0.0: no "-0"
    return text if any(c in text for c in ".e") else text + ".0"


def airframe_text(params: VehicleParams, source: str = "") -> str:
    """The airframe script for `params`. `source` names the vehicle file in the header."""
    alloc = allocation(params)
    g = alloc.torque_per_unit_n_m
    lines = [
        "#!/bin/sh",
        "#",
        f"# @name arsquad {params.name} (arsquad's physics over simulator_mavlink)",
        "#",
        "# @type Quadrotor",
        "#",
        f"# Generated by bridge/sitl/px4_airframe.py from {source or 'vehicle ' + params.name}; do not edit.",
        f"# mass {params.mass_kg:g} kg, inertia {', '.join(f'{i:g}' for i in params.inertia_kg_m2)} kg m^2,",
        f"# max thrust {alloc.max_thrust_n:.4g} N per rotor, thrust-to-weight {params.thrust_to_weight:.3f},",
        f"# hover motor command {params.hover_motor_command:.4f} (fraction of max rotor speed),",
        f"# one unit of PX4's normalised torque = {g[0]:.4g}, {g[1]:.4g}, {g[2]:.4g} N m (roll, pitch, yaw).",
        "",
        ". ${R}etc/init.d/rc.mc_defaults",
        "",
    ]
    for name, value, why in airframe_params(params):
        comment = f"  # {why}" if why else ""
        lines.append(f"param set-default {name} {_value(value)}{comment}")
    return "\n".join(lines) + "\n"


def shipped_vehicle_names() -> list[str]:
    """The presets that have an airframe id (and are present in this checkout)."""
    from arsquad.sim.vehicle import vehicle_names

    present = set(vehicle_names())
    return [n for n in AIRFRAME_IDS if n in present]


def write_airframe(params: VehicleParams, folder: Path, autostart_id: int | None = None, source: str = "") -> Path:
    """Write the airframe script into `folder`; returns its path."""
    path = Path(folder) / airframe_file_name(params, autostart_id)
    path.write_text(airframe_text(params, source or f"arsquad/configs/vehicles/{params.name}.yaml"))
    path.chmod(0o644)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="print or (re)write the shipped PX4 airframes")
    ap.add_argument("--write", action="store_true", help=f"write them into {AIRFRAMES_DIR}")
    ap.add_argument("vehicles", nargs="*", help="presets (default: every shipped one)")
    args = ap.parse_args(argv)
    for name in args.vehicles or shipped_vehicle_names():
        params = load_vehicle(name)
        if args.write:
            print(write_airframe(params, AIRFRAMES_DIR))
        else:
            print(airframe_text(params, f"arsquad/configs/vehicles/{name}.yaml"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
