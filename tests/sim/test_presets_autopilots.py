"""The presets that stand for the real autopilots' own physics: `px4-sih` (PX4 1.16 SIH quad,
airframe 10040) and `ardupilot-quad` (ArduCopter SITL `--model quad` with copter.parm).

Their hover command, thrust-to-weight, rotor layout and `ctbr` rate response against the
autopilots' own figures; each figure's source is in the comment beside it. "Read off the binary"
means PARAM_REQUEST_LIST / PARAM_REQUEST_READ against the SITL binaries in
../shared/autopilots (PX4 instance 11, ArduCopter instance 11, 2026-12-15); "measured" means a
flight of that binary (OFFBOARD / GUIDED SET_ATTITUDE_TARGET steps, 2026-12-15).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from arsquad.sim import dynamics
from arsquad.sim.layout import S
from arsquad.sim.vehicle import load_vehicle, vehicle_names

# ---- PX4 SIH (simulator_sih/sih_params.yaml defaults; airframe 10040 changes none of them) ----
SIH_MASS_KG = 1.0
SIH_T_MAX_N = 5.0  # one rotor at full output, thrust linear in the output
SIH_Q_MAX_N_M = 0.1
SIH_L_ROLL_M = 0.2  # = SIH_L_PITCH
SIH_IXX, SIH_IYY, SIH_IZZ = 0.025, 0.025, 0.03
SIH_T_TAU_S = 0.05
PX4_MPC_THR_HOVER = 0.5  # rc.mc_defaults / read off the binary
# mc_rate_control gains read off the binary (MC_*RATE_K = 1)
PX4_ROLLRATE_PID = (0.15, 0.2, 0.003)  # MC_ROLLRATE_P/I/D (= MC_PITCHRATE_*)
PX4_YAWRATE_PID = (0.2, 0.1, 0.0)  # MC_YAWRATE_P/I/D
# ControlAllocationPseudoInverse normalisation: a roll or pitch torque of 1 moves each X rotor by
# 1/sqrt(2) of its range, a yaw torque of 1 by 1
PX4_X_ROLL_SHARE = 1 / math.sqrt(2)
# CA_ROTOR0..3 of airframe 10040 (FRD x, y) and CA_ROTORn_KM sign (+ CCW)
PX4_CA_ROTORS_FRD = ((1, 1), (-1, -1), (1, -1), (-1, 1))
PX4_CA_KM_SIGN = (1, 1, -1, -1)

# ---- ArduCopter SITL quad (SIM_Frame.h default Model, SIM_Frame.cpp quad_plus_motors) ----
AP_MASS_KG = 3.0
AP_DIAGONAL_SIZE_M = 0.35  # SIM_Motor places each rotor this far from the centre
AP_MOT_THST_HOVER = 0.39  # copter.parm (and the Model's hoverThrOut)
AP_HOVER_THRUST_MEASURED = 0.375  # GUID_OPTIONS 8 thrust that holds height, measured
AP_G_PER_UNIT_THRUST_MEASURED = 2.72  # vertical accel / g per unit thrust (steps +-0.1), measured
AP_RATE_RLL_PID = (0.135, 0.135, 0.0036)  # ATC_RAT_RLL_P/I/D (= PIT) read off the binary
AP_RATE_YAW_PID = (0.3, 0.02, 0.0)  # ATC_RAT_YAW_P/I/D (copter.parm) read off the binary
# the preset's yaw D instead of ATC_RAT_YAW_D 0: it stands for ArduCopter's yaw input shaping
# (ATC_ACCEL_Y_MAX, FLTE 2.5 Hz) so that a 1 rad/s yaw step reaches half in the measured 301 ms
AP_YAW_D_STANDIN = 0.8
AP_YAW_T50_MEASURED_MS = 301.0
AP_MIX_FACTOR = 0.5  # AP_MotorsMatrix normalises each axis' factors to +-0.5
# quad_plus_motors: (angle clockwise from the nose, deg; +1 CCW)
AP_PLUS_MOTORS = ((90, 1), (-90, 1), (0, -1), (180, -1))

# rate-step response, 63% rise time (ms), the real autopilot against the preset driven by the
# same setpoints (measured; the setpoint time is known to about +-15 ms on PX4's 4 ms lockstep
# clock and ArduCopter's 100 Hz ATTITUDE stream)
MEASURED_T63_MS = {"px4-sih": 75.0, "ardupilot-quad": 66.0}


def test_presets_are_shipped():
    assert {"px4-sih", "ardupilot-quad"} <= set(vehicle_names())


def test_px4_sih_matches_the_sih_model():
    v = load_vehicle("px4-sih")
    assert v.mass_kg == SIH_MASS_KG
    assert v.inertia_kg_m2 == (SIH_IXX, SIH_IYY, SIH_IZZ)
    assert v.max_rotor_thrust_n == pytest.approx(SIH_T_MAX_N, rel=1e-6)
    # both SIH torques are linear in the output, so the torque per newton is their ratio
    assert v.yaw_torque_per_thrust_m == pytest.approx(SIH_Q_MAX_N_M / SIH_T_MAX_N)
    assert v.motor_tau_up_s == v.motor_tau_down_s == SIH_T_TAU_S
    # PX4's rotor order: positions FLU = (x, -y) of FRD, at the SIH arm lengths; spin from KM
    for (x, y), (px, py), km in zip(v.rotor_positions_flu_m, PX4_CA_ROTORS_FRD, PX4_CA_KM_SIGN):
        assert (x, y) == pytest.approx((px * SIH_L_ROLL_M, -py * SIH_L_ROLL_M))
    assert v.rotor_spin == PX4_CA_KM_SIGN


def test_ardupilot_quad_matches_the_sitl_plus_frame():
    v = load_vehicle("ardupilot-quad")
    assert v.mass_kg == AP_MASS_KG
    # SITL inertia without a model value: half the mass on a ring of half the diagonal
    ring = AP_MASS_KG * 0.25 * (AP_DIAGONAL_SIZE_M / 2) ** 2
    assert v.inertia_kg_m2 == pytest.approx((ring, ring, 2 * ring))
    for (x, y), (angle_deg, spin) in zip(v.rotor_positions_flu_m, AP_PLUS_MOTORS):
        a = math.radians(angle_deg)  # FRD: x = cos, y (right) = sin; FLU y = -FRD y
        assert (x, y) == pytest.approx((AP_DIAGONAL_SIZE_M * math.cos(a), -AP_DIAGONAL_SIZE_M * math.sin(a)), abs=1e-12)
    assert v.rotor_spin == tuple(s for _, s in AP_PLUS_MOTORS)


@pytest.mark.parametrize(
    "name, autopilot_hover, tolerance",
    [
        ("px4-sih", PX4_MPC_THR_HOVER, 0.02),  # SIH: m g / (4 SIH_T_MAX) = 0.490
        ("ardupilot-quad", AP_MOT_THST_HOVER, 0.02),
        ("ardupilot-quad", AP_HOVER_THRUST_MEASURED, 1e-3),
    ],
)
def test_hover_command_matches_the_autopilot(name, autopilot_hover, tolerance):
    v = load_vehicle(name)
    assert v.hover_collective_thrust == pytest.approx(autopilot_hover, abs=tolerance)


@pytest.mark.parametrize("name", ["px4-sih", "ardupilot-quad"])
def test_hover_command_holds_and_a_thrust_step_accelerates_by_thrust_to_weight(name):
    """Dynamics, not just the derived figure: the hover collective holds height; +0.1 of
    collective climbs at 0.1 T/W g (drag-free at the first instants)."""
    v = load_vehicle(name)
    hover = v.hover_collective_thrust
    s = dynamics.step(dynamics.hover_state(v), np.array([[hover, 0, 0, 0]]), v, "ctbr", n_steps=int(v.physics_rate_hz))
    assert abs(s[0, S.POS][2] - 10.0) < 1e-3 and abs(s[0, S.VEL][2]) < 1e-3
    s = dynamics.step(dynamics.hover_state(v), np.array([[hover + 0.1, 0, 0, 0]]), v, "ctbr", n_steps=int(0.2 * v.physics_rate_hz))
    tw = v.thrust_to_weight
    if name == "px4-sih":
        assert tw == pytest.approx(4 * SIH_T_MAX_N / (SIH_MASS_KG * v.gravity_m_s2), rel=1e-6)
    else:
        assert tw == pytest.approx(AP_G_PER_UNIT_THRUST_MEASURED, rel=0.05)
    # the motor lag delays the climb; v(0.2 s) of a lagged step: a (t - tau (1 - exp(-t / tau)))
    t, tau = 0.2, v.motor_tau_up_s
    expected = 0.1 * tw * v.gravity_m_s2 * (t - tau * (1 - math.exp(-t / tau)))
    assert s[0, S.VEL][2] == pytest.approx(expected, rel=0.05)


def _px4_accel_per_unit_torque(v) -> tuple[float, float]:
    """rad/s^2 per unit of PX4's normalised torque through the SIH model (roll, yaw)."""
    roll = 4 * PX4_X_ROLL_SHARE * SIH_L_ROLL_M * SIH_T_MAX_N / SIH_IXX
    yaw = 4 * 1.0 * SIH_Q_MAX_N_M / SIH_IZZ
    return roll, yaw


