"""matplotlib figures of recorded flights and training runs; each returns a Figure."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # figures go to files; no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from arsquad.tasks.trace import Trace  # noqa: E402


def flight_summary(trace: Trace, title: str = "") -> Figure:
    """The paper's Fig. 3: position, velocity, body rates and rotor speeds over time."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    t = trace.time_s
    panels = [
        (axes[0, 0], trace.position_enu_m, ("x", "y", "z"), "position ENU [m]"),
        (axes[0, 1], trace.velocity_enu_m_s, ("vx", "vy", "vz"), "velocity ENU [m/s]"),
        (axes[1, 0], trace.body_rates_flu_rad_s, ("roll", "pitch", "yaw"), "body rates FLU [rad/s]"),
        (axes[1, 1], trace.rotor_speeds_rad_s / (2 * np.pi), tuple(f"rotor {i}" for i in range(4)), "rotor speeds [rev/s]"),
    ]
    for ax, data, labels, ylabel in panels:
        for k, label in enumerate(labels):
            ax.plot(t, data[:, k], label=label)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title or "flight summary")
    fig.tight_layout()
    return fig


def save(fig: Figure, path) -> None:
    """Write a figure to PNG and release it."""
    fig.savefig(path, dpi=100)
    plt.close(fig)


def training_rewards(log_rows: list[dict], title: str = "") -> Figure:
    """The paper's Fig. 2: reward per iteration (mean and min-max spread of the perturbed
    rollouts, and the evaluation return) and its running sum."""
    rows = [r for r in log_rows if r.get("reward_mean")]
    it = np.array([int(r["iteration"]) for r in rows])
    mean = np.array([float(r["reward_mean"]) for r in rows])
    std = np.array([float(r["reward_std"]) for r in rows])
    lo = np.array([float(r["reward_min"]) for r in rows])
    hi = np.array([float(r["reward_max"]) for r in rows])
    ev = [(int(r["iteration"]), float(r["eval_return"])) for r in log_rows if r.get("eval_return")]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    ax1.fill_between(it, lo, hi, alpha=0.15, label="min-max of the 2N rollouts")
    ax1.fill_between(it, np.maximum(mean - std, lo), np.minimum(mean + std, hi), alpha=0.3,
                     label="mean +- std (within min-max)")  # fmt: skip
    ax1.plot(it, mean, label="mean reward per iteration")
    if ev:
        ax1.plot(*zip(*ev), "o-", ms=3, label="evaluation return")
    ax1.set_xlabel("iteration")
    ax1.set_ylabel("episode return")
    ax1.set_yscale("symlog", linthresh=100)
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.plot(it, np.cumsum(mean))
    ax2.set_xlabel("iteration")
    ax2.set_ylabel("running sum of mean reward")
    ax2.grid(True, alpha=0.3)
    fig.suptitle(title or "ARS training")
    fig.tight_layout()
    return fig


def trajectory_3d(trace: Trace, target=None, title: str = "") -> Figure:
    """The paper's Fig. 8: the 3D trajectory of a flight (ENU, metres)."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(111, projection="3d")
    p = trace.position_enu_m
    ax.plot(p[:, 0], p[:, 1], p[:, 2], label="trajectory")
    ax.scatter(*p[0], color="green", label="start")
    ax.scatter(*p[-1], color="red", label="end")
    if target is not None:
        ax.scatter(*target, color="black", marker="x", s=60, label="target")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")
    ax.legend(fontsize=8)
    ax.set_title(title or "trajectory")
    fig.tight_layout()
    return fig


def run_figures(run, out) -> list:
    """Fig. 2 of a training run, and Fig. 3 / Fig. 8 of its best final evaluation episode, as
    PNG files in `out`; `run` is an arsquad.ars.trainer.RunRecord. Returns the paths."""
    from pathlib import Path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    name = run.run_dir.name
    written = [out / "fig2_rewards.png"]
    save(training_rewards(run.rows, f"ARS training · {name}"), written[0])
    if run.last_eval_traces:
        best = max(run.last_eval_traces.values(), key=lambda t: t.total_reward)
        written.append(out / "fig3_flight.png")
        save(flight_summary(best, f"best evaluation episode · {name}"), written[-1])
        written.append(out / "fig8_trajectory.png")
        save(trajectory_3d(best, run.target_enu_m, f"trajectory · {name}"), written[-1])
    return written
