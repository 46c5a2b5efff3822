"""Vehicle presets and the strict vehicle YAML loader (arsquad.sim.vehicle, arsquad.config).

Presets are checked against the published figures (REFERENCE.md section 3) and for physical
consistency; bad files must fail with a one-line ConfigError naming the file and the key.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

import arsquad
from arsquad import config
from arsquad.config import ConfigError
from arsquad.sim.vehicle import VehicleParams, load_vehicle, vehicle_names

PRESET_DIR = Path(arsquad.__file__).parent / "configs" / "vehicles"
PRESETS = ("ardupilot-quad", "crazyflie", "px4-sih", "udacity", "x500")


def test_preset_names():
    assert vehicle_names() == sorted(PRESETS)


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_loads_by_name_and_path(name):
    p = load_vehicle(name)
    assert isinstance(p, VehicleParams) and p.name == name
    assert load_vehicle(PRESET_DIR / f"{name}.yaml") == p
    assert load_vehicle(str(PRESET_DIR / f"{name}.yaml")) == p
    assert load_vehicle(p) is p


@pytest.mark.parametrize("name", PRESETS)
def test_preset_round_trips_through_yaml(name, tmp_path):
    p = load_vehicle(name)
    path = tmp_path / f"{name}_copy.yaml"
    path.write_text(yaml.safe_dump(config.to_dict(p)))
    assert load_vehicle(path) == p


def test_presets_match_published_figures():
    # REFERENCE.md section 3
    u, c, x = load_vehicle("udacity"), load_vehicle("crazyflie"), load_vehicle("x500")
    # udacity: 0.958 kg uniform box 0.51 x 0.51 x 0.235 m, hover ~404 rev/s, T/W ~5
    a, b, h = 0.51, 0.51, 0.235
    assert u.mass_kg == 0.958
    np.testing.assert_allclose(
        u.inertia_kg_m2, [u.mass_kg / 12 * (b**2 + h**2), u.mass_kg / 12 * (a**2 + h**2), u.mass_kg / 12 * (a**2 + b**2)], rtol=1e-4
    )  # the file rounds to 5 significant figures
    np.testing.assert_allclose(u.drag_area_flu_m2, [b * h, a * h, a * b], rtol=1e-4)
    assert u.max_rotor_speed_rad_s / (2 * math.pi) == pytest.approx(900.0, rel=1e-6)
    assert u.hover_rotor_speed_rad_s / (2 * math.pi) == pytest.approx(404.0, abs=0.5)
    assert u.thrust_to_weight == pytest.approx(4.96, abs=0.01)
    # crazyflie: kf 3.16e-10 N/RPM^2, km 7.94e-12 N m/RPM^2, hover 14,468 RPM, max 21,702 RPM
    rpm = 60 / (2 * math.pi)  # RPM per rad/s
    assert c.mass_kg == 0.027
    assert c.thrust_coefficient_n_per_rad_s2 == pytest.approx(3.16e-10 * rpm**2, rel=1e-4)
    assert c.yaw_torque_per_thrust_m == pytest.approx(7.94e-12 / 3.16e-10, rel=1e-4)
    assert c.max_rotor_speed_rad_s * rpm == pytest.approx(21702, rel=1e-4)
    # the published hover speed is rounded from a slightly different g / kf: within 0.1%
    assert c.hover_rotor_speed_rad_s * rpm == pytest.approx(14468, rel=1e-3)
    assert c.thrust_to_weight == pytest.approx(2.25, abs=0.01)
    arms = np.hypot(*np.asarray(c.rotor_positions_flu_m).T)
    np.testing.assert_allclose(arms, 0.0397, rtol=1e-4)
    # x500: 2 kg, rotors at (+-0.174, +-0.174), T = 8.54858e-06 w^2 up to 1000 rad/s
    assert x.mass_kg == 2.0
    assert x.inertia_kg_m2 == (0.02167, 0.02167, 0.04)
    assert sorted(map(tuple, np.abs(x.rotor_positions_flu_m))) == [(0.174, 0.174)] * 4
    assert x.thrust_to_weight == pytest.approx(4 * 8.54858e-06 * 1000.0**2 / (2.0 * 9.81), rel=1e-12)
    assert (x.motor_tau_up_s, x.motor_tau_down_s, x.yaw_torque_per_thrust_m) == (0.0125, 0.025, 0.016)


@pytest.mark.parametrize("name", PRESETS)
def test_derived_values_are_consistent(name):
    p = load_vehicle(name)
    # four rotors at hover speed, static, carry the weight
    assert 4 * p.static_thrust_coefficient_n_per_rad_s2 * p.hover_rotor_speed_rad_s**2 == pytest.approx(p.weight_n, rel=1e-12)
    assert p.hover_motor_command * p.max_rotor_speed_rad_s == pytest.approx(p.hover_rotor_speed_rad_s, rel=1e-12)
    assert p.hover_collective_thrust * p.thrust_to_weight == pytest.approx(1.0, rel=1e-12)
    # thrust ~ w^2, so the hover command is sqrt(1 / TW) of full speed
    assert p.hover_motor_command == pytest.approx(1 / math.sqrt(p.thrust_to_weight), rel=1e-12)
    # the allocation matrix is r x F and the reaction torque, rotor by rotor
    A = p.allocation_matrix
    for i, ((x, y), spin) in enumerate(zip(p.rotor_positions_flu_m, p.rotor_spin)):
        tau = np.cross([x, y, 0.0], [0.0, 0.0, 1.0])
        np.testing.assert_allclose(A[:, i], [1.0, tau[0], tau[1], -spin * p.yaw_torque_per_thrust_m], atol=1e-15)
    np.testing.assert_allclose(p.mixer_matrix @ A, np.eye(4), atol=1e-9)
    # equal thrusts give no torque: spins cancel and rotors are centred
    np.testing.assert_allclose(A @ np.ones(4), [4.0, 0.0, 0.0, 0.0], atol=1e-12)
    # the packed kernel array is recomputed for a replaced instance (cached per instance)
    import dataclasses

    from arsquad.sim.layout import P

    heavier = dataclasses.replace(p, mass_kg=p.mass_kg * 1.1)
    assert heavier.kernel_array[P.MASS] == pytest.approx(p.mass_kg * 1.1)
    assert p.kernel_array[P.MASS] == p.mass_kg


# ---- bad files ----------------------------------------------------------------------------------
def preset_dict(name="x500"):
    return yaml.safe_load((PRESET_DIR / f"{name}.yaml").read_text())


def write(tmp_path, data, name="bad.yaml"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def assert_one_line_error(exc_info, *fragments):
    msg = str(exc_info.value)
    assert "\n" not in msg, msg
    for f in fragments:
        assert str(f) in msg, f"{f!r} not in {msg!r}"


def _modified(change):
    d = preset_dict()
    change(d)
    return d


BAD_FILES = {
    # case: (how to change the x500 dict, key that the message must name)
    "unknown_key": (lambda d: d.update(mass_lb=4.4), "mass_lb"),
    "missing_key": (lambda d: d.pop("mass_kg"), "mass_kg"),
    "wrong_type": (lambda d: d.update(mass_kg="heavy"), "mass_kg"),
    "bool_for_number": (lambda d: d.update(mass_kg=True), "mass_kg"),
    "zero_mass": (lambda d: d.update(mass_kg=0), "mass_kg"),
    "negative_inertia": (lambda d: d.update(inertia_kg_m2=[0.02, -0.02, 0.04]), "inertia_kg_m2"),
    "impossible_inertia": (lambda d: d.update(inertia_kg_m2=[0.01, 0.01, 0.04]), "inertia_kg_m2"),
    "short_vector": (lambda d: d.update(inertia_kg_m2=[0.02, 0.02]), "inertia_kg_m2"),
    # 500 rad/s: thrust-to-weight 1.74 / 4 = 0.44 < 1
    "cannot_lift_off": (lambda d: d.update(max_rotor_speed_rad_s=500.0), "max_rotor_speed_rad_s"),
    "spin_not_cancelling": (lambda d: d.update(rotor_spin=[1, 1, 1, -1]), "rotor_spin"),
    "spin_not_unit": (lambda d: d.update(rotor_spin=[2, -2, 1, -1]), "rotor_spin"),
    "three_rotors": (lambda d: d.update(rotor_positions_flu_m=d["rotor_positions_flu_m"][:3]), "rotor_positions_flu_m"),
    "off_centre_rotors": (lambda d: d.update(rotor_positions_flu_m=[[x + 0.05, y] for x, y in d["rotor_positions_flu_m"]]), "rotor_positions_flu_m"),
    "unknown_thrust_model": (lambda d: d.update(thrust_model="cubic"), "thrust_model"),
    "nested_unknown_key": (lambda d: d["rate_controller"].update(p_gain=1.0), "rate_controller.p_gain"),
    "nested_negative_gain": (lambda d: d["rate_controller"].update(p_per_s=[25.0, -25.0, 12.0]), "rate_controller.p_per_s"),
    "infinite_value": (lambda d: d.update(gravity_m_s2=float("inf")), "gravity_m_s2"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_vehicle_file_names_file_and_key(tmp_path, case):
    change, key = BAD_FILES[case]
    path = write(tmp_path, _modified(change), f"{case}.yaml")
    with pytest.raises(ConfigError) as exc_info:
        load_vehicle(path)
    assert_one_line_error(exc_info, path, key)


def test_error_names_a_file_whose_path_contains_a_colon(tmp_path):
    # run folders named by ISO timestamp ("runs/2024-05-01T12:30:00/") are common; the message
    # must still carry the whole path and the key, formatted "<path>: <key>: ..."
    folder = tmp_path / "2024-05-01T12:30:00"
    folder.mkdir()
    for change, key in (BAD_FILES["zero_mass"], BAD_FILES["wrong_type"]):
        path = write(folder, _modified(change), "vehicle.yaml")
        with pytest.raises(ConfigError) as exc_info:
            load_vehicle(path)
        assert_one_line_error(exc_info, f"{path}: {key}:")


def test_invalid_yaml(tmp_path):
    text = (PRESET_DIR / "x500.yaml").read_text().replace("mass_kg: 2.0", "mass_kg: [2.0")
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc_info:
        load_vehicle(path)
    assert_one_line_error(exc_info, path, "YAML", "line")


def test_not_a_mapping(tmp_path):
    path = write(tmp_path, "- 1\n- 2\n")
    with pytest.raises(ConfigError) as exc_info:
        load_vehicle(path)
    assert_one_line_error(exc_info, path, "mapping")


def test_nonexistent_path(tmp_path):
    path = tmp_path / "nowhere" / "x500.yaml"
    with pytest.raises(ConfigError) as exc_info:
        load_vehicle(path)
    assert_one_line_error(exc_info, path)


def test_unknown_preset_name():
    with pytest.raises(ConfigError) as exc_info:
        load_vehicle("x600")
    assert_one_line_error(exc_info, "x600", *PRESETS)  # and it lists the shipped ones


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)
