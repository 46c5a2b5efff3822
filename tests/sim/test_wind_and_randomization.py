"""Per-row vehicle parameters in the one dynamics function: wind acts through the body drag on
airspeed (velocity - wind), a heavier vehicle or weaker rotors need more thrust to hover, and
the default rows (still air, nominal vehicle) change nothing."""

import numpy as np
import pytest

from arsquad.sim import dynamics
from arsquad.sim.layout import P, S
from arsquad.sim.vehicle import load_vehicle


def _rows(params, n, **changes):
    rows = np.repeat(params.kernel_array[None], n, axis=0)
    for key, value in changes.items():
        rows[:, getattr(P, key)] = value
    return rows


def _hover(params, n, velocity=(0.0, 0.0, 0.0)):
    s = dynamics.hover_state(params, n)
    s[:, S.VEL] = velocity
    return s


def test_default_rows_equal_the_shared_parameters_bit_for_bit():
    params = load_vehicle("x500")
    rng = np.random.default_rng(3)
    s = _hover(params, 5, velocity=rng.normal(0, 2, (5, 3)))
    s[:, S.RATES] = rng.normal(0, 0.5, (5, 3))
    cmd = rng.uniform(0.3, 0.8, (5, 4))
    for control in ("motors", "ctbr"):
        shared = dynamics.step(s, cmd, params, control, n_steps=50)
        rows = dynamics.step(s, cmd, params, control, n_steps=50, param_rows=_rows(params, 5))
        np.testing.assert_array_equal(rows, shared)


@pytest.mark.parametrize("wind", [(3.0, 0.0, 0.0), (-2.0, 4.0, 0.0), (1.0, 1.0, -0.5)])
def test_a_vehicle_drifting_with_the_wind_feels_no_drag(wind):
    params = load_vehicle("x500")
    hover_cmd = np.full((1, 4), params.hover_motor_command)
    s = _hover(params, 1, velocity=wind)
    drifting = dynamics.step(s, hover_cmd, params, "motors", n_steps=250, param_rows=_rows(params, 1, WIND=wind))
    # no airspeed, no drag: the velocity is kept exactly (hover thrust balances the weight)
    np.testing.assert_allclose(drifting[0, S.VEL], wind, atol=1e-9)
    np.testing.assert_allclose(drifting[0, S.POS], s[0, S.POS] + np.asarray(wind) * 250 * params.physics_dt_s, atol=1e-8)
    # the same velocity in still air is braked by the drag: the test can tell the two apart
    still = dynamics.step(s, hover_cmd, params, "motors", n_steps=250)
    assert np.linalg.norm(still[0, S.VEL]) < 0.995 * np.linalg.norm(wind)


def test_wind_pushes_a_vehicle_at_rest_like_the_opposite_velocity_in_still_air():
    params = load_vehicle("x500")
    hover_cmd = np.full((1, 4), params.hover_motor_command)
    wind = np.array([4.0, 0.0, 0.0])
    at_rest = dynamics.step(_hover(params, 1), hover_cmd, params, "motors", param_rows=_rows(params, 1, WIND=wind))
    moving = dynamics.step(_hover(params, 1, velocity=-wind), hover_cmd, params, "motors")
    # the same drag force: the same velocity change over one step
    np.testing.assert_allclose(at_rest[0, S.VEL], moving[0, S.VEL] + wind, rtol=0, atol=1e-12)
    drag_x = params.kernel_array[P.DRAG][0]
    accel = drag_x * 16.0 / params.mass_kg  # 0.5 rho C_d A v^2 / m, downwind
    assert at_rest[0, S.VEL][0] == pytest.approx(accel * params.physics_dt_s, rel=1e-3)  # less as it speeds up


@pytest.mark.parametrize("factor", [0.8, 1.0, 1.2])
def test_mass_scaling_changes_the_hover_thrust_as_expected(factor):
    params = load_vehicle("x500")
    dt = params.physics_dt_s
    rows = _rows(params, 2, MASS=params.mass_kg * factor)
    s = _hover(params, 2)
    nominal = params.hover_motor_command
    # row 0: the nominal hover command, row 1: thrust scaled by the mass (rotor speed by sqrt)
    cmd = np.array([[nominal] * 4, [nominal * np.sqrt(factor)] * 4])
    s[1, S.ROTORS] = params.hover_rotor_speed_rad_s * np.sqrt(factor)
    out = dynamics.step(s, cmd, params, "motors", n_steps=1, param_rows=rows)
    g = params.gravity_m_s2
    # a_z = (T - m' g) / m' with T = m g: g (1 / factor - 1); the scaled command hovers
    assert out[0, S.VEL][2] / dt == pytest.approx(g * (1.0 / factor - 1.0), abs=1e-5)  # z drag within the step
    assert out[1, S.VEL][2] / dt == pytest.approx(0.0, abs=1e-9)
    assert factor == 1.0 or abs(out[0, S.VEL][2] / dt) > 1.0


def test_thrust_scale_weakens_the_rotors_but_not_the_mixer():
    params = load_vehicle("x500")
    dt = params.physics_dt_s
    rows = _rows(params, 1, THRUST_SCALE=0.9)
    hover_cmd = np.full((1, 4), params.hover_motor_command)
    out = dynamics.step(_hover(params, 1), hover_cmd, params, "motors", param_rows=rows)
    assert out[0, S.VEL][2] / dt == pytest.approx(-0.1 * params.gravity_m_s2, abs=1e-5)
    # ctbr: the mixer still assumes the nominal rotors, so the hover collective falls short too
    ctbr = np.array([[params.hover_collective_thrust, 0.0, 0.0, 0.0]])
    out = dynamics.step(_hover(params, 1), ctbr, params, "ctbr", n_steps=20, param_rows=rows)
    assert out[0, S.VEL][2] / (20 * dt) == pytest.approx(-0.1 * params.gravity_m_s2, rel=0.02)


def test_bad_param_rows_are_a_value_error():
    params = load_vehicle("x500")
    with pytest.raises(ValueError, match="param_rows must have shape"):
        dynamics.step(_hover(params, 2), np.zeros((2, 4)), params, "motors", param_rows=np.zeros((1, P.SIZE)))
