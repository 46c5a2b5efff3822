"""Hover flights through a bad link: N real-time MAVLink flights of each policy, `arsquad fly`
against `arsquad sim --link-loss P --link-delay-ms D --link-jitter-ms J --link-seed S` (a fresh
vehicle per flight, seed S = first seed + flight number); prints per flight how it ended and its
RMS position error (second half of the flight), then per policy the successes (the whole
duration flown, RMS <= 0.10 m), crashes (the vehicle said so), safe ends (the policy's control
ended early or missed the RMS, then landed and disarmed), refusals before arming (with their
reason) and anything else.

    .venv/bin/python tools/bench_links.py [--policies hover-x500-ctbr hover-x500-motors]
        [--flights 10] [--loss 0.1] [--delay-ms 20] [--jitter-ms 10] [--seed 0] [--duration 10]
        [--max-tilt 60] [--tilt-lookahead 0.1] [--wind-m-s 0 --wind-dir-deg 0 --mass-scale 1] [--json results.json]

Each flight takes about 30-45 s of wall time (arming, the climb to 10 m, the flight, landing).
Figures taken while other work runs on the machine are noisy (the pilot, the vehicle and the
emulated link share it, and the emulation's delays are wall time): say "busy" with them.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bridge.pilot.safety import SafetyLimits  # noqa: E402
from tests.pilot.sim_helpers import free_udp_port, sim_process  # noqa: E402

RMS_SUCCESS_M = 0.10
FLY_TIMEOUT_S = 300.0  # one flight's bound (the pilot's own waits are bounded well within it)


def classify(summary: dict | None, sim_output: str, error: str) -> str:
    """success, crash, safe end, refused (before arming), or other (not landed and disarmed)."""
    if "; crashed" in sim_output or "Crash detected" in error:  # the vehicle's summary at exit
        return "crash"
    if summary is None:
        return "refused" if error else "other"
    if summary["end_reason"] == "duration" and summary["rms_position_error_m"] <= RMS_SUCCESS_M:
        return "success"
    return "safe end" if summary["landed"] and summary["disarmed"] else "other"


def fly_once(policy: str, loss: float, delay_ms: float, jitter_ms: float, seed: int, duration_s: float,
             max_tilt_deg: float = SafetyLimits.max_tilt_deg, sim_args: tuple[str, ...] = (),
             tilt_lookahead_s: float = SafetyLimits.tilt_lookahead_s) -> dict:  # fmt: skip
    """One flight; its summary (None if the pilot stopped before flying), class and error.
    sim_args: more `arsquad sim` options (the world: --wind-m-s, --mass-scale; --lockstep)."""
    port = free_udp_port()
    link = ("--link-loss", str(loss), "--link-delay-ms", str(delay_ms), "--link-jitter-ms", str(jitter_ms),
            "--link-seed", str(seed), *sim_args)  # fmt: skip
    t0 = time.monotonic()
    with sim_process(port, *link) as sim:
        p = subprocess.run([sys.executable, "-m", "arsquad.cli", "fly", policy, "--connect", f"udpin://127.0.0.1:{port}",
                            "--duration", str(duration_s), "--max-tilt", str(max_tilt_deg),
                            "--tilt-lookahead", str(tilt_lookahead_s), "--json"],
                           cwd=ROOT, capture_output=True, text=True, timeout=FLY_TIMEOUT_S)  # fmt: skip
    sim_output = sim.stdout.read()
    lines = [line for line in p.stdout.splitlines() if line.startswith("{")]
    summary = json.loads(lines[-1]) if lines else None
    error = "" if summary else (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]
    counts = re.search(r"sent (\d+) dropped, (\d+) delayed; received (\d+) dropped, (\d+) delayed", sim_output)
    return {"policy": policy, "seed": seed, "sim_args": list(sim_args), "class": classify(summary, sim_output, error), "summary": summary,
            "error": error, "wall_s": time.monotonic() - t0, "pilot_log": p.stderr.splitlines()[-40:],
            "link_counts": list(map(int, counts.groups())) if counts else None}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", nargs="+", default=["hover-x500-ctbr", "hover-x500-motors"])
    ap.add_argument("--flights", type=int, default=10)
    ap.add_argument("--loss", type=float, default=0.1, help="loss probability each way")
    ap.add_argument("--delay-ms", type=float, default=20.0, help="mean one-way delay")
    ap.add_argument("--jitter-ms", type=float, default=10.0, help="half-width of the uniform jitter")
    ap.add_argument("--seed", type=int, default=0, help="link seed of the first flight (then +1 per flight)")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds under the policy per flight")
    ap.add_argument("--max-tilt", type=float, default=SafetyLimits.max_tilt_deg, help="the pilot's tilt trip (deg), as `arsquad fly --max-tilt`")
    ap.add_argument("--tilt-lookahead", type=float, default=SafetyLimits.tilt_lookahead_s, help="as `arsquad fly --tilt-lookahead` (s)")
    ap.add_argument("--wind-m-s", type=float, default=0.0, help="the vehicle's world: `arsquad sim --wind-m-s`")
    ap.add_argument("--wind-dir-deg", type=float, default=0.0, help="where the wind blows from (compass deg)")
    ap.add_argument("--mass-scale", type=float, default=1.0, help="the vehicle's true mass / its file's")
    ap.add_argument("--json", metavar="FILE", help="write every flight's record")
    args = ap.parse_args(argv)
    world = ("--wind-m-s", str(args.wind_m_s), "--wind-dir-deg", str(args.wind_dir_deg), "--mass-scale", str(args.mass_scale))
    print(f"link: loss {args.loss:g} each way, delay {args.delay_ms:g} +- {args.jitter_ms:g} ms (uniform), "
          f"real time, {args.duration:g} s flights, tilt trip {args.max_tilt:g} deg ({args.tilt_lookahead:g} s ahead), "
          f"seeds {args.seed}..{args.seed + args.flights - 1}; world: wind {args.wind_m_s:g} m/s from "
          f"{args.wind_dir_deg:g} deg, mass x{args.mass_scale:g}")  # fmt: skip
    print(f"{'policy':<20} {'seed':>4} {'RMS m':>7} {'steps':>5} {'class':<9} end")
    records = []
    for policy in args.policies:
        for i in range(args.flights):
            r = fly_once(policy, args.loss, args.delay_ms, args.jitter_ms, args.seed + i, args.duration, args.max_tilt, world,
                         args.tilt_lookahead)
            records.append(r)
            s = r["summary"] or {}
            rms = s.get("rms_position_error_m", float("nan"))
            end = s.get("end_reason", r["error"])
            print(f"{policy:<20} {r['seed']:>4} {rms:>7.3f} {s.get('steps', 0):>5} {r['class']:<9} {end}", flush=True)
    print()
    print(f"{'policy':<20} {'flights':>7} {'success':>7} {'crash':>5} {'safe end':>8} {'refused':>7} {'other':>5}  RMS per flight (m)")
    for policy in args.policies:
        rs = [r for r in records if r["policy"] == policy]
        n = {c: sum(r["class"] == c for r in rs) for c in ("success", "crash", "safe end", "refused", "other")}
        rms = " ".join(f"{r['summary']['rms_position_error_m']:.3f}" if r["summary"] else "-" for r in rs)
        print(f"{policy:<20} {len(rs):>7} {n['success']:>7} {n['crash']:>5} {n['safe end']:>8} {n['refused']:>7} "
              f"{n['other']:>5}  {rms}")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "flights": records}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
