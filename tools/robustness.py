"""Robustness of the x500 policies: success rate and RMS position error, one condition changed at
a time from the nominal world: latency, loss, mass error (the vehicle heavier or lighter than the
policy and mixer assume), constant wind (a random horizontal direction per episode in pure
simulation, from the north over MAVLink).

Pure simulation (default): 100 randomised hover episodes per cell through the fused rollout,
every condition on the same starts (one seed). Latency = a fixed action delay (the whole loop's:
telemetry age + link + autopilot); loss = task keys action_loss and observation_loss, both at the
given rate, every control step (a lost command: the vehicle keeps the last one it received; a
lost observation: the policy sees the previous one it received again; tasks/config.py).

    PYTHONPATH=. .venv/bin/python tools/robustness.py [--policies hover-x500-motors ...]
        [--episodes 100] [--seed 424242] [--json pure.json]

Over MAVLink (--mavlink): `arsquad fly` against `arsquad sim` (a fresh vehicle per flight, 10 s
under the policy, tools/bench_links.py), --flights per cell. Where the point is real time (latency
L: --link-delay-ms L/2 each way, so the round trip gains L; loss P: --link-loss P each way) the
vehicle runs in real time; mass and wind are not about time, so those flights run in lockstep
(the same trajectory whatever the machine's load).

    PYTHONPATH=. .venv/bin/python tools/robustness.py --mavlink [--flights 2] [--seed 0] [--json mavlink.json]

Figures from the JSON of both: --plot docs/figures/robustness-rms.png --from pure.json mavlink.json.

Success is the hover task's: the whole run flown (5 s episodes in pure simulation, 10 s flights),
RMS over its second half <= 0.10 m; RMS is the mean over the runs that flew the whole length
(crashes, escapes and safety trips end early: none, "-").
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from arsquad.ars import fused  # noqa: E402
from arsquad.ars import policy as pol  # noqa: E402
from arsquad.ars.evaluate import policy_spec  # noqa: E402
from arsquad.tasks import core, episode  # noqa: E402
from arsquad.tasks.config import load_task  # noqa: E402
from arsquad.tasks.episode import EpisodeSpec  # noqa: E402

POLICIES = ("hover-x500-motors", "hover-x500-motors-robust", "hover-x500-ctbr", "hover-x500-ctbr-robust")
LATENCY_MS = (0, 10, 20, 40)
LOSS = (0.1, 0.3)  # 0: the latency 0 ms row
MASS_ERROR = (-0.2, 0.2)
WIND_M_S = (3.0, 6.0)
LINK_LATENCY_MS = (20, 40, 60, 80)
GROUPS = {"latency": "latency (ms)", "loss": "loss each way (%)", "mass": "mass error (%)", "wind": "wind (m/s)",
          "link": "latency with 10 % loss (ms)"}


def conditions() -> list[dict]:
    """Each condition, one change at a time: its label, group and value (for the figures), task
    overrides and mass error (pure simulation), and the MAVLink flight's settings."""
    out = [{"label": f"latency {ms} ms", "group": "latency", "x": ms, "task": {"action_delay_s": (ms / 1000, ms / 1000)},
            "mavlink": {"delay_ms": ms / 2}} for ms in LATENCY_MS]  # fmt: skip
    out += [{"label": f"loss {p:.0%}", "group": "loss", "x": 100 * p, "task": {"action_loss": p, "observation_loss": p},
             "mavlink": {"loss": p}} for p in LOSS]  # fmt: skip
    out += [{"label": f"mass {m:+.0%}", "group": "mass", "x": 100 * m, "task": {"domain_randomization": {"mass_rel": abs(m)}},
             "mass_error": m, "mavlink": {"lockstep": True, "mass_scale": 1 + m}} for m in MASS_ERROR]  # fmt: skip
    out += [{"label": f"wind {w:g} m/s", "group": "wind", "x": w, "task": {"domain_randomization": {"wind_speed_m_s": (w, w)}},
             "mavlink": {"lockstep": True, "wind_m_s": w}} for w in WIND_M_S]  # fmt: skip
    # the bench's link in pure simulation: a fixed loop latency and 10 % loss each way together
    # (over MAVLink: tools/bench_links.py, 20 +- 10 ms each way and 10 % loss, 10 flights)
    out += [{"label": f"{ms} ms + loss 10%", "group": "link", "x": ms,
             "task": {"action_delay_s": (ms / 1000, ms / 1000), "action_loss": 0.1, "observation_loss": 0.1}}
            for ms in LINK_LATENCY_MS]  # fmt: skip
    return out


