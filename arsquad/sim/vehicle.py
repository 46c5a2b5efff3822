"""Vehicle parameters: a frozen dataclass per vehicle, loaded strictly from YAML.

Units are in the key names. Frames: the body frame is FLU (x forward, y left, z up); rotor
positions are in it. Derived values (hover rotor speed, thrust-to-weight, mixer matrix, the packed
array the dynamics kernel reads) are computed properties, never stored twice.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from arsquad import config
from arsquad.config import check

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True)
class RateController:
    """PX4-style body-rate PID (the `ctbr` level); per axis roll, pitch, yaw (FLU).

    Its output is an angular acceleration (rad/s^2), turned into a torque by the inertia, so the
    gains carry over between vehicles of different size.
    """

    p_per_s: Vec3  # rad/s^2 per rad/s of rate error
    i_per_s2: Vec3  # rad/s^2 per rad of integrated rate error
    d: Vec3  # rad/s^2 per rad/s^2 of measured angular acceleration (derivative on measurement)
    integrator_limit_rad: float  # clamp of each integrated rate error
    max_rate_rad_s: Vec3  # body rate reached by a ctbr action of +-1

    def __post_init__(self) -> None:
        for name in ("p_per_s", "i_per_s2", "d"):
            check(all(g >= 0 for g in getattr(self, name)), f"rate_controller.{name}", "gains must be >= 0")
        check(self.integrator_limit_rad >= 0, "rate_controller.integrator_limit_rad", "must be >= 0")
        check(all(r > 0 for r in self.max_rate_rad_s), "rate_controller.max_rate_rad_s", "must be > 0")


@dataclass(frozen=True)
class VehicleParams:
    """A quadrotor: rigid body, four rotors, motor lag, drag, ground contact and rate controller."""

    name: str
    mass_kg: float
    inertia_kg_m2: Vec3  # principal moments Ixx, Iyy, Izz about the FLU body axes
    rotor_positions_flu_m: tuple[tuple[float, float], ...]  # (x, y) of each rotor hub
    rotor_spin: tuple[int, ...]  # +1 counter-clockwise seen from above, -1 clockwise
    thrust_model: Literal["quadratic", "advance_ratio"]
    # quadratic: T = k w^2 (w in rad/s)
    thrust_coefficient_n_per_rad_s2: float
    # advance_ratio (Udacity): T = C_T(J) rho n^2 D^4, n in rev/s, C_T = max(c0 + c1 J + c2 J^2, 0)
    propeller_diameter_m: float
    thrust_ct_polynomial: Vec3  # c0, c1, c2
    yaw_torque_per_thrust_m: float  # reaction torque about body z per newton of rotor thrust
    max_rotor_speed_rad_s: float
    motor_tau_up_s: float  # first-order lag when spinning up; 0 means instantaneous
    motor_tau_down_s: float  # when spinning down
    drag_coefficient: float  # C_d of the body, quadratic drag 0.5 rho v^2 A C_d per body axis
    drag_area_flu_m2: Vec3  # face areas normal to body x, y, z
    air_density_kg_m3: float
    gravity_m_s2: float
    crash_speed_m_s: float  # touching the ground faster than this (or upside down) is a crash
    physics_rate_hz: float  # integration rate; the rate controller runs at it too
    rate_controller: RateController

    def __post_init__(self) -> None:
        check(self.mass_kg > 0, "mass_kg", f"must be > 0, got {self.mass_kg}")
        check(all(i > 0 for i in self.inertia_kg_m2), "inertia_kg_m2", "moments must be > 0")
        ixx, iyy, izz = self.inertia_kg_m2
        check(
            ixx + iyy >= izz and iyy + izz >= ixx and izz + ixx >= iyy,
            "inertia_kg_m2",
            "violates the triangle inequality, no rigid body has it",
        )
        check(len(self.rotor_positions_flu_m) == 4, "rotor_positions_flu_m", "needs 4 rotors")
        check(len(self.rotor_spin) == 4, "rotor_spin", "needs 4 entries")
        check(all(s in (-1, 1) for s in self.rotor_spin), "rotor_spin", "entries must be +1 or -1")
        check(sum(self.rotor_spin) == 0, "rotor_spin", "needs two rotors each way to cancel yaw")
        centroid = np.mean(np.asarray(self.rotor_positions_flu_m, dtype=float), axis=0)
        check(
            bool(np.all(np.abs(centroid) < 1e-6)),
            "rotor_positions_flu_m",
            "rotors must be centred on the centre of mass",
        )
        if self.thrust_model == "quadratic":
            check(self.thrust_coefficient_n_per_rad_s2 > 0, "thrust_coefficient_n_per_rad_s2", "must be > 0")
        else:
            check(self.propeller_diameter_m > 0, "propeller_diameter_m", "must be > 0")
            check(self.thrust_ct_polynomial[0] > 0, "thrust_ct_polynomial", "static C_T (c0) must be > 0")
        check(self.yaw_torque_per_thrust_m > 0, "yaw_torque_per_thrust_m", "must be > 0")
        check(self.max_rotor_speed_rad_s > 0, "max_rotor_speed_rad_s", "must be > 0")
        check(self.motor_tau_up_s >= 0, "motor_tau_up_s", "must be >= 0")
        check(self.motor_tau_down_s >= 0, "motor_tau_down_s", "must be >= 0")
        check(self.drag_coefficient >= 0, "drag_coefficient", "must be >= 0")
        check(all(a >= 0 for a in self.drag_area_flu_m2), "drag_area_flu_m2", "must be >= 0")
        check(self.air_density_kg_m3 >= 0, "air_density_kg_m3", "must be >= 0")
        check(self.gravity_m_s2 > 0, "gravity_m_s2", "must be > 0")
        check(self.crash_speed_m_s > 0, "crash_speed_m_s", "must be > 0")
        check(self.physics_rate_hz > 0, "physics_rate_hz", "must be > 0")
        check(
            self.thrust_to_weight >= 1.0,
            "max_rotor_speed_rad_s",
            f"gives thrust-to-weight {self.thrust_to_weight:.2f} < 1: the vehicle cannot lift off",
        )
        check(
            abs(np.linalg.det(self.allocation_matrix)) > 1e-12,
            "rotor_positions_flu_m",
            "rotor layout cannot produce independent roll, pitch and yaw torques",
        )

    # ---- derived values -------------------------------------------------------------------
    @property
    def static_thrust_coefficient_n_per_rad_s2(self) -> float:
        """Thrust per (rad/s)^2 at zero inflow; the mixer inverts this curve."""
        if self.thrust_model == "quadratic":
            return self.thrust_coefficient_n_per_rad_s2
        d = self.propeller_diameter_m
        return self.thrust_ct_polynomial[0] * self.air_density_kg_m3 * d**4 / (2 * math.pi) ** 2

    @property
    def max_rotor_thrust_n(self) -> float:
        """Static thrust of one rotor at full speed."""
        return self.static_thrust_coefficient_n_per_rad_s2 * self.max_rotor_speed_rad_s**2

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def thrust_to_weight(self) -> float:
        return 4 * self.max_rotor_thrust_n / self.weight_n

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed at which four rotors, static, carry the weight."""
        return math.sqrt(self.weight_n / 4 / self.static_thrust_coefficient_n_per_rad_s2)

    @property
    def hover_motor_command(self) -> float:
        """Normalised motor command in [0, 1] (fraction of max rotor speed) that holds hover."""
        return self.hover_rotor_speed_rad_s / self.max_rotor_speed_rad_s

    @property
    def hover_collective_thrust(self) -> float:
        """Normalised collective thrust in [0, 1] (fraction of four rotors' max) at hover."""
        return 1.0 / self.thrust_to_weight

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_rate_hz

    @property
    def allocation_matrix(self) -> np.ndarray:
        """(4, 4) map from rotor thrusts (N) to [collective thrust N, torque x, y, z N m] (FLU)."""
        xy = np.asarray(self.rotor_positions_flu_m, dtype=float)
        spin = np.asarray(self.rotor_spin, dtype=float)
        return np.array(
            [
                np.ones(4),
                xy[:, 1],  # tau_x = y T
                -xy[:, 0],  # tau_y = -x T
                -spin * self.yaw_torque_per_thrust_m,  # CCW rotor drags the body clockwise
            ]
        )

    @property
    def mixer_matrix(self) -> np.ndarray:
        """(4, 4) inverse of the allocation: [thrust N, torques N m] to rotor thrusts (N)."""
        return np.linalg.inv(self.allocation_matrix)

    @functools.cached_property
    def kernel_array(self) -> np.ndarray:
        """Every parameter the dynamics kernel reads, packed in the order of `sim.layout.P`."""
        from arsquad.sim.layout import P

        a = np.zeros(P.SIZE)
        a[P.MASS] = self.mass_kg
        a[P.GRAVITY] = self.gravity_m_s2
        a[P.INERTIA] = self.inertia_kg_m2
        xy = np.asarray(self.rotor_positions_flu_m, dtype=float)
        a[P.ROTOR_X] = xy[:, 0]
        a[P.ROTOR_Y] = xy[:, 1]
        a[P.ROTOR_SPIN] = self.rotor_spin
        a[P.ADVANCE_RATIO_MODEL] = 1.0 if self.thrust_model == "advance_ratio" else 0.0
        a[P.K_THRUST] = self.static_thrust_coefficient_n_per_rad_s2
        a[P.PROP_D] = self.propeller_diameter_m
        a[P.CT_POLY] = self.thrust_ct_polynomial
        a[P.RHO] = self.air_density_kg_m3
        a[P.K_YAW] = self.yaw_torque_per_thrust_m
        a[P.W_MAX] = self.max_rotor_speed_rad_s
        a[P.TAU_UP] = self.motor_tau_up_s
        a[P.TAU_DOWN] = self.motor_tau_down_s
        a[P.DRAG] = 0.5 * self.air_density_kg_m3 * self.drag_coefficient * np.asarray(self.drag_area_flu_m2)
        a[P.CRASH_SPEED] = self.crash_speed_m_s
        rc = self.rate_controller
        a[P.RATE_P] = rc.p_per_s
        a[P.RATE_I] = rc.i_per_s2
        a[P.RATE_D] = rc.d
        a[P.RATE_I_LIMIT] = rc.integrator_limit_rad
        a[P.MAX_RATE] = rc.max_rate_rad_s
        a[P.T_MAX_TOTAL] = 4 * self.max_rotor_thrust_n
        a[P.MIXER] = self.mixer_matrix.ravel()
        a[P.WIND] = 0.0  # still air
        a[P.THRUST_SCALE] = 1.0
        a[P.CTRL_INERTIA] = self.inertia_kg_m2
        a.setflags(write=False)
        return a


def load_vehicle(name_or_path: str | Path) -> VehicleParams:
    """A shipped vehicle by name (`udacity`, `crazyflie`, `x500`) or a user's YAML file."""
    if isinstance(name_or_path, VehicleParams):
        return name_or_path
    path = config.resolve_named(name_or_path, "vehicles", "vehicle")
    return config.load(VehicleParams, path)


def vehicle_names() -> list[str]:
    """Names of the shipped vehicle presets."""
    return config.shipped_names("vehicles")
