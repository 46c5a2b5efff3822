"""The command line: help, vehicles, rollout summary and figure, one-line errors."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from arsquad.sim.vehicle import vehicle_names


def run(*args, check=True, timeout=120):
    p = subprocess.run([sys.executable, "-m", "arsquad.cli", *args], capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        raise AssertionError(f"exit {p.returncode}: {p.stderr}")
    return p


@pytest.mark.parametrize("verb", ["", "vehicles", "rollout"])
def test_help(verb):
    p = run(*([verb] if verb else []), "--help")
    assert "usage: arsquad" in p.stdout


def test_vehicles_lists_presets_with_key_figures():
    rows = json.loads(run("vehicles", "--json").stdout)
    by_name = {r["name"]: r for r in rows}
    assert set(by_name) == set(vehicle_names()) >= {"udacity", "x500", "crazyflie", "px4-sih", "ardupilot-quad"}
    assert by_name["udacity"]["thrust_to_weight"] == pytest.approx(4.96, abs=0.01)
    assert by_name["crazyflie"]["thrust_to_weight"] == pytest.approx(2.25, abs=0.01)
    assert by_name["udacity"]["hover_rotor_speed_rad_s"] / (2 * 3.14159265) == pytest.approx(404, abs=1)
    table = run("vehicles").stdout
    assert "x500" in table and "T/W" in table


def test_rollout_hover_json_and_plot(tmp_path):
    png = tmp_path / "flight.png"
    p = run("rollout", "--task", "hover", "--vehicle", "x500", "--control", "motors", "--action", "hover",
            "--duration", "10", "--plot", str(png), "--json")
    s = json.loads(p.stdout)
    assert s["duration_s"] == pytest.approx(10.0) and s["steps"] == 500
    assert s["success"] and not s["crashed"]
    assert s["max_position_error_m"] < 1e-3
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rollout_motors_off_crashes():
    s = json.loads(run("rollout", "--vehicle", "x500", "--action=-1,-1,-1,-1", "--json").stdout)
    assert s["crashed"] and not s["success"] and s["duration_s"] < 2.0


@pytest.mark.parametrize(
    "args,needle",
    [
        (["rollout", "--vehicle", "nosuch"], "no such vehicle"),
        (["rollout", "--action", "1,2"], "--action"),
        (["rollout", "--duration", "-3"], "runtime_s"),
        (["rollout", "--task", "missing.yaml"], "no such task file"),
        (["fly", "hover-x500-ctbr", "--tilt-lookahead", "-0.1"], "--tilt-lookahead must be >= 0"),
        (["fly", "hover-x500-ctbr", "--heartbeat-timeout", "0"], "--heartbeat-timeout must be > 0"),
    ],
)
def test_errors_are_one_line_without_traceback(args, needle):
    p = run(*args, check=False)
    assert p.returncode == 2
    assert needle in p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_bad_vehicle_file_names_file_and_key(tmp_path):
    bad = tmp_path / "v.yaml"
    src = Path(__file__).resolve().parents[1] / "arsquad" / "configs" / "vehicles" / "x500.yaml"
    bad.write_text(src.read_text().replace("mass_kg: 2.0", "mass_kg: -2.0"))
    p = run("rollout", "--vehicle", str(bad), check=False)
    assert p.returncode == 2 and str(bad) in p.stderr and "mass_kg" in p.stderr


def test_train_eval_plot_round(tmp_path):
    run_dir = tmp_path / "run"
    p = run("train", "hover-x500-motors", "--iterations", "4", "--seed", "3", "--out", str(run_dir), "--quiet")
    assert "4 iterations" in p.stdout and (run_dir / "policy.yaml").exists()
    import yaml

    assert yaml.safe_load((run_dir / "config.yaml").read_text())["seed"] == 3
    s = json.loads(run("eval", str(run_dir / "policy.yaml"), "--episodes", "5", "--json").stdout)
    assert s["episodes"] == 5 and s["vehicle"] == "x500" and s["control"] == "motors"
    for key in ("success_rate", "mean_return", "std_return", "rms_position_error_m", "crashes"):
        assert key in s
    table = run("eval", str(run_dir / "policy.yaml"), "--episodes", "3").stdout
    assert "success_rate" in table
    out = run("plot", str(run_dir)).stdout.split()
    names = {Path(o).name for o in out}
    assert names == {"fig2_rewards.png", "fig3_flight.png", "fig8_trajectory.png"}
    for o in out:
        assert Path(o).read_bytes()[:4] == b"\x89PNG" and Path(o).stat().st_size > 10_000
    # the same folder again is refused; --resume of a finished run changes nothing
    p = run("train", "hover-x500-motors", "--out", str(run_dir), check=False)
    assert p.returncode == 2 and "exists" in p.stderr
    assert run("train", "--resume", str(run_dir), "--quiet").returncode == 0


def test_train_lists_shipped_configs():
    names = run("train", "--list").stdout.split()
    for n in ("hover-x500-motors", "hover-x500-ctbr", "hover-udacity-motors", "hover-crazyflie-motors",
              "takeoff-udacity-motors", "paper-hover-udacity", "paper-takeoff-udacity"):
        assert n in names


@pytest.mark.parametrize(
    "args,needle",
    [
        (["train"], "give a training CONFIG"),
        (["train", "no-such-config"], "no such training config"),
        (["eval", "missing-policy.yaml"], "cannot read"),
        (["plot", "."], "not a run folder"),
        (["train", "--resume", "."], "not a run folder"),
    ],
)
def test_train_eval_errors_are_one_line(args, needle):
    p = run(*args, check=False)
    assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr
