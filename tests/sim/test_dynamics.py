"""Physics of arsquad.sim.dynamics.step: each test compares the simulator with a law of mechanics
or a closed-form solution, for the shipped vehicles (udacity, x500, crazyflie).

World ENU (z up), body FLU, quaternions wxyz body->world. Tolerances are stated next to each
assertion with the reason for their size (most were measured, then given a margin).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from arsquad.sim import dynamics, frames
from arsquad.sim.dynamics import hover_state, make_state, step
from arsquad.sim.layout import S
from arsquad.sim.vehicle import load_vehicle

VEHICLES = ("udacity", "x500", "crazyflie")


@pytest.fixture(scope="module", params=VEHICLES)
def vehicle(request):
    return load_vehicle(request.param)


@pytest.fixture(scope="module")
def x500():
    return load_vehicle("x500")


def no_drag(params):
    return dataclasses.replace(params, drag_coefficient=0.0)


def steps_for(duration_s: float, dt_s: float) -> int:
    n = round(duration_s / dt_s)
    assert abs(n * dt_s - duration_s) < 1e-9, "duration must be a whole number of physics steps"
    return n


def quat_angle_rad(q1, q2) -> float:
    """Angle of the rotation taking attitude q1 to q2 (q and -q are the same attitude)."""
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(q1, q2)))))


def rotor_torque_flu(params, rotor_thrusts_n) -> np.ndarray:
    """Body torque of the rotors from first principles: sum of r x F plus the reaction torque
    (a counter-clockwise rotor, spin +1, pushes the body clockwise: -z)."""
    tau = np.zeros(3)
    for (x, y), spin, t in zip(params.rotor_positions_flu_m, params.rotor_spin, rotor_thrusts_n):
        tau += np.cross([x, y, 0.0], [0.0, 0.0, t])
        tau[2] -= spin * params.yaw_torque_per_thrust_m * t
    return tau


# ---- hover ------------------------------------------------------------------------------------
@pytest.mark.parametrize("control", ["motors", "ctbr"])
def test_hover_holds_for_10_s(vehicle, control):
    p = vehicle
    s0 = hover_state(p, position_enu_m=(1.0, -2.0, 10.0))
    if control == "motors":
        cmd = np.full((1, 4), p.hover_motor_command)
    else:
        cmd = np.array([[p.hover_collective_thrust, 0.0, 0.0, 0.0]])
    s = step(s0, cmd, p, control, n_steps=steps_for(10.0, p.physics_dt_s))
    # Thrust equals weight up to rounding (~1e-16 relative): the drift over 10 s is ~1e-13 m,
    # so 1 mm and 1e-6 m/s are loose bounds that still catch any real imbalance (a 1e-6
    # relative thrust error alone would move it 0.5 mm).
    np.testing.assert_allclose(s[0, S.POS], s0[0, S.POS], atol=1e-3)
    np.testing.assert_allclose(s[0, S.VEL], 0.0, atol=1e-6)
    np.testing.assert_allclose(s[0, S.RATES], 0.0, atol=1e-9)
    assert quat_angle_rad(s[0, S.QUAT], s0[0, S.QUAT]) < 1e-9
    np.testing.assert_allclose(s[0, S.ROTORS], p.hover_rotor_speed_rad_s, rtol=1e-9)
    assert s[0, S.CRASHED] == 0.0


# ---- free fall --------------------------------------------------------------------------------
def test_free_fall_is_exact_parabola(vehicle):
    p = no_drag(vehicle)
    z0 = 100.0
    s = make_state(1, position_enu_m=(3.0, 4.0, z0))
    cmd = np.zeros((1, 4))
    n = steps_for(0.5, p.physics_dt_s)
    t = 0.0
    for _ in range(8):  # to 4 s, z about 21.5 m: clear of the ground
        s = step(s, cmd, p, "motors", n_steps=n)
        t += n * p.physics_dt_s
        # RK4 integrates a quadratic z(t) exactly; only rounding remains (measured ~1e-14)
        assert s[0, 2] == pytest.approx(z0 - 0.5 * p.gravity_m_s2 * t**2, rel=1e-9)
        assert s[0, 5] == pytest.approx(-p.gravity_m_s2 * t, rel=1e-9)
        np.testing.assert_array_equal(s[0, 0:2], [3.0, 4.0])
        np.testing.assert_array_equal(s[0, 3:5], [0.0, 0.0])
        np.testing.assert_array_equal(s[0, S.ROTORS], 0.0)


def _spin_down_errors(p, dt_s):
    """Max |z - z_exact|, |vz - vz_exact| and |w - w_exact| over a 3 s fall from hover speed with
    the motors commanded to 0: w(t) = w0 exp(-t/tau_down), thrust 4 k w^2 = 4 k w0^2 exp(-2t/tau),
    integrated twice:
    z(t) = z0 - g t^2/2 + (4 k w0^2 / m) [(tau/2) t - (tau/2)^2 (1 - exp(-2t/tau))]."""
    tau = p.motor_tau_down_s
    k = p.thrust_coefficient_n_per_rad_s2
    w0 = p.hover_rotor_speed_rad_s
    g, m, z0 = p.gravity_m_s2, p.mass_kg, 100.0
    a_thrust = 4 * k * w0**2 / m  # = g at hover speed
    s = hover_state(p, position_enu_m=(0.0, 0.0, z0))
    n = steps_for(0.02, dt_s)
    err = np.zeros(3)
    for i in range(1, 151):
        s = step(s, np.zeros((1, 4)), p, "motors", dt_s=dt_s, n_steps=n)
        t = 0.02 * i
        e = math.exp(-2 * t / tau)
        z = z0 - g * t**2 / 2 + a_thrust * ((tau / 2) * t - (tau / 2) ** 2 * (1 - e))
        vz = -g * t + a_thrust * (tau / 2) * (1 - e)
        w = w0 * math.exp(-t / tau)
        err = np.maximum(err, [abs(s[0, 2] - z), abs(s[0, 5] - vz), np.abs(s[0, S.ROTORS] - w).max()])
    # the spin-down shows: at 3 s the vehicle is g tau t / 2 - g tau^2 / 4 = 0.37 m above a
    # thrustless fall (so a wrong tau, or no lag at all, is a 0.1 m error, not 1e-5)
    assert s[0, 2] - (z0 - g * t**2 / 2) == pytest.approx(g * tau / 2 * t - g * tau**2 / 4, rel=1e-3)
    return err


def test_free_fall_with_motor_spin_down_matches_double_integral(x500):
    p = no_drag(x500)
    assert p.motor_tau_down_s == 0.025
    w0 = p.hover_rotor_speed_rad_s
    # a fixed 2.5 ms step (dt / tau = 0.1) so that this checks the model, whatever the preset's
    # physics rate; the preset rate's accuracy is test_rk4_at_physics_rate_matches_fine_reference
    dt = 0.0025
    err = _spin_down_errors(p, dt)
    # RK4 leaves a velocity error of 2.7e-7 m/s once the thrust has died out, so z drifts to
    # 8.2e-7 m at 3 s (measured). Bounds: 5e-6 m, 2e-6 m/s, 1e-6 w0 on the rotor speed. A wrong
    # tau (or no lag) is a 0.1 m error.
    assert err[0] < 5e-6 and err[1] < 2e-6 and err[2] < 1e-6 * w0
    # ... and that residue is RK4's truncation error, not a model error: halving dt cuts it by
    # 2^4 (measured 17x and 16.5x from 5 ms), to 5e-8 m at 1.25 ms.
    err_coarse = _spin_down_errors(p, 2 * dt)
    err_fine = _spin_down_errors(p, dt / 2)
    assert 12 < err_coarse[0] / err[0] < 22 and 12 < err[0] / err_fine[0] < 22
    assert err_fine[0] < 1e-7


def test_drag_matches_closed_form(x500):
    # Level body, no rotation, rotors off: quadratic drag acts per body axis, F = -D v|v| with
    # D = 0.5 rho C_d A. Horizontal: v(t) = v0 / (1 + D v0 t / m), x = (m / D) ln(1 + D v0 t / m).
    # Vertical: falling to the terminal speed vt = sqrt(m g / D): v = -vt tanh(g t / vt),
    # z = z0 - (vt^2 / g) ln cosh(g t / vt).
    p = x500
    dx = 0.5 * p.air_density_kg_m3 * p.drag_coefficient * p.drag_area_flu_m2[0]
    dz = 0.5 * p.air_density_kg_m3 * p.drag_coefficient * p.drag_area_flu_m2[2]
    m, g = p.mass_kg, p.gravity_m_s2
    vt = math.sqrt(m * g / dz)
    v0, z0 = 10.0, 5000.0
    s = make_state(1, position_enu_m=(0.0, 0.0, z0), velocity_enu_m_s=(v0, 0.0, 0.0))
    n = steps_for(1.0, p.physics_dt_s)
    for i in range(1, 21):
        s = step(s, np.zeros((1, 4)), p, "motors", n_steps=n)
        t = float(i)
        # RK4 at the physics rate (100 Hz) on these smooth solutions: measured relative errors
        # <= 4e-12; 1e-9 still tells a per-axis from a total-speed drag law apart by far
        assert s[0, 3] == pytest.approx(v0 / (1 + dx * v0 * t / m), rel=1e-9)
        assert s[0, 0] == pytest.approx((m / dx) * math.log(1 + dx * v0 * t / m), rel=1e-9)
        assert s[0, 5] == pytest.approx(-vt * math.tanh(g * t / vt), rel=1e-9)
        assert s[0, 2] == pytest.approx(z0 - vt**2 / g * math.log(math.cosh(g * t / vt)), rel=1e-9)
    assert -s[0, 5] == pytest.approx(vt, rel=0.01)  # after 20 s (~8 time constants): terminal


# ---- rigid-body rotation ----------------------------------------------------------------------
def test_torque_free_rotation_conserves_angular_momentum_and_energy(vehicle):
    # Rotors off, no drag: no torque (gravity acts at the centre of mass). The world-frame
    # angular momentum R J w and the kinetic energy w.J w / 2 are constants of the motion; a
    # generic spin about no principal axis exercises the gyroscopic term w x J w fully.
    p = no_drag(vehicle)
    J = np.asarray(p.inertia_kg_m2)
    q0 = frames.quat_from_euler(0.3, -0.5, 1.1)
    z0 = 200.0
    s = make_state(1, position_enu_m=(0.0, 0.0, z0), quaternion_wxyz=q0, body_rates_flu_rad_s=(3.0, -2.0, 5.0))

    def invariants(state):
        w = state[0, S.RATES]
        return frames.quat_to_matrix(state[0, S.QUAT]) @ (J * w), 0.5 * w @ (J * w)

    L0, E0 = invariants(s)
    cmd = np.zeros((1, 4))
    n = steps_for(0.02, p.physics_dt_s)
    w_min, w_max = np.inf, -np.inf
    for i in range(1, 251):  # 5 s
        s = step(s, cmd, p, "motors", n_steps=n)
        L, E = invariants(s)
        # measured worst drift over the 5 s: |dL|/|L| 3e-8 (udacity, 100 Hz), 5e-8 (x500,
        # 100 Hz), 2e-9 (crazyflie, 200 Hz); |dE|/E 1e-8 or less. 1e-6 leaves a 20x margin; a
        # sign error in w x J w or in the quaternion kinematics gives O(1) drift within a second.
        assert np.linalg.norm(L - L0) / np.linalg.norm(L0) < 1e-6
        assert abs(E - E0) / E0 < 1e-6
        assert np.linalg.norm(s[0, S.QUAT]) == pytest.approx(1.0, abs=1e-12)
        w = s[0, S.RATES]
        w_min, w_max = np.minimum(w_min, w), np.maximum(w_max, w)
        # the centre of mass falls freely whatever the rotation (quadratic: RK4-exact)
        t = i * n * p.physics_dt_s
        assert s[0, 2] == pytest.approx(z0 - 0.5 * p.gravity_m_s2 * t**2, rel=1e-9)
        np.testing.assert_allclose(s[0, [0, 1, 3, 4]], 0.0, atol=1e-12)
    # the body rates did change (the test is not vacuous): Euler's equations move them
    assert np.max(w_max - w_min) > 0.5


def test_rotor_torques_match_r_cross_f(vehicle):
    # Initial angular acceleration from a set of unequal rotor speeds equals J^-1 (sum r x F +
    # reaction torques), computed here independently of the simulator's allocation matrix.
    p = no_drag(vehicle)
    rng = np.random.default_rng(7)
    cmd = p.hover_motor_command * (1.0 + rng.uniform(-0.3, 0.3, size=4))
    w = cmd * p.max_rotor_speed_rad_s  # rotors already at their command: no motor transient
    s = make_state(1, position_enu_m=(0.0, 0.0, 10.0), rotor_speeds_rad_s=w)
    dt = 1e-7
    s1 = step(s, cmd[None], p, "motors", dt_s=dt)
    alpha = s1[0, S.RATES] / dt
    thrusts = p.static_thrust_coefficient_n_per_rad_s2 * w**2
    expected = rotor_torque_flu(p, thrusts) / np.asarray(p.inertia_kg_m2)
    # w x J w and the rotation-induced inflow (udacity) are O(alpha dt) = 1e-5 relative at most
    np.testing.assert_allclose(alpha, expected, rtol=1e-4, atol=1e-6 * np.abs(expected).max())
    # vertical acceleration: total thrust / m - g (level body)
    assert s1[0, 5] / dt == pytest.approx(thrusts.sum() / p.mass_kg - p.gravity_m_s2, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("direction", [+1, -1])
def test_yaw_reaction_torque_sign(x500, direction):
    # Speeding up the counter-clockwise rotors (spin +1) and slowing the clockwise ones keeps the
    # thrust about the same; the reaction torque of the CCW rotors turns the body clockwise seen
    # from above: negative z body rate in FLU. The reverse turns it counter-clockwise.
    p = x500
    spin = np.asarray(p.rotor_spin)
    cmd = p.hover_motor_command + direction * 0.05 * spin
    s = hover_state(p, position_enu_m=(0.0, 0.0, 20.0))
    s = step(s, cmd[None], p, "motors", n_steps=steps_for(0.2, p.physics_dt_s))
    r, pch, y = s[0, S.RATES]
    # reaction torque -0.016 (2 T_hi - 2 T_lo) = -0.041 N m, -1.04 rad/s^2: with the motor lag
    # about -0.19 rad/s after 0.2 s (measured); the magnitude is checked exactly in
    # test_rotor_torques_match_r_cross_f, this checks the sign through the motor dynamics
    assert direction * y < -0.05
    # CCW and CW rotors sit on opposite diagonals: no roll or pitch torque (exact by symmetry)
    assert abs(r) < 1e-9 and abs(pch) < 1e-9
    # total thrust: 2k w_hi^2 + 2k w_lo^2 = weight + 4 k (0.05 w_max)^2, a 0.4% surplus: barely climbs
    assert abs(s[0, 5]) < 0.05
    yaw = frames.euler_from_quat(s[0, S.QUAT])[2]
    assert direction * yaw < 0.0


@pytest.mark.parametrize("axis", ["roll", "pitch"])
@pytest.mark.parametrize("direction", [+1, -1])
def test_roll_and_pitch_torque_sign(x500, axis, direction):
    # torque = r x F: a rotor at +y (left) with upward thrust gives +x torque, so raising the left
    # rotors rolls the vehicle right side down (positive x body rate, FLU). A rotor at +x (front)
    # gives -y torque: raising the front rotors pitches the nose up (negative y body rate, FLU).
    p = x500
    xy = np.asarray(p.rotor_positions_flu_m)
    side = np.sign(xy[:, 1]) if axis == "roll" else np.sign(xy[:, 0])
    cmd = p.hover_motor_command + direction * 0.05 * side
    s = hover_state(p, position_enu_m=(0.0, 0.0, 20.0))
    s = step(s, cmd[None], p, "motors", n_steps=steps_for(0.1, p.physics_dt_s))
    rates = s[0, S.RATES]
    R = frames.quat_to_matrix(s[0, S.QUAT])
    if axis == "roll":
        assert direction * rates[0] > 0.5  # measured 1.7 rad/s after 0.1 s
        assert abs(rates[1]) < 1e-9 and abs(rates[2]) < 1e-9
        # the body's right side (-y) points below the horizon for direction +1
        assert direction * (R @ [0.0, -1.0, 0.0])[2] < 0.0
    else:
        assert direction * rates[1] < -0.5
        assert abs(rates[0]) < 1e-9 and abs(rates[2]) < 1e-9
        # the nose (+x) points above the horizon for direction +1
        assert direction * (R @ [1.0, 0.0, 0.0])[2] > 0.0


# ---- thrust-to-weight -------------------------------------------------------------------------
REFERENCE_THRUST_TO_WEIGHT = {"udacity": 4.96, "crazyflie": 2.25, "x500": 1.74}


def test_thrust_to_weight(vehicle):
    p = vehicle
    if p.thrust_model == "quadratic":
        t_max = p.thrust_coefficient_n_per_rad_s2 * p.max_rotor_speed_rad_s**2
    else:  # T = C_T rho n^2 D^4, n in rev/s, static C_T = c0
        n = p.max_rotor_speed_rad_s / (2 * math.pi)
        t_max = p.thrust_ct_polynomial[0] * p.air_density_kg_m3 * n**2 * p.propeller_diameter_m**4
    tw = 4 * t_max / (p.mass_kg * p.gravity_m_s2)
    assert p.thrust_to_weight == pytest.approx(tw, rel=1e-12)
    # REFERENCE.md section 3, quoted to 2-3 significant figures
    assert tw == pytest.approx(REFERENCE_THRUST_TO_WEIGHT[p.name], abs=0.01)


def test_full_throttle_from_hover_accelerates_at_g_times_tw_minus_1(vehicle):
    # instantaneous motors, no drag: the first instant of full throttle gives a = g (TW - 1)
    p = dataclasses.replace(vehicle, motor_tau_up_s=0.0, drag_coefficient=0.0)
    s = hover_state(p)
    dt = 1e-6
    s1 = step(s, np.ones((1, 4)), p, "motors", dt_s=dt)
    np.testing.assert_allclose(s1[0, S.ROTORS], p.max_rotor_speed_rad_s, rtol=1e-15)
    # udacity: the climb speed a dt ~ 4e-5 m/s lowers C_T by ~1e-7 (advance ratio): 1e-6 is safe
    assert s1[0, 5] / dt == pytest.approx(p.gravity_m_s2 * (p.thrust_to_weight - 1), rel=1e-6)
    np.testing.assert_allclose(s1[0, S.RATES], 0.0, atol=1e-12)


def test_advance_ratio_thrust_falls_with_climb_speed():
    # udacity propeller: C_T = max(c0 + c1 J + c2 J^2, 0) with J = V / (n D), V the axial inflow
    # (climb speed for a level body). Descending (V < 0) is clamped to J = 0: static thrust.
    p = dataclasses.replace(load_vehicle("udacity"), drag_coefficient=0.0)
    w = p.hover_rotor_speed_rad_s
    n, d, rho = w / (2 * math.pi), p.propeller_diameter_m, p.air_density_kg_m3
    c0, c1, c2 = p.thrust_ct_polynomial
    cmd = np.full((1, 4), p.hover_motor_command)
    dt = 1e-6
    for vz in (5.0, 15.0, -5.0):
        s = make_state(1, position_enu_m=(0, 0, 50), velocity_enu_m_s=(0, 0, vz), rotor_speeds_rad_s=w)
        s1 = step(s, cmd, p, "motors", dt_s=dt)
        j = max(vz, 0.0) / (n * d)
        thrust = 4 * max(c0 + c1 * j + c2 * j * j, 0.0) * rho * n**2 * d**4
        # in 1 us vz changes by < 1e-5 m/s, J by < 1e-6 relative
        assert (s1[0, 5] - vz) / dt == pytest.approx(thrust / p.mass_kg - p.gravity_m_s2, rel=1e-5, abs=1e-5)
    # sanity of the premise: at 15 m/s climb C_T has fallen by more than a quarter
    j = 15.0 / (n * d)
    assert (c0 + c1 * j + c2 * j * j) / c0 < 0.75


# ---- ground contact ---------------------------------------------------------------------------
def _run_recording(s, cmd, p, duration_s, chunk_s=0.02, control="motors"):
    """States every chunk_s (a whole number of physics steps for every preset)."""
    n = steps_for(chunk_s, p.physics_dt_s)
    out = [s]
    for _ in range(round(duration_s / chunk_s)):
        s = step(s, cmd, p, control, n_steps=n)
        out.append(s)
    return np.concatenate(out)


def test_soft_landing_from_5_cm(vehicle):
    p = vehicle
    roll, pitch, yaw = 0.1, -0.05, 0.7  # a slight tilt: the legs level it on touchdown
    s = make_state(1, position_enu_m=(1.0, 2.0, 0.05), quaternion_wxyz=frames.quat_from_euler(roll, pitch, yaw))
    traj = _run_recording(s, np.zeros((1, 4)), p, 1.0)
    assert np.all(traj[:, 2] >= 0.0)  # exactly: never below the ground
    assert np.all(traj[:, S.CRASHED] == 0.0)  # touchdown ~1 m/s < crash_speed_m_s (3 m/s)
    end = traj[-1]
    assert end[2] == 0.0
    np.testing.assert_array_equal(end[S.VEL], 0.0)
    np.testing.assert_array_equal(end[S.RATES], 0.0)
    # levelled, heading kept (atan2 round trip: ~1e-16)
    np.testing.assert_allclose(end[S.QUAT], [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)], atol=1e-12)
    # fell (nearly) straight down: per-body-axis drag on the tilted body drifts it by ~6 um
    np.testing.assert_allclose(end[0:2], [1.0, 2.0], atol=1e-4)


def test_hard_landing_from_10_m_crashes_and_freezes(vehicle):
    p = vehicle
    s = make_state(1, position_enu_m=(0.0, 0.0, 10.0))
    traj = _run_recording(s, np.zeros((1, 4)), p, 2.0)
    assert np.all(traj[:, 2] >= 0.0)
    # ~14 m/s at touchdown (11-14 m/s with drag) > crash_speed_m_s
    assert traj[-1, S.CRASHED] == 1.0
    first = int(np.argmax(traj[:, S.CRASHED]))
    assert traj[first - 1, 5] < -p.crash_speed_m_s  # it was falling fast just before
    # latched and frozen: full throttle afterwards neither lifts it nor spins the motors
    after = step(traj[-1:], np.ones((1, 4)), p, "motors", n_steps=50)
    assert after[0, S.CRASHED] == 1.0
    np.testing.assert_array_equal(after[0, S.POS], traj[-1, S.POS])
    np.testing.assert_array_equal(after[0, S.VEL], 0.0)
    np.testing.assert_array_equal(after[0, S.ROTORS], 0.0)


def test_crash_speed_threshold(vehicle):
    # Touching down just under crash_speed_m_s is a landing, just over it a crash. Within one
    # physics step gravity adds at most g dt < 0.1 m/s, so 0.25 m/s either side is unambiguous.
    p = vehicle
    for margin, crashed in ((-0.25, 0.0), (+0.25, 1.0)):
        s = make_state(1, position_enu_m=(0.0, 0.0, 1e-4), velocity_enu_m_s=(0.0, 0.0, -(p.crash_speed_m_s + margin)))
        s = step(s, np.zeros((1, 4)), p, "motors", n_steps=5)
        assert s[0, S.CRASHED] == crashed
        assert s[0, 2] == 0.0


def test_upside_down_touchdown_crashes(vehicle):
    p = vehicle
    s = make_state(1, position_enu_m=(0.0, 0.0, 0.02), quaternion_wxyz=frames.quat_from_euler(math.pi, 0.0, 0.0))
    traj = _run_recording(s, np.zeros((1, 4)), p, 0.5)
    assert np.all(traj[:, 2] >= 0.0)
    assert np.max(-traj[:, 5]) < 1.0  # slow: ~0.6 m/s, far below crash_speed_m_s
    assert traj[-1, S.CRASHED] == 1.0


def test_on_ground_stays_below_weight_and_lifts_off_above(vehicle):
    p = vehicle
    s = make_state(1, position_enu_m=(0.0, 0.0, 0.0), rotor_speeds_rad_s=p.hover_rotor_speed_rad_s)
    # 0.9 x hover speed = 0.81 x weight: stays on the ground, at rest, not crashed
    low = _run_recording(s, np.full((1, 4), 0.9 * p.hover_motor_command), p, 1.0)
    assert np.all(low[:, 2] == 0.0) and np.all(low[:, S.CRASHED] == 0.0)
    np.testing.assert_array_equal(low[-1, S.VEL], 0.0)
    # 1.2 x hover speed = 1.44 x weight: climbs at ~0.44 g (less drag and the udacity's inflow
    # losses), ~2 m after 1 s
    high = _run_recording(s, np.full((1, 4), 1.2 * p.hover_motor_command), p, 1.0)
    assert np.all(high[:, S.CRASHED] == 0.0)
    assert high[-1, 2] > 1.0
    assert high[-1, 5] > 1.0
    assert np.all(np.diff(high[:, 2]) >= 0.0)


# ---- integration accuracy ---------------------------------------------------------------------
N_MANOEUVRES = 16


def test_rk4_at_physics_rate_matches_fine_reference(vehicle):
    # 2 s aggressive manoeuvres at the vehicle's physics rate vs a 0.1 ms reference, the same
    # motor command sequence for both (hover + U(-0.2, 0.2) per rotor, new every 20 ms), 16
    # different sequences flown as one batch. Requirement: within 1 cm and 0.5 degree.
    p = vehicle
    rng = np.random.default_rng(2024)
    commands = p.hover_motor_command + rng.uniform(-0.2, 0.2, size=(100, N_MANOEUVRES, 4))
    assert np.all((commands >= 0) & (commands <= 1))  # no clipping hides the manoeuvre
    start = hover_state(p, n=N_MANOEUVRES, position_enu_m=(0.0, 0.0, 100.0))
    coarse = fine = start
    n_coarse = steps_for(0.02, p.physics_dt_s)
    max_rate = np.zeros(N_MANOEUVRES)
    min_z = np.full(N_MANOEUVRES, np.inf)
    for c in commands:
        coarse = step(coarse, c, p, "motors", n_steps=n_coarse)
        fine = step(fine, c, p, "motors", dt_s=1e-4, n_steps=200)
        max_rate = np.maximum(max_rate, np.abs(fine[:, S.RATES]).max(axis=1))
        min_z = np.minimum(min_z, np.minimum(fine[:, 2], coarse[:, 2]))
    travel = np.linalg.norm(fine[:, S.POS] - start[:, S.POS], axis=1)
    # every one is aggressive (measured: peak body rates 3.8-46 rad/s, 4-19 m travelled) and
    # stays well clear of the ground (a contact would make the comparison meaningless)
    assert np.all(max_rate > 2.0) and np.all(travel > 2.0) and np.median(travel) > 5.0
    assert np.all(min_z > 10.0) and not np.any(fine[:, S.CRASHED]) and not np.any(coarse[:, S.CRASHED])
    pos_err = np.linalg.norm(coarse[:, S.POS] - fine[:, S.POS], axis=1)
    ang_err = np.degrees([quat_angle_rad(a, b) for a, b in zip(coarse[:, S.QUAT], fine[:, S.QUAT])])
    # Measured worst of the 16: udacity (100 Hz) 0.4 mm / 0.008 deg, crazyflie (200 Hz)
    # 0.3 mm / 0.02 deg, x500 (100 Hz) 6.3 mm / 0.14 deg. The x500 is the tight one: at 100 Hz
    # dt / motor_tau_up_s = 0.8 and RK4's one-step error on the motor lag (exp(-0.8)) is 0.5%,
    # which feeds thrust and attitude; at 200 Hz its worst is 0.3 mm.
    assert pos_err.max() < 0.01, f"worst position error {pos_err.max() * 1000:.2f} mm"
    assert ang_err.max() < 0.5, f"worst attitude error {ang_err.max():.3f} deg"


# ---- batching, determinism, purity ------------------------------------------------------------
def _random_batch(p, n, rng):
    s = make_state(
        n,
        position_enu_m=np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(0.0, 30.0, n)]),
        velocity_enu_m_s=rng.uniform(-4, 4, (n, 3)),
        quaternion_wxyz=rng.normal(size=(n, 4)),
        body_rates_flu_rad_s=rng.uniform(-3, 3, (n, 3)),
        rotor_speeds_rad_s=rng.uniform(0.3, 1.0, (n, 4)) * p.max_rotor_speed_rad_s,
    )
    s[:, S.RATE_INT] = rng.uniform(-0.1, 0.1, (n, 3))
    s[: n // 8, 2] = rng.uniform(0.0, 0.05, n // 8)  # some touch the ground during the step
    return s


def _random_commands(p, control, n, rng):
    if control == "motors":
        return rng.uniform(0.0, 1.0, (n, 4))
    return np.column_stack([rng.uniform(0.0, 1.0, n), rng.uniform(-3, 3, (n, 3))])


@pytest.mark.parametrize("control", ["motors", "ctbr"])
@pytest.mark.parametrize("n", [13, 16, 600])  # 13: a partial group of lanes; 600 > 512 runs on the thread pool
def test_batched_equals_looped(vehicle, control, n):
    p = vehicle
    rng = np.random.default_rng(n)
    s = _random_batch(p, n, rng)
    c = _random_commands(p, control, n, rng)
    batched = step(s, c, p, control, n_steps=20)
    looped = np.concatenate([step(s[i : i + 1], c[i : i + 1], p, control, n_steps=20) for i in range(n)])
    # rows side by side in the lanes (the vectorised loops) equal each row alone (their scalar
    # remainder), bit for bit
    np.testing.assert_array_equal(batched, looped)
    if n >= 16:
        assert np.any(batched[:, 2] == 0.0)  # the ground-contact path ran for some rows
    assert np.all(np.any(batched != s, axis=1))  # every row moved


def test_step_is_pure_and_deterministic(vehicle):
    p = vehicle
    rng = np.random.default_rng(3)
    s = _random_batch(p, 32, rng)
    c = _random_commands(p, "ctbr", 32, rng)
    s_copy, c_copy = s.copy(), c.copy()
    a = step(s, c, p, "ctbr", n_steps=10)
    b = step(s, c, p, "ctbr", n_steps=10)
    np.testing.assert_array_equal(s, s_copy)
    np.testing.assert_array_equal(c, c_copy)
    np.testing.assert_array_equal(a, b)
    assert a is not s and not np.shares_memory(a, s)
    # read-only and non-contiguous inputs give the same answer
    s_ro = s.copy()
    s_ro.setflags(write=False)
    c_strided = np.repeat(c, 2, axis=0)[::2]
    assert not c_strided.flags.c_contiguous or c_strided.base is not None
    np.testing.assert_array_equal(step(s_ro, c_strided, p, "ctbr", n_steps=10), a)
    # n steps at once equal n single steps (the command is held either way)
    x = s
    for _ in range(10):
        x = step(x, c, p, "ctbr")
    np.testing.assert_array_equal(x, a)


# ---- ctbr rate tracking -----------------------------------------------------------------------
@pytest.mark.parametrize("axis", [0, 1])
def test_ctbr_tracks_body_rate_setpoint(x500, axis):
    p = x500
    setpoint = np.zeros(3)
    setpoint[axis] = 1.0
    # high up: 2.5 s of rolling at 1 rad/s turns the thrust sideways and it falls ~30 m
    s = hover_state(p, position_enu_m=(0.0, 0.0, 100.0))
    cmd = np.array([[p.hover_collective_thrust, *setpoint]])
    s = step(s, cmd, p, "ctbr", n_steps=steps_for(0.5, p.physics_dt_s))
    rates = s[0, S.RATES]
    # PI + D loop: closed loop (25 s + 50) / (1.1 s^2 + 25 s + 50) has a slow pole at -2.2/s
    # whose residue overshoots ~4% at 0.5 s (measured 1.036): within the required 5%
    assert rates[axis] == pytest.approx(1.0, rel=0.05)
    others = np.delete(rates, axis)
    assert np.all(np.abs(others) < 0.05)  # measured ~1e-15: single-axis spin has no coupling
    # and it settles on the setpoint: the slow mode decays to 0.12 exp(-2.2 t), 0.2% at 2.5 s
    s = step(s, cmd, p, "ctbr", n_steps=steps_for(2.0, p.physics_dt_s))
    assert s[0, S.CRASHED] == 0.0 and s[0, 2] > 10.0
    assert s[0, S.RATES][axis] == pytest.approx(1.0, rel=0.01)


# ---- bad input --------------------------------------------------------------------------------
def test_bad_input_raises_value_error(x500):
    p = x500
    s = hover_state(p, n=2)
    c = np.full((2, 4), p.hover_motor_command)
    with pytest.raises(ValueError, match="state"):
        step(s[0], c[:1], p, "motors")  # 1-D state
    with pytest.raises(ValueError, match="state"):
        step(s[:, :-1], c, p, "motors")  # one column short
    with pytest.raises(ValueError, match="command"):
        step(s, c[:, :3], p, "motors")
    with pytest.raises(ValueError, match="command"):
        step(s, c[:1], p, "motors")  # batch sizes differ
    with pytest.raises(ValueError, match="control"):
        step(s, c, p, "attitude")
    with pytest.raises(ValueError):
        dynamics.control_level_id("Motors")


def test_unknown_control_level_id_raises(x500):
    # step() also takes the kernel's integer ids (0 motors, 1 ctbr); any other id must be
    # rejected like an unknown name, not silently run as some control level
    p = x500
    s = hover_state(p)
    c = np.array([[p.hover_collective_thrust, 1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(step(s, c, p, 1, n_steps=5), step(s, c, p, "ctbr", n_steps=5))
    for bad in (2, -1, 7):
        with pytest.raises(ValueError):
            step(s, c, p, bad)


def test_commands_are_clipped_to_the_actuator_range(vehicle):
    # motor commands beyond [0, 1] saturate at full / zero speed; ctbr thrust beyond [0, 1] too
    p = vehicle
    s = hover_state(p)
    for over, limit in ((1.7, 1.0), (-0.4, 0.0)):
        np.testing.assert_array_equal(
            step(s, np.full((1, 4), over), p, "motors", n_steps=5), step(s, np.full((1, 4), limit), p, "motors", n_steps=5)
        )
        np.testing.assert_array_equal(
            step(s, np.array([[over, 0, 0, 0]]), p, "ctbr", n_steps=5), step(s, np.array([[limit, 0, 0, 0]]), p, "ctbr", n_steps=5)
        )
    # full ctbr collective with zero rates is full speed on every rotor, as in motors mode
    full = step(s, np.array([[1.0, 0.0, 0.0, 0.0]]), p, "ctbr", n_steps=5)
    np.testing.assert_allclose(full, step(s, np.ones((1, 4)), p, "motors", n_steps=5), rtol=1e-12, atol=1e-12)


def test_in_place_stepper_equals_step_bit_for_bit_and_checks_its_state():
    """dynamics.InPlaceStepper (the SITL servers' per-frame call) is step's kernel: the same
    states, step after step, with commands changing between steps, at both control levels."""
    rng = np.random.default_rng(11)
    for name, control in (("x500", "motors"), ("crazyflie", "ctbr")):
        params = load_vehicle(name)
        ref = dynamics.make_state(3, position_enu_m=(0.0, 0.0, 5.0), body_rates_flu_rad_s=(0.3, -0.2, 0.1))
        stepper = dynamics.InPlaceStepper(ref.copy(), params, control)
        for _ in range(50):
            command = rng.uniform(0.0, 1.0, (3, 4)) if control == "motors" else rng.uniform(-0.3, 0.3, (3, 4)) + [0.5, 0, 0, 0]
            ref = dynamics.step(ref, command, params, control, 1.0 / 1200.0, 1)
            stepper.command[:] = command
            stepper.advance(1.0 / 1200.0)
            np.testing.assert_array_equal(stepper.state, ref)
    with pytest.raises(ValueError, match="C-contiguous float64"):
        dynamics.InPlaceStepper(np.zeros((1, S.SIZE), dtype=np.float32), load_vehicle("x500"), "motors")
    with pytest.raises(ValueError, match="unknown control level"):
        dynamics.InPlaceStepper(dynamics.make_state(1), load_vehicle("x500"), "thrust")
