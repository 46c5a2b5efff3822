"""The pilot under link latency: each policy flown by `arsquad fly` against `arsquad sim` (real
time) through a relay that delays every datagram by 0, 1, 2, 5, 10 and 20 ms one way; prints the
RMS position error over the flight's second half and how it ended, per delay.

    .venv/bin/python tools/bench_pilot_latency.py [--policies hover-x500-ctbr hover-x500-motors]
        [--delays-ms 0 1 2 5 10 20] [--duration 10]

Figures taken while other work runs on the machine are noisy (the pilot and the vehicle share it).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.pilot.relay import DelayRelay  # noqa: E402
from tests.pilot.sim_helpers import free_udp_port, sim_process  # noqa: E402


def fly_through_relay(policy: str, delay_s: float, duration_s: float) -> dict:
    """One real-time flight of `policy` against `arsquad sim` with delay_s each way."""
    sim_port, pilot_port = free_udp_port(), free_udp_port()
    with sim_process(sim_port), DelayRelay(sim_port, pilot_port, delay_s):
        p = subprocess.run(
            [sys.executable, "-m", "arsquad.cli", "fly", policy, "--connect", f"udpin:127.0.0.1:{pilot_port}",
             "--duration", str(duration_s), "--json"],
            cwd=ROOT, capture_output=True, text=True, timeout=180,
        )  # fmt: skip
    lines = [line for line in p.stdout.splitlines() if line.startswith("{")]
    if not lines:
        return {"end_reason": f"no summary (exit {p.returncode}): {p.stderr.strip().splitlines()[-1:]}"}
    return json.loads(lines[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", nargs="+", default=["hover-x500-ctbr", "hover-x500-motors"])
    ap.add_argument("--delays-ms", nargs="+", type=float, default=[0, 1, 2, 5, 10, 20])
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args(argv)
    print(f"{'policy':<24} {'delay ms':>8} {'RMS m':>8}  end")
    for policy in args.policies:
        for delay_ms in args.delays_ms:
            s = fly_through_relay(policy, delay_ms / 1000.0, args.duration)
            rms = s.get("rms_position_error_m", float("nan"))
            print(f"{policy:<24} {delay_ms:>8g} {rms:>8.3f}  {s.get('end_reason')}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