def _ardupilot_accel_per_unit_output(v) -> tuple[float, float]:
    """rad/s^2 per unit of ArduCopter's rate-controller output on the + frame (roll, yaw)."""
    t_max = v.max_rotor_thrust_n
    roll = 2 * AP_MIX_FACTOR * t_max * AP_DIAGONAL_SIZE_M / v.inertia_kg_m2[0]
    yaw = 4 * AP_MIX_FACTOR * t_max * v.yaw_torque_per_thrust_m / v.inertia_kg_m2[2]
    return roll, yaw


@pytest.mark.parametrize(
    "name, to_accel, roll_pid, yaw_pid",
    [
        ("px4-sih", _px4_accel_per_unit_torque, PX4_ROLLRATE_PID, PX4_YAWRATE_PID),
        ("ardupilot-quad", _ardupilot_accel_per_unit_output, AP_RATE_RLL_PID, AP_RATE_YAW_PID),
    ],
)
def test_rate_gains_are_the_autopilots_converted(name, to_accel, roll_pid, yaw_pid):
    v = load_vehicle(name)
    rc = v.rate_controller
    roll_gain, yaw_gain = to_accel(v)
    for axis, (p, i, d), g in ((0, roll_pid, roll_gain), (1, roll_pid, roll_gain), (2, yaw_pid, yaw_gain)):
        assert rc.p_per_s[axis] == pytest.approx(p * g, rel=2e-3)
        assert rc.i_per_s2[axis] == pytest.approx(i * g, rel=2e-3)
        if name == "ardupilot-quad" and axis == 2:
            assert d == 0.0 and rc.d[axis] == AP_YAW_D_STANDIN
        else:
            assert rc.d[axis] == pytest.approx(d * g, rel=2e-3, abs=1e-9)


