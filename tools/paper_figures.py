"""The paper's figures (issue 6, item 4) from the recorded outputs of the sweep, the baselines and a
takeoff training run; small PNGs (dpi 80) for docs/figures/.

  Fig. 2   reward per iteration of one ARS hover run of the seed study (arsquad.viz.figures)
  Fig. 3   flight summary of that run's best final evaluation episode (arsquad.viz.figures)
  Figs 4-5 total reward per training episode, DDPG and ARS, running mean of 10, last 100 zoomed
  Figs 6-7 per agent: mean x, y, z over the training episodes for the first n steps (n the mean
           episode length), the best episode, 4 random episodes of the final 100
  Fig. 8   3D trajectory of a takeoff policy from 10 m to 150 m (arsquad.viz.figures)
  sensitivity  success fraction and time to success per hyperparameter grid point
  baselines    evaluation success rate against wall-clock, every algorithm and seed

Usage (see docs/paper-reproduction.md for the runs that produce the inputs):
  python tools/paper_figures.py --sweep runs/sweep-hover --grid runs/sweep-grid --baselines runs/baselines \
      --episodes runs/fig-episodes --ddpg-episodes runs/ddpg-1000 --takeoff runs/takeoff-fig --out docs/figures
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

DPI = 80  # committed figures stay small


def save(fig: Figure, path: Path) -> Path:
    """PNG at DPI, reduced to a 256-colour palette (a third of the bytes; line plots lose nothing)."""
    from PIL import Image

    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    with Image.open(path) as im:
        small = im.convert("RGB").quantize(256)
    small.save(path, optimize=True)
    print(path)
    return path


def running_mean(x: np.ndarray, n: int = 10) -> np.ndarray:
    """Mean of the previous n values (fewer at the start), as in the paper's Figs. 4-5."""
    c = np.cumsum(np.insert(np.asarray(x, dtype=float), 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - n, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def episode_rewards(returns: np.ndarray, title: str, budget: int = 1000) -> Figure:
    """Figs. 4-5: total reward per episode with the running mean of 10; right, the last 100."""
    returns = np.asarray(returns, dtype=float)
    ep = np.arange(1, len(returns) + 1)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, sl in ((a, slice(None)), (b, slice(-100, None))):
        ax.plot(ep[sl], returns[sl], lw=0.6, alpha=0.6, label="total reward per episode")
        ax.plot(ep[sl], running_mean(returns)[sl], lw=1.5, label="running mean (10)")
        ax.set_xlabel("episode")
        ax.grid(True, alpha=0.3)
    if len(returns) > budget:
        a.axvline(budget, color="k", ls="--", lw=0.8, label=f"{budget} episodes (paper's budget)")
    a.set_yscale("symlog", linthresh=100)
    a.set_ylabel("total reward")
    a.set_title(f"all {len(returns)} training episodes")
    b.set_title("the last 100 episodes")
    a.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def episode_positions(positions: list[np.ndarray], returns: np.ndarray, title: str, seed: int = 0) -> Figure:
    """Figs. 6-7: mean x, y, z over episodes for the first n steps, the best episode, and 4
    random episodes of the final 100."""
    lengths = np.array([len(p) for p in positions])
    n = int(round(lengths.mean()))
    padded = np.full((len(positions), n, 3), np.nan)
    for i, p in enumerate(positions):
        padded[i, : min(n, len(p))] = p[:n]
    fig, axes = plt.subplots(3, 2, figsize=(11, 9), sharey=False)
    panels = [(axes[0, 0], np.nanmean(padded, axis=0), f"mean over {len(positions)} episodes, first {n} steps")]
    best = int(np.argmax(returns))
    panels.append((axes[0, 1], positions[best], f"best episode (#{best + 1}, reward {returns[best]:.4g})"))
    rng = np.random.default_rng(seed)
    final = np.arange(max(0, len(positions) - 100), len(positions))
    for ax, k in zip(axes.flat[2:], sorted(rng.choice(final, size=min(4, len(final)), replace=False))):
        panels.append((ax, positions[k], f"episode #{k + 1} (of the final 100), reward {returns[k]:.4g}"))
    for ax, p, label in panels:
        for j, axis in enumerate("xyz"):
            ax.plot(np.arange(len(p)), p[:, j], label=axis)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("control step (50 Hz)")
        ax.set_ylabel("position ENU [m]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def sensitivity(summary: list[dict], seed_fraction: float | None, title: str) -> Figure:
    """Success fraction and median wall time to success per grid point (item 2)."""
    labels = [r["label"] for r in summary]
    frac = np.array([float(r["success_fraction"]) for r in summary])
    runs = np.array([int(r["runs"]) for r in summary])
    med = np.array([float(r["wall_s_median"]) if r["wall_s_median"] else np.nan for r in summary])
    q25 = np.array([float(r["wall_s_q25"]) if r["wall_s_q25"] else np.nan for r in summary])
    q75 = np.array([float(r["wall_s_q75"]) if r["wall_s_q75"] else np.nan for r in summary])
    x = np.arange(len(labels))
    fig, (a, b) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    a.bar(x, frac, color="tab:blue")
    for xi, f, n in zip(x, frac, runs):
        a.text(xi, f + 0.02, f"{round(f * n)}/{n}", ha="center", fontsize=7)
    if seed_fraction is not None:
        a.axhline(seed_fraction, color="k", ls="--", lw=1, label=f"seed study ({seed_fraction:.2f})")
        a.legend(fontsize=8, loc="lower right")
    a.set_ylim(0, 1.12)
    a.set_ylabel("success fraction")
    b.errorbar(x, med, yerr=[med - q25, q75 - med], fmt="o", capsize=3)
    b.set_ylabel("wall time to success [s]\n(median, quartiles)")
    b.set_xticks(x, labels, rotation=45, ha="right", fontsize=7)
    for ax in (a, b):
        ax.grid(True, alpha=0.3, axis="y")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def baseline_curves(curves: dict[tuple[str, str], list[dict]], target: float, title: str) -> Figure:
    """Evaluation success rate and mean return against wall-clock, per task, one line per
    (algorithm, seed)."""
    tasks = sorted({t for _, t in curves})
    algos = list(dict.fromkeys(a for a, _ in curves))
    colors = dict(zip(algos, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    fig, axes = plt.subplots(2, len(tasks), figsize=(5.5 * len(tasks), 6.5), squeeze=False, sharex="col")
    for col, task in enumerate(tasks):
        top, bottom = axes[0, col], axes[1, col]
        for algo in algos:
            for i, c in enumerate(curves.get((algo, task), [])):
                style = {"color": colors[algo], "label": algo if i == 0 else None, "ms": 2, "lw": 1, "alpha": 0.7}
                top.plot(c["eval_wall_s"], c["eval_success_rate"], "-o", **style)
                bottom.plot(c["eval_wall_s"], c["eval_mean_return"], "-o", **style)
        top.axhline(target, color="k", ls="--", lw=0.8)
        top.set_ylabel("evaluation success rate")
        top.set_title(task)
        bottom.set_yscale("symlog", linthresh=100)
        bottom.set_ylabel("evaluation mean return")
        bottom.set_xlabel("wall-clock [s] (one core)")
        for ax in (top, bottom):
            ax.set_xscale("log")
            ax.grid(True, alpha=0.3)
        top.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


# ---- reading the inputs ------------------------------------------------------------------------
def read_csv(path: Path) -> list[dict]:
    with Path(path).open() as f:
        return list(csv.DictReader(f))


def load_curve(path: Path) -> dict:
    with np.load(path) as d:
        c = {k: d[k] for k in d.files}
    if "positions" in c:
        off = c["position_offsets"]
        c["episode_positions"] = [c["positions"][off[i] : off[i + 1]] for i in range(len(off) - 1)]
    return c


def median_run(sweep_dir: Path) -> Path:
    """The run folder of the seed-study run with the median iterations to success."""
    from arsquad.ars.sweep import read_runs

    ok = sorted((r for r in read_runs(sweep_dir) if r["success"]), key=lambda r: (r["iterations"], r["seed"]))
    r = ok[len(ok) // 2]
    return sweep_dir / "runs" / f"{r['label']}-seed{r['seed']}"


def run_figures(run: Path, out: Path, tag: str) -> list[Path]:
    """Figs. 2, 3 and 8 of a training run folder, through arsquad.viz.figures."""
    import yaml

    from arsquad.tasks.config import load_task
    from arsquad.tasks.trace import load_traces
    from arsquad.viz import figures

    rows = read_csv(run / "log.csv")
    last = sorted((run / "traces").glob("eval_*.npz"))[-1]
    best = max(load_traces(last).values(), key=lambda t: t.total_reward)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    written = []
    if tag == "hover":
        written.append(save(figures.training_rewards(rows, f"Fig. 2 · ARS reward per iteration · {run.name}"),
                            out / "fig2_rewards.png"))  # fmt: skip
        written.append(save(figures.flight_summary(best, f"Fig. 3 · best final evaluation episode · {run.name}"),
                            out / "fig3_flight.png"))  # fmt: skip
    else:
        target = load_task(cfg["task"], **cfg.get("task_overrides", {})).target_position_enu_m
        written.append(save(figures.trajectory_3d(best, target, f"Fig. 8 · takeoff 10 m -> 150 m · {run.name}"),
                            out / "fig8_trajectory.png"))  # fmt: skip
    return written


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sweep", type=Path, help="seed-study sweep folder (Figs. 2, 3)")
    p.add_argument("--grid", type=Path, help="hyperparameter-grid sweep folder (sensitivity)")
    p.add_argument("--baselines", type=Path, help="tools/baselines.py output folder (baselines)")
    p.add_argument("--episodes", type=Path, help="tools/baselines.py --record output with ddpg and arsquad hover runs (Figs. 4-7)")
    p.add_argument("--ddpg-episodes", type=Path, help="where the DDPG run of Figs. 4 and 6 is, if not in --episodes (the 1000-episode run)")
    p.add_argument("--takeoff", type=Path, help="a takeoff training run folder (Fig. 8)")
    p.add_argument("--out", type=Path, default=Path("docs/figures"))
    args = p.parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    seed_fraction = None
    if args.sweep:
        run_figures(median_run(args.sweep), out, "hover")
        summary = read_csv(args.sweep / "summary.csv")
        seed_fraction = float(summary[0]["success_fraction"])
    if args.takeoff:
        run_figures(args.takeoff, out, "takeoff")
    if args.grid:
        save(sensitivity(read_csv(args.grid / "summary.csv"), seed_fraction,
                         "ARS hover: hyperparameter grid (a step size, nu noise, N directions, b top)"),
             out / "fig_sensitivity.png")  # fmt: skip
    if args.episodes:
        for n, (algo, name) in enumerate((("ddpg", "DDPG"), ("arsquad", "ARS")), start=4):
            where = args.ddpg_episodes if algo == "ddpg" and args.ddpg_episodes else args.episodes
            (path,) = sorted((where / "curves").glob(f"{algo}-hover-seed*.npz"))[:1]
            c = load_curve(path)
            save(episode_rewards(c["episode_returns"], f"Fig. {n} · reward per episode, {name} agent, hover"),
                 out / f"fig{n}_rewards_{algo}.png")  # fmt: skip
            if "episode_positions" in c:
                save(episode_positions(c["episode_positions"], c["episode_returns"],
                                       f"Fig. {n + 2} · physical behaviour of the {name} agent, hover"),
                     out / f"fig{n + 2}_positions_{algo}.png")  # fmt: skip
    if args.baselines:
        import json

        curves: dict = {}
        for path in sorted((args.baselines / "curves").glob("*.npz")):
            algo, task, _ = path.stem.rsplit("-", 2)
            curves.setdefault((algo, task), []).append(load_curve(path))
        meta = json.loads((args.baselines / "baselines.json").read_text())
        save(baseline_curves(curves, 0.95, "evaluation on the 100 shared episodes against wall-clock; limits " + ", ".join(f"{k} {v:g} s" for k, v in meta["limits_s"].items())),
             out / "fig_baselines.png")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
