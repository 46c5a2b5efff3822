"""A simple battery model (pure): rotor power from momentum theory, a linear discharge curve.

Electrical power = sum over rotors of the ideal induced power T_i^1.5 / sqrt(2 rho A) divided by
an overall efficiency (propeller figure of merit times motor and ESC efficiency), plus the
avionics. The open-circuit cell voltage falls linearly from V_charged to V_empty with the charge
used; the terminal voltage sags by current times the internal resistance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arsquad.sim.layout import S
from arsquad.sim.vehicle import VehicleParams

PROPULSION_EFFICIENCY = 0.5  # figure of merit ~0.7 times motor+ESC ~0.75
AVIONICS_POWER_W = 3.0


@dataclass(frozen=True)
class BatterySpec:
    n_cells: int
    capacity_mah: float
    v_charged_cell: float
    v_empty_cell: float
    r_internal_ohm: float


@dataclass(frozen=True)
class BatteryState:
    consumed_mah: float = 0.0
    energy_j: float = 0.0
    current_a: float = 0.0
    voltage_v: float = float("nan")  # terminal voltage; NaN until the first update

    def remaining(self, spec: BatterySpec) -> float:
        """Charge left, fraction 0..1."""
        return max(0.0, 1.0 - self.consumed_mah / spec.capacity_mah)


def electrical_power_w(vehicle: VehicleParams, state_row: np.ndarray) -> float:
    """Power drawn by the motors at the rotor speeds of a state row, plus the avionics (W)."""
    w = np.maximum(state_row[S.ROTORS], 0.0)
    thrust_n = vehicle.static_thrust_coefficient_n_per_rad_s2 * w * w
    disc_area_m2 = math.pi * (vehicle.propeller_diameter_m / 2.0) ** 2
    induced_w = np.sum(thrust_n**1.5) / math.sqrt(2.0 * vehicle.air_density_kg_m3 * disc_area_m2)
    return float(induced_w / PROPULSION_EFFICIENCY + AVIONICS_POWER_W)


def open_circuit_voltage(spec: BatterySpec, remaining: float) -> float:
    return spec.n_cells * (spec.v_empty_cell + (spec.v_charged_cell - spec.v_empty_cell) * remaining)


def step_battery(spec: BatterySpec, state: BatteryState, power_w: float, dt_s: float) -> BatteryState:
    """The battery after drawing power_w for dt_s seconds."""
    v_oc = open_circuit_voltage(spec, state.remaining(spec))
    # terminal voltage V = V_oc - I R and P = V I: the smaller root of R I^2 - V_oc I + P = 0
    r = spec.r_internal_ohm
    if r > 0:
        disc = max(v_oc * v_oc - 4.0 * r * power_w, 0.0)
        current = (v_oc - math.sqrt(disc)) / (2.0 * r)
    else:
        current = power_w / v_oc
    consumed = state.consumed_mah + current * dt_s / 3.6  # A s -> mAh
    return BatteryState(consumed, state.energy_j + power_w * dt_s, current, v_oc - current * r)