def _rate_step(v, axis: int, amplitude_rad_s: float, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Body rate (FLU, axis) after each physics step of a rate-command step from hover."""
    cmd = np.array([[v.hover_collective_thrust, 0.0, 0.0, 0.0]])
    cmd[0, 1 + axis] = amplitude_rad_s
    s = dynamics.hover_state(v)
    n = int(round(duration_s * v.physics_rate_hz))
    rates = np.empty(n)
    for k in range(n):
        s = dynamics.step(s, cmd, v, "ctbr")
        rates[k] = s[0, S.RATES][axis]
    return np.arange(1, n + 1) * v.physics_dt_s, rates


def _t63(t: np.ndarray, rate: np.ndarray, amplitude: float) -> float:
    above = np.nonzero(rate / amplitude >= 1 - math.exp(-1))[0]
    assert len(above), "the response never reached 63% of the step"
    return float(t[above[0]])


@pytest.mark.parametrize("name", ["px4-sih", "ardupilot-quad"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_rate_step_is_first_order_with_the_time_constant_the_gains_imply(name, axis):
    """Without the integrator, the rate PID is P on the error and D on the measured angular
    acceleration: (1 + d) dw/dt = P (r - w), a first-order lag of tau = (1 + d) / P, followed
    by the motor lag tau_m. Its 63% rise lies between tau and tau + tau_m, it settles at the
    command and does not overshoot by more than a few percent."""
    v = load_vehicle(name)
    rc = dataclasses.replace(v.rate_controller, i_per_s2=(0.0, 0.0, 0.0))
    v = dataclasses.replace(v, rate_controller=rc)
    tau = (1 + rc.d[axis]) / rc.p_per_s[axis]
    t, rate = _rate_step(v, axis, 0.5, 12 * tau + 10 * v.motor_tau_up_s)
    t63 = _t63(t, rate, 0.5)
    assert tau - v.physics_dt_s <= t63 <= tau + v.motor_tau_up_s + v.physics_dt_s
    assert rate[-1] == pytest.approx(0.5, rel=0.01)
    assert rate.max() <= 0.5 * 1.05


@pytest.mark.parametrize("name", ["px4-sih", "ardupilot-quad"])
def test_roll_rate_step_rises_as_the_real_autopilot_did(name):
    """The full preset (integrator, motor lag) against the measured 63% rise of a 1 rad/s roll
    rate step on the real autopilot (MEASURED_T63_MS, about +-15 ms of timing uncertainty)."""
    v = load_vehicle(name)
    t, rate = _rate_step(v, 0, 1.0, 0.5)
    assert _t63(t, rate, 1.0) * 1e3 == pytest.approx(MEASURED_T63_MS[name], abs=25.0)


def test_ardupilot_yaw_step_is_as_slow_as_the_real_one():
    """The measured 1 rad/s yaw step of ArduCopter (half in 301 ms, held for 0.3 s): the preset,
    with its stand-in yaw D, within 40 ms of it."""
    v = load_vehicle("ardupilot-quad")
    t, rate = _rate_step(v, 2, 1.0, 0.6)
    t50 = float(t[np.nonzero(rate >= 0.5)[0][0]])
    assert t50 * 1e3 == pytest.approx(AP_YAW_T50_MEASURED_MS, abs=40.0)
