"""The world the vehicle flies in (`arsquad sim --wind-m-s V --wind-dir-deg D --mass-scale K`):
the same parameter row as a training episode's world (one dynamics), the wind's direction
convention, hover thrust scaling with the mass, PX4's hold leaning into the wind, the summary
(bad values: tests/autopilot/test_links_cli.py, the usage errors)."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from conftest import PYTHON, ROOT, command, free_ports, make_vehicle, run_sim
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import P, S
from arsquad.sim.vehicle import load_vehicle
from arsquad.tasks import core, episode
from arsquad.tasks.config import load_task
from arsquad.tasks.core import WN, W
from arsquad.tasks.episode import EpisodeSpec
from bridge.autopilot.vehicle import wind_from, world_row

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def test_wind_direction_is_where_it_blows_from():
    np.testing.assert_allclose(wind_from(5.0, 0.0), (0.0, -5.0, 0.0), atol=1e-12)  # from the north: blows south
    np.testing.assert_allclose(wind_from(5.0, 90.0), (-5.0, 0.0, 0.0), atol=1e-12)  # from the east: blows west
    np.testing.assert_allclose(wind_from(2.0, 225.0), (np.sqrt(2), np.sqrt(2), 0.0), atol=1e-12)  # from the south-west


def _training_world(speed, heading_enu_rad, mass_factor):
    """A training episode's world (tasks.core.world_from_noise) with exactly this wind and mass:
    its parameter row with the wind as tasks.kernels.wind_row puts it there (no gusts)."""
    task = load_task("hover", domain_randomization={"mass_rel": abs(mass_factor - 1) or 0.1,
                                                    "wind_speed_m_s": (speed, speed)})  # fmt: skip
    v = load_vehicle("x500")
    noise = np.zeros((1, core.INIT_NOISE_SIZE))
    noise[0, WN.MASS] = np.sign(mass_factor - 1)
    noise[0, WN.WIND_DIRECTION] = heading_enu_rad / np.pi
    world = core.world_from_noise(task, v, noise)
    row = world.params[0].copy()
    row[P.WIND] = world.world[0, W.WIND_MEAN0 : W.WIND_MEAN0 + 3]
    return task, row, world


def test_world_row_is_the_training_episodes_row():
    v = load_vehicle("x500")
    wind = wind_from(4.0, 30.0)
    heading = np.arctan2(wind[1], wind[0])
    _, row, _ = _training_world(4.0, heading, 1.2)
    np.testing.assert_allclose(world_row(v, 1.2, wind), row, rtol=0, atol=1e-12)
    assert world_row(v, 1.2, wind)[P.MASS] == pytest.approx(1.2 * v.mass_kg)
    np.testing.assert_array_equal(world_row(v), v.kernel_array)  # the nominal world: the vehicle's own row


def test_vehicle_in_wind_drifts_as_the_training_episode_does():
    """The same start, the same rotor command held: the vehicle's physics (its world row) and a
    training episode in the same world (tasks.episode.step, the step-by-step path) agree."""
    v = load_vehicle("x500")
    wind = wind_from(6.0, 0.0)  # from the north
    task, _, world = _training_world(6.0, np.arctan2(wind[1], wind[0]), 0.8)
    spec = EpisodeSpec(v, task, "motors")
    s0 = dynamics.hover_state(v, position_enu_m=(0.0, 0.0, 10.0))
    eps, _ = episode.start(spec, s0.copy(), np.zeros(1, dtype=np.int64), world)
    veh = make_vehicle(initial_state=s0[0], wind_enu_m_s=wind, mass_scale=0.8)
    veh.level, veh.command = "motors", spec.hover_command[0].copy()
    for _ in range(100):  # 2 s of 50 Hz control periods
        eps = episode.step(spec, eps, spec.hover_action[None]).episodes
        veh._physics(veh.steps_per_control)
    np.testing.assert_allclose(veh.state, eps.state[0], rtol=0, atol=1e-9)
    assert veh.state[S.POS][1] < -0.02  # it drifted south, with the wind
    assert veh.state[S.POS][2] > 10.5  # and climbed: 0.8 of the mass on the nominal hover thrust
    # a vehicle in still air with the nominal mass stays where it was
    still = make_vehicle(initial_state=s0[0])
    still.level, still.command = "motors", spec.hover_command[0].copy()
    for _ in range(100):
        still._physics(still.steps_per_control)
    assert np.linalg.norm(still.state[S.POS] - (0, 0, 10)) < 1e-3


def _hold(**config):
    v = load_vehicle("x500")
    veh = make_vehicle(initial_state=dynamics.hover_state(v, position_enu_m=(0.0, 0.0, 10.0))[0], **config)
    assert command(veh, ARM, 1)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert run_sim(veh, 12.0)
    return veh


def test_mass_scale_changes_the_hover_thrust_of_px4s_hold():
    nominal, heavy = _hold(), _hold(mass_scale=1.2)
    for veh in (nominal, heavy):
        assert abs(veh.state[S.POS][2] - 10.0) < 0.3 and np.linalg.norm(veh.state[S.VEL]) < 0.05
    thrust = [float(np.sum(veh.state[S.ROTORS] ** 2)) for veh in (nominal, heavy)]  # thrust ~ w^2 at rest
    assert thrust[1] / thrust[0] == pytest.approx(1.2, rel=0.02)


def test_px4s_hold_leans_into_the_wind():
    veh = _hold(wind_enu_m_s=wind_from(6.0, 90.0))  # from the east: the air moves west
    assert abs(veh.state[S.POS][0]) < 0.5 and np.linalg.norm(veh.state[S.VEL]) < 0.1  # held its place
    # leaning east, against the drag: the thrust axis (body up) tilted towards +x (ENU east)
    up = frames.quat_rotate(veh.state[S.QUAT], np.array([0.0, 0.0, 1.0]))
    assert up[0] > 0.003 and abs(up[1]) < 0.5 * up[0], up


def test_the_world_is_in_the_start_line_and_the_summary():
    port = free_ports(1)
    p = subprocess.run([PYTHON, "-m", "bridge.autopilot.cli", "--mavlink", f"udpout:127.0.0.1:{port}", "--duration", "1",
                        "--wind-m-s", "3", "--wind-dir-deg", "270", "--mass-scale", "1.1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 0, p.stderr
    start, summary = [line for line in p.stdout.splitlines() if line.startswith("arsquad sim: sysid 1")]
    for line in (start, summary):
        assert "world: wind 3 m/s from 270 deg, mass x1.1" in line, line