def run(policy: pol.Policy, overrides: dict, mass_error: float, episodes: int, seed: int) -> dict:
    """Success rate and RMS of `policy` on the nominal hover task (randomised starts) with
    `overrides`; the mass set to exactly (1 + mass_error) times nominal."""
    nominal = policy_spec(policy, task="hover", randomize=True)
    task = load_task(nominal.task, **overrides)
    spec = EpisodeSpec(nominal.params, task, policy.control)
    noise = core.sample_init_noise(task, np.random.default_rng(seed), episodes)
    # the same starts in every cell (a world's draws share the batch's rows: its starts would differ)
    starts = core.sample_init_noise(load_task(nominal.task), np.random.default_rng(seed), episodes)
    noise[:, : core.START_NOISE_SIZE] = starts[:, : core.START_NOISE_SIZE]
    if mass_error:
        noise[:, core.WN.MASS] = np.sign(mass_error)  # factor 1 + mass_rel * (+-1)
    eps, _ = episode.start_from_noise(spec, noise)
    result, _ = fused.rollout_linear(spec, eps, policy.weights, policy.action_offset, policy.obs_mean, policy.inv_std)
    full = result.steps == task.max_steps
    return {
        "success_rate": float(np.mean(result.success)),
        "rms_m": float(np.mean(result.rms_error_second_half_m[full])) if full.any() else None,
        "crashes": int(np.sum(result.crashed)),
        "full_length": int(np.sum(full)),
    }


def fly(policy: str, setting: dict, flights: int, seed: int, duration_s: float) -> dict:
    """`flights` MAVLink flights of `policy` in one condition (tools/bench_links.fly_once)."""
    from tools.bench_links import fly_once

    sim_args: list[str] = ["--lockstep"] if setting.get("lockstep") else []
    if setting.get("wind_m_s"):
        sim_args += ["--wind-m-s", str(setting["wind_m_s"]), "--wind-dir-deg", "0"]
    if setting.get("mass_scale", 1.0) != 1.0:
        sim_args += ["--mass-scale", str(setting["mass_scale"])]
    records = [fly_once(policy, setting.get("loss", 0.0), setting.get("delay_ms", 0.0), 0.0, seed + i, duration_s,
                        sim_args=tuple(sim_args)) for i in range(flights)]  # fmt: skip
    full = [r["summary"]["rms_position_error_m"] for r in records
            if r["summary"] and r["summary"]["end_reason"] == "duration"]  # fmt: skip
    return {
        "success_rate": sum(r["class"] == "success" for r in records) / flights,
        "rms_m": float(np.mean(full)) if full else None,
        "crashes": sum(r["class"] == "crash" for r in records),
        "full_length": len(full),
        "flights": [{k: r[k] for k in ("seed", "class", "error", "wall_s")} | {"summary": r["summary"]} for r in records],
    }


def print_table(table: dict, policies: list[str], cell_count: str) -> None:
    print(f"success % / RMS m (mean over the full-length runs), {cell_count} per cell\n")
    print("| condition | " + " | ".join(policies) + " |")
    print("| --- |" + " --- |" * len(policies))
    for label, row in table.items():
        cells = []
        for name in policies:
            r = row[name]
            rms = "-" if r["rms_m"] is None else f"{r['rms_m']:.3f}"
            cells.append(f"{100 * r['success_rate']:.0f} / {rms}")
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)


