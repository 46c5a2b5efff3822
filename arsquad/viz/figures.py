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
