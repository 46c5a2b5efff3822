"""A recorded flight: per control step arrays of the true state, action and reward.

Written by pure-sim rollouts, ARS evaluation (the paper's tracer) and MAVLink flights alike, and
read by the figures and the Rerun logger. Row 0 is the start state (action and reward NaN).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from arsquad.sim.layout import S


@dataclass(frozen=True)
class Trace:
    time_s: np.ndarray  # (T,)
    position_enu_m: np.ndarray  # (T, 3)
    velocity_enu_m_s: np.ndarray  # (T, 3)
    quaternion_wxyz: np.ndarray  # (T, 4) body (FLU) -> world (ENU)
    body_rates_flu_rad_s: np.ndarray  # (T, 3)
    rotor_speeds_rad_s: np.ndarray  # (T, 4)
    action: np.ndarray  # (T, 4) normalised action applied after row t-1 (NaN in row 0)
    reward: np.ndarray  # (T,) reward of the step that ended at row t (NaN in row 0)

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def total_reward(self) -> float:
        return float(np.nansum(self.reward))



def trace_from_arrays(time_s: np.ndarray, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray) -> Trace:
    """A trace from per-row arrays: states (T, S.SIZE), actions (T, 4), rewards (T,), row 0 the
    start (action and reward NaN), as TraceRecorder builds it row by row."""
    s = np.asarray(states, dtype=float)
    return Trace(np.asarray(time_s, dtype=float), s[:, S.POS], s[:, S.VEL], s[:, S.QUAT], s[:, S.RATES],
                 s[:, S.ROTORS], np.asarray(actions, dtype=float), np.asarray(rewards, dtype=float))  # fmt: skip


class TraceRecorder:
    """Collects rows of one environment of a batch; `trace()` gives the arrays."""

    def __init__(self) -> None:
        self._rows: list[tuple] = []

    def add(self, time_s: float, state_row: np.ndarray, action=None, reward=None) -> None:
        a = np.full(4, np.nan) if action is None else np.asarray(action, dtype=float)
        r = np.nan if reward is None else float(reward)
        s = np.asarray(state_row, dtype=float)
        self._rows.append(
            (time_s, s[S.POS], s[S.VEL], s[S.QUAT], s[S.RATES], s[S.ROTORS], a, r)
        )

    def trace(self) -> Trace:
        cols = list(zip(*self._rows)) if self._rows else [[]] * 8
        arrays = [np.asarray(c, dtype=float) for c in cols]
        return Trace(*arrays)


def save_traces(path: str | Path, traces: dict[int, Trace]) -> None:
    """Several traces (by episode index) in one .npz, written atomically. Not compressed: flight
    data compresses by under 10 % and zlib cost two thirds of the write (a training run writes
    one file per evaluation)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"ep{i}__{f.name}": getattr(t, f.name) for i, t in traces.items() for f in fields(Trace)}
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    os.close(fd)
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def load_traces(path: str | Path) -> dict[int, Trace]:
    with np.load(path) as data:
        by_episode: dict[int, dict] = {}
        for key in data.files:
            ep, name = key.split("__", 1)
            by_episode.setdefault(int(ep[2:]), {})[name] = data[key]
    return {i: Trace(**cols) for i, cols in sorted(by_episode.items())}