def plot(out: str, sources: list[str]) -> None:
    """RMS and success against each condition, one panel per group; pure simulation solid,
    MAVLink dashed; a cell that is not a success for most runs hollow."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = [json.loads(Path(s).read_text()) for s in sources]
    conds = {c["label"]: c for c in conditions()}
    fig, axes = plt.subplots(2, len(GROUPS), figsize=(14, 5.2), sharey="row", constrained_layout=True)
    colors = dict(zip(POLICIES, ("tab:red", "tab:orange", "tab:blue", "tab:cyan")))
    for d in data:
        style = "--" if d.get("mavlink") else "-"
        where = "MAVLink" if d.get("mavlink") else "pure sim"
        table = d["table"]
        for col, group in enumerate(GROUPS):
            labels = [lb for lb in table if conds[lb]["group"] == group]
            if not labels:
                continue
            nominal = group in ("loss", "mass", "wind") and "latency 0 ms" in table
            if nominal:
                labels = ["latency 0 ms", *labels]  # the nominal world: loss, mass error and wind 0
            for name in d["policies"]:
                x = [0 if nominal and i == 0 else conds[lb]["x"] for i, lb in enumerate(labels)]
                rms = [table[lb][name]["rms_m"] for lb in labels]
                ok = [table[lb][name]["success_rate"] for lb in labels]
                order = np.argsort(x)
                x, rms, ok = [x[i] for i in order], [rms[i] for i in order], [ok[i] for i in order]
                rms_plot = [np.nan if r is None else r for r in rms]
                axes[0, col].plot(x, rms_plot, style, color=colors.get(name), lw=1.2,
                                  label=f"{name.removeprefix('hover-x500-')} ({where})")  # fmt: skip
                for xi, ri, si in zip(x, rms_plot, ok):
                    axes[0, col].plot([xi], [ri], "o", ms=4, color=colors.get(name),
                                      mfc=colors.get(name) if si >= 0.5 else "white")  # fmt: skip
                axes[1, col].plot(x, [100 * s for s in ok], style + "o", ms=3, color=colors.get(name), lw=1.2)
            axes[1, col].set_xlabel(GROUPS[group])
    for ax in axes[0]:
        ax.set_yscale("log")
        ax.axhline(0.10, color="grey", lw=0.8, ls=":")
    axes[0, 0].set_ylabel("RMS position error (m)")
    axes[1, 0].set_ylabel("success (%)")
    axes[0, 0].legend(fontsize=6, loc="upper left")
    fig.suptitle("x500 hover policies: one condition at a time (solid: pure simulation, dashed: MAVLink)", fontsize=10)
    fig.savefig(out, dpi=80)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=list(POLICIES))
    parser.add_argument("--episodes", type=int, default=100, help="pure simulation: episodes per cell")
    parser.add_argument("--seed", type=int, default=424242, help="pure simulation: the starts (held out from training); "
                        "MAVLink: the first flight's link seed")  # fmt: skip
    parser.add_argument("--mavlink", action="store_true", help="fly the grid over MAVLink (arsquad sim + arsquad fly)")
    parser.add_argument("--flights", type=int, default=2, help="MAVLink: flights per cell")
    parser.add_argument("--duration", type=float, default=10.0, help="MAVLink: seconds under the policy per flight")
    parser.add_argument("--only", nargs="+", metavar="LABEL", help="only these conditions (e.g. 'loss 10%%')")
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    parser.add_argument("--plot", metavar="PNG", help="draw the figure from --from JSON files instead of running")
    parser.add_argument("--from", dest="sources", nargs="+", metavar="JSON", default=[])
    args = parser.parse_args(argv)
    if args.plot:
        plot(args.plot, args.sources)
        return 0
    table: dict[str, dict[str, dict]] = {}
    chosen = [c for c in conditions() if (not args.only or c["label"] in args.only) and (c.get("mavlink") or not args.mavlink)]
    if args.mavlink:
        seed = 0 if args.seed == 424242 else args.seed
        for c in chosen:
            table[c["label"]] = {name: fly(name, c["mavlink"], args.flights, seed, args.duration) for name in args.policies}
            print(c["label"], {n: (r["success_rate"], r["rms_m"]) for n, r in table[c["label"]].items()}, flush=True)
            save(args, table)  # after every condition: a long run keeps what it flew
        print_table(table, args.policies, f"{args.flights} MAVLink flights ({args.duration:g} s)")
    else:
        policies = {name: pol.load(name) for name in args.policies}
        for c in chosen:
            table[c["label"]] = {name: run(p, c["task"], c.get("mass_error", 0.0), args.episodes, args.seed)
                                 for name, p in policies.items()}  # fmt: skip
        print_table(table, args.policies, f"{args.episodes} randomised hover episodes (seed {args.seed})")
    save(args, table)
    return 0


def save(args: argparse.Namespace, table: dict) -> None:
    if args.json:
        Path(args.json).write_text(json.dumps({"mavlink": args.mavlink, "episodes": args.episodes, "flights": args.flights,
                                               "seed": args.seed, "policies": args.policies, "table": table}, indent=1))  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
