"""Rerun recordings of flights, pure-sim and MAVLink alike: one layout, sent in columns.

Timeline `sim_time` (a duration, seconds). Entity paths (fixed):
  world/vehicle            Transform3D per step (ENU translation, body FLU -> ENU quaternion)
  world/vehicle/airframe   the quadcopter's arms and rotors (static, from the vehicle file)
  world/trajectory         the flown path;  world/target: the task's target point
  position_enu_m, velocity_enu_m_s, euler_deg, body_rates_flu_rad_s   time series (3 each)
  rotor_command            each rotor's command in [0, 1] (motors: the action; ctbr: the
                           speed the rotor ran at over its maximum)
  rotor_speed_rad_s        each rotor's speed;  reward: the shared task reward per step
  events                   text log: mode changes, arming, safety trips
A default blueprint puts the 3D view beside the time series, its eye framing the flown path and
the target (a live stream, whose path is not known yet, frames the target and the vehicle's
neighbourhood).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from arsquad.sim import frames
from arsquad.sim.control import ACTION_NAMES
from arsquad.sim.vehicle import VehicleParams
from arsquad.tasks.trace import Trace

TIMELINE = "sim_time"
SERIES = {
    "position_enu_m": ("x", "y", "z"),
    "velocity_enu_m_s": ("vx", "vy", "vz"),
    "euler_deg": ("roll", "pitch", "yaw"),
    "body_rates_flu_rad_s": ("p", "q", "r"),
    "rotor_command": ("rotor 0", "rotor 1", "rotor 2", "rotor 3"),
    "rotor_speed_rad_s": ("rotor 0", "rotor 1", "rotor 2", "rotor 3"),
}


@dataclass(frozen=True)
class Event:
    time_s: float
    text: str
    level: str = "INFO"  # rerun TextLog levels: TRACE, DEBUG, INFO, WARN, ERROR, CRITICAL


def series(trace: Trace, params: VehicleParams, control: str) -> dict[str, np.ndarray]:
    """The per-step arrays of the recording layout, from a trace (pure: tested directly)."""
    rotor_command = trace.rotor_speeds_rad_s / params.max_rotor_speed_rad_s
    if control == "motors":
        # the commanded fraction of max rotor speed: (a + 1) / 2; row 0 (no action yet) keeps
        # the speed the rotors start at
        commanded = (np.clip(trace.action, -1, 1) + 1) / 2
        rotor_command = np.where(np.isnan(commanded), rotor_command, commanded)
    return {
        "position_enu_m": trace.position_enu_m,
        "velocity_enu_m_s": trace.velocity_enu_m_s,
        "euler_deg": np.degrees(frames.euler_from_quat(trace.quaternion_wxyz)),
        "body_rates_flu_rad_s": trace.body_rates_flu_rad_s,
        "rotor_command": rotor_command,
        "rotor_speed_rad_s": trace.rotor_speeds_rad_s,
    }


FIELD_OF_VIEW_RAD = np.radians(45.0)  # narrower than the viewer's vertical field of view: a margin
EYE_DIRECTION_ENU = np.array([-0.55, -0.75, 0.37])  # from south-west, a little above
MIN_FRAME_RADIUS_M = 2.0
LIVE_FRAME_RADIUS_M = 4.0


def eye_framing(points_enu_m: np.ndarray, min_radius_m: float = MIN_FRAME_RADIUS_M) -> rrb.EyeControls3D:
    """An orbital eye that sees all the points (the flown path, the target): it looks at the centre
    of their bounding box from far enough that a sphere around the box fills the field of view."""
    points = np.asarray(points_enu_m, dtype=float).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, min_radius_m)
    direction = EYE_DIRECTION_ENU / np.linalg.norm(EYE_DIRECTION_ENU)
    eye = centre + direction * radius / np.sin(FIELD_OF_VIEW_RAD / 2)
    return rrb.EyeControls3D(position=eye.tolist(), look_target=centre.tolist(), eye_up=[0.0, 0.0, 1.0])


def blueprint(eye: rrb.EyeControls3D | None = None) -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="3D (ENU)", eye_controls=eye),
                rrb.TextLogView(origin="events", name="events"),
                row_shares=[4, 1],
            ),
            rrb.Grid(
                *[rrb.TimeSeriesView(origin=name, name=name) for name in SERIES],
                rrb.TimeSeriesView(origin="reward", name="reward"),
            ),
            column_shares=[3, 4],
        ),
        collapse_panels=True,
    )


def _airframe(params: VehicleParams) -> tuple[list, np.ndarray, float]:
    xy = np.asarray(params.rotor_positions_flu_m)
    arms = [[[0.0, 0.0, 0.0], [x, y, 0.0]] for x, y in xy]
    arm = float(np.max(np.linalg.norm(xy, axis=1)))
    nose = [[0.0, 0.0, 0.0], [arm * 0.6, 0.0, 0.0]]  # marks the body x axis (forward)
    return arms + [nose], np.column_stack([xy, np.zeros(4)]), arm


def log_static(rec: rr.RecordingStream, params: VehicleParams, control: str, target_enu_m=None,
               path_enu_m: np.ndarray | None = None) -> None:  # fmt: skip
    """The blueprint (its eye framing `path_enu_m` and the target, or the target alone), the
    airframe, the target and the series styles (once per recording)."""
    framed = [np.asarray(p, dtype=float).reshape(-1, 3) for p in (path_enu_m, target_enu_m) if p is not None]
    framed = [p for p in framed if np.isfinite(p).all(axis=1).any()]  # nothing to frame in an empty path
    live = path_enu_m is None or len(path_enu_m) == 0
    eye = eye_framing(np.vstack(framed), LIVE_FRAME_RADIUS_M if live else MIN_FRAME_RADIUS_M) if framed else None
    rec.send_blueprint(blueprint(eye))
    strips, rotors, arm = _airframe(params)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("world/vehicle/airframe", rr.LineStrips3D(strips, radii=arm * 0.03), static=True)
    rec.log("world/vehicle/rotors", rr.Points3D(rotors, radii=arm * 0.25, colors=[200, 80, 40]), static=True)
    if target_enu_m is not None:
        rec.log("world/target", rr.Points3D([list(target_enu_m)], radii=0.1, colors=[40, 200, 40]), static=True)
    for path, labels in SERIES.items():
        rec.log(path, rr.SeriesLines(names=list(labels)), static=True)
    rec.log("reward", rr.SeriesLines(names=["reward"]), static=True)
    names = ACTION_NAMES.get(control, ())
    if names:
        rec.log("events", rr.TextLog(f"control level {control}: actions {', '.join(names)}"), static=True)


def send_trace(rec: rr.RecordingStream, trace: Trace, params: VehicleParams, control: str) -> None:
    """Steps of a flight (all of it, or the latest chunk) in a few columnar calls."""
    if len(trace) == 0:
        return
    times = [rr.TimeColumn(TIMELINE, duration=trace.time_s)]
    q_xyzw = trace.quaternion_wxyz[:, [1, 2, 3, 0]]
    rec.send_columns(
        "world/vehicle", indexes=times,
        columns=rr.Transform3D.columns(translation=trace.position_enu_m, quaternion=q_xyzw),
    )  # fmt: skip
    for path, values in series(trace, params, control).items():
        rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=values))
    ok = np.isfinite(trace.reward)
    if ok.any():
        rec.send_columns(
            "reward", indexes=[rr.TimeColumn(TIMELINE, duration=trace.time_s[ok])],
            columns=rr.Scalars.columns(scalars=trace.reward[ok]),
        )  # fmt: skip


def log_events(rec: rr.RecordingStream, events: Iterable[Event]) -> None:
    for e in events:
        rec.set_time(TIMELINE, duration=e.time_s)
        rec.log("events", rr.TextLog(e.text, level=e.level))


def record(
    rec: rr.RecordingStream,
    trace: Trace,
    params: VehicleParams,
    control: str,
    target_enu_m: Iterable[float] | None = None,
    events: Iterable[Event] = (),
) -> None:
    """Send a whole flight to a recording stream, a few columnar calls (no per-step logging)."""
    log_static(rec, params, control, target_enu_m, trace.position_enu_m)
    send_trace(rec, trace, params, control)
    if len(trace):
        path = [trace.position_enu_m[np.isfinite(trace.position_enu_m).all(axis=1)]]
        rec.log("world/trajectory", rr.LineStrips3D(path, radii=rr.Radius.ui_points(1.5), colors=[60, 140, 230]),
                static=True)  # fmt: skip
    log_events(rec, events)


class LiveStream:
    """Streams a flight to a viewer while it flies, without slowing the control loop: `add` only
    appends to a buffer; a background thread sends what has gathered every `period_s`, in columns."""

    def __init__(self, rec: rr.RecordingStream, params: VehicleParams, control: str, target_enu_m=None,
                 period_s: float = 0.5) -> None:  # fmt: skip
        import threading

        self.rec, self.params, self.control = rec, params, control
        self.period_s = period_s
        self._rows: list = []
        self._events: list = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        log_static(rec, params, control, target_enu_m)
        self._thread = threading.Thread(target=self._run, name="arsquad-rerun-live", daemon=True)
        self._thread.start()

    def add(self, time_s: float, state_row: np.ndarray, action=None, reward=None) -> None:
        with self._lock:
            self._rows.append((time_s, np.array(state_row), action, reward))

    def event(self, time_s: float, text: str, level: str = "INFO") -> None:
        with self._lock:
            self._events.append(Event(time_s, text, level))

    def _flush(self) -> None:
        from arsquad.tasks.trace import TraceRecorder

        with self._lock:
            rows, self._rows = self._rows, []
            events, self._events = self._events, []
        if rows:
            chunk = TraceRecorder()
            for row in rows:
                chunk.add(*row)
            send_trace(self.rec, chunk.trace(), self.params, self.control)
        log_events(self.rec, events)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self._flush()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._flush()


def save_recording(
    path: str | Path,
    trace: Trace,
    params: VehicleParams,
    control: str,
    target_enu_m=None,
    events: Iterable[Event] = (),
    application_id: str = "arsquad",
) -> Path:
    """Write a flight to an .rrd file (footer included: the stream is disconnected)."""
    path = Path(path)
    rec = rr.RecordingStream(application_id)
    rec.save(str(path))
    try:
        record(rec, trace, params, control, target_enu_m, events)
    finally:
        rec.disconnect()
    return path
