"""Rerun recordings read back: `rerun rrd verify` passes and the logged values are the flight."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun.chunk as rc

from arsquad.sim.frames import euler_from_quat
from arsquad.viz.recording import TIMELINE, Event, save_recording
from arsquad.envs.spec import make_spec
from arsquad.tasks import episode, rollout

RERUN = str(Path(sys.executable).with_name("rerun"))


def read_columns(path: Path) -> dict[str, dict[str, list]]:
    """entity path -> {column name: values} over all chunks (time-ordered)."""
    out: dict[str, dict[str, list]] = {}
    for chunk in rc.RrdReader(str(path)).stream():
        if chunk.entity_path.startswith("/__"):
            continue  # recording properties
        rb: pa.RecordBatch = chunk.to_record_batch()
        cols = out.setdefault(chunk.entity_path, {})
        for name in rb.schema.names:
            col = rb.column(name)
            if pa.types.is_duration(col.type) or pa.types.is_timestamp(col.type):
                col = col.cast(pa.int64())  # nanoseconds
            cols.setdefault(name, []).extend(col.to_pylist())
    return out


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    spec = make_spec("hover", "x500", "motors", True, runtime_s=1.0)
    eps, obs = episode.reset(spec, np.random.default_rng(3), 1)
    rng = np.random.default_rng(0)
    policy = lambda o, idx: np.clip(spec.hover_action + rng.normal(0, 0.05, (len(idx), 4)), -1, 1)
    trace = rollout.rollout(spec, policy, eps, obs, record=(0,)).traces[0]
    path = tmp_path_factory.mktemp("rrd") / "flight.rrd"
    events = [Event(0.0, "armed"), Event(0.5, "mode OFFBOARD"), Event(0.9, "geofence", "WARN")]
    save_recording(path, trace, spec.params, spec.control, spec.task.target_position_enu_m, events)
    return spec, trace, path


def test_rerun_cli_verifies_the_file(flight):
    _, _, path = flight
    p = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr


def test_logged_values_equal_the_flown_trajectory(flight):
    spec, trace, path = flight
    cols = read_columns(path)
    t = np.array(cols["/world/vehicle"][TIMELINE]) * 1e-9
    np.testing.assert_allclose(t, trace.time_s, atol=1e-9)
    pos = np.array([row[0] for row in cols["/world/vehicle"]["Transform3D:translation"]])
    np.testing.assert_allclose(pos, trace.position_enu_m, rtol=0, atol=1e-5)  # float32 in Rerun
    q = np.array([row[0] for row in cols["/world/vehicle"]["Transform3D:quaternion"]])
    np.testing.assert_allclose(q, trace.quaternion_wxyz[:, [1, 2, 3, 0]], atol=1e-6)  # xyzw
    vel = np.array(cols["/velocity_enu_m_s"]["Scalars:scalars"])
    np.testing.assert_allclose(vel, trace.velocity_enu_m_s, atol=1e-12)
    eul = np.array(cols["/euler_deg"]["Scalars:scalars"])
    np.testing.assert_allclose(eul, np.degrees(euler_from_quat(trace.quaternion_wxyz)), atol=1e-9)
    reward = np.array(cols["/reward"]["Scalars:scalars"]).ravel()
    np.testing.assert_allclose(reward, trace.reward[1:], atol=1e-12)  # row 0 has no reward
    cmd = np.array(cols["/rotor_command"]["Scalars:scalars"])
    np.testing.assert_allclose(cmd[1:], (trace.action[1:] + 1) / 2, atol=1e-12)
    texts = [x for x in cols["/events"]["TextLog:text"]]
    assert any("OFFBOARD" in str(x) for x in texts) and any("geofence" in str(x) for x in texts)
    assert "/world/target" in cols and "/world/vehicle/airframe" in cols and "/world/trajectory" in cols


def test_rollout_and_eval_verbs_write_the_same_layout(tmp_path):
    r1 = tmp_path / "rollout.rrd"
    subprocess.run([sys.executable, "-m", "arsquad.cli", "rollout", "--vehicle", "x500", "--duration", "1",
                    "--rrd", str(r1), "--json"], check=True, capture_output=True, timeout=120)  # fmt: skip
    entities = set(read_columns(r1))
    for e in ("/world/vehicle", "/position_enu_m", "/velocity_enu_m_s", "/euler_deg", "/body_rates_flu_rad_s",
              "/rotor_command", "/rotor_speed_rad_s", "/reward", "/world/target"):
        assert e in entities, e
    assert subprocess.run([RERUN, "rrd", "verify", str(r1)], capture_output=True, timeout=60).returncode == 0


def test_view_uses_loopback(tmp_path):
    from arsquad.cli import viewer_command

    cmd = viewer_command("f.rrd")
    assert cmd[1:3] == ["--bind", "127.0.0.1"] and cmd[-1] == "f.rrd"


def test_live_stream_sends_chunks_while_flying_and_loses_nothing(tmp_path, flight):
    """LiveStream only buffers in add(); its thread sends columns every period_s."""
    import time

    import rerun as rr

    from arsquad.viz.recording import LiveStream

    spec, trace, _ = flight
    path = tmp_path / "live.rrd"
    rec = rr.RecordingStream("arsquad-live-test")
    rec.save(str(path))
    live = LiveStream(rec, spec.params, spec.control, spec.task.target_position_enu_m, period_s=0.05)
    for k in range(len(trace)):
        action = None if k == 0 else trace.action[k]
        reward = None if k == 0 else trace.reward[k]
        state = np.zeros(24)
        state[0:3], state[3:6] = trace.position_enu_m[k], trace.velocity_enu_m_s[k]
        state[6:10], state[10:13], state[13:17] = trace.quaternion_wxyz[k], trace.body_rates_flu_rad_s[k], trace.rotor_speeds_rad_s[k]
        live.add(trace.time_s[k], state, action, reward)
        if k % 10 == 0:
            live.event(trace.time_s[k], f"step {k}")
        time.sleep(0.004)  # a control loop's pace: several flushes happen meanwhile
    live.close()
    rec.disconnect()
    chunks = [c for c in rc.RrdReader(str(path)).stream() if c.entity_path == "/world/vehicle" and not c.is_static]
    assert len(chunks) > 1  # sent while flying, not in one piece at the end
    cols = read_columns(path)
    pos = np.array([row[0] for row in cols["/world/vehicle"]["Transform3D:translation"]])
    t = np.array(cols["/world/vehicle"][TIMELINE]) * 1e-9
    order = np.argsort(t, kind="stable")
    np.testing.assert_allclose(pos[order], trace.position_enu_m, atol=1e-5)
    assert len([x for x in cols["/events"]["TextLog:text"] if "step" in str(x)]) == len(range(0, len(trace), 10))


def _eye_controls(path: Path) -> dict[str, np.ndarray]:
    """The 3D view's eye (position, look target, up) from the recording's blueprint store."""
    reader = rc.RrdReader(str(path))
    for chunk in reader.stream(store=reader.blueprints()[0]):
        if chunk.entity_path.endswith("/EyeControls3D"):
            rb = chunk.to_record_batch()
            return {name.split(":")[1]: np.array(rb.column(name).to_pylist()[0][0])
                    for name in rb.schema.names if name.startswith("EyeControls3D:")}  # fmt: skip
    raise AssertionError("no EyeControls3D in the blueprint")


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_default_view_frames_the_flown_path_and_the_target(flight):
    """Opened in the viewer, the 3D view looks at the flight: every point of the path and the
    target lie within 25 degrees of the view axis (the viewer shows more), the eye is above the
    ground and close enough that the vehicle is not a speck."""
    spec, trace, path = flight
    eye = _eye_controls(path)
    axis = eye["look_target"] - eye["position"]
    points = np.vstack([trace.position_enu_m, np.asarray(spec.task.target_position_enu_m)[None]])
    worst = max(_angle_deg(p - eye["position"], axis) for p in points)
    assert worst <= 25.0, f"a point of the flight is {worst:.1f} deg off the view axis"
    assert eye["position"][2] > 0.0 and np.allclose(eye["eye_up"], [0, 0, 1])
    lo, hi = points.min(axis=0), points.max(axis=0)
    assert np.allclose(eye["look_target"], (lo + hi) / 2, atol=1e-4)
    # a short hover barely moves: the vehicle itself must not be a speck (its airframe, tip to
    # tip, subtends at least 4 degrees from the eye)
    span_m = 2 * np.max(np.linalg.norm(np.asarray(spec.params.rotor_positions_flu_m), axis=1))
    assert np.degrees(span_m / np.linalg.norm(axis)) >= 4.0


def test_framing_a_long_climb_keeps_both_ends_in_view():
    """A takeoff from 10 m to 150 m: both ends within the field of view, eye above ground."""
    from arsquad.viz.recording import FIELD_OF_VIEW_RAD, eye_framing

    climb = np.column_stack([np.zeros(50), np.linspace(0, 3, 50), np.linspace(10, 150, 50)])
    eye = eye_framing(climb)
    position, target = np.array(eye.position.as_arrow_array().to_pylist()[0]), np.array(eye.look_target.as_arrow_array().to_pylist()[0])
    half = np.degrees(FIELD_OF_VIEW_RAD) / 2
    for p in (climb[0], climb[-1]):
        assert _angle_deg(p - position, target - position) <= half + 1e-6
    assert position[2] > 0


def test_a_recording_with_no_steps_and_no_target_still_opens(tmp_path):
    """Nothing to frame: the view keeps the viewer's own eye, and the file verifies."""
    spec = make_spec("hover", "x500", "motors", True, runtime_s=1.0)
    eps, obs = episode.reset(spec, np.random.default_rng(3), 1)
    trace = rollout.rollout(spec, lambda o, idx: np.tile(spec.hover_action, (len(idx), 1)), eps, obs, record=(0,)).traces[0]
    empty = trace.__class__(*[a[:0] for a in dataclasses.astuple(trace)])
    path = save_recording(tmp_path / "empty.rrd", empty, spec.params, spec.control)
    p = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
