"""The pilot's speed: latency from telemetry received to setpoint sent, and lockstep flight speed.

    python tools/bench_pilot.py [--duration 20] [--policy policies/hover-x500-motors.yaml]

Starts `arsquad sim --lockstep` (a subprocess, loopback UDP), flies the policy with the pilot
in this process, and prints: p50/p99/max of the added latency (telemetry in -> setpoint out,
the pilot's own work: decode, frames, observation, act, encode, send), and simulated seconds per
wall second of the lockstep flight, without and with a Rerun recording written (the recording
is buffered during the flight and sent in columns after it). The latency ends when the setpoint
is handed to the OS; the time until sendto returns is shown too: on a busy machine the kernel
may run the receiving vehicle inside that call.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from arsquad.ars.evaluate import policy_spec  # noqa: E402
from arsquad.ars.policy import load  # noqa: E402
from bridge.pilot.pilot import Pilot, PilotConfig  # noqa: E402
from tests.pilot.sim_helpers import free_udp_port  # noqa: E402


def one_flight(policy_path: Path, duration_s: float, record: bool) -> dict:
    policy = load(policy_path)
    spec = policy_spec(policy, duration_s=duration_s)
    port = free_udp_port()
    sim = subprocess.Popen([sys.executable, "-m", "arsquad.cli", "sim", "--vehicle", policy.vehicle, "--lockstep",
                            "--mavlink", f"udpout:127.0.0.1:{port}", "--duration", "600"],
                           cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        time.sleep(0.5)
        pilot = Pilot(policy, spec.params, spec.task,
                      PilotConfig(connect=f"udpin:127.0.0.1:{port}", duration_s=duration_s, land_after=False),
                      log=lambda *_: None)  # fmt: skip
        pilot.open()
        try:
            pilot.connect_and_check()
            pilot.arm_and_take_off()
            t0 = time.perf_counter()
            reason, trace = pilot.fly_policy()
            if record:
                from arsquad.viz.recording import save_recording

                with tempfile.TemporaryDirectory() as tmp:
                    save_recording(Path(tmp) / "f.rrd", trace, spec.params, policy.control, spec.task.target_position_enu_m)
            wall = time.perf_counter() - t0
        finally:
            pilot.close()
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    lat = np.array(pilot.latencies) * 1e3
    lat_send = np.array(pilot.send_latencies) * 1e3
    sim_s = float(trace.time_s[-1] - trace.time_s[0])
    return {"reason": reason, "sim_s": sim_s, "wall_s": wall, "sim_per_wall": sim_s / wall,
            "p50_ms": float(np.percentile(lat, 50)), "p99_ms": float(np.percentile(lat, 99)),
            "max_ms": float(lat.max()), "n": len(lat),
            "send_p50_ms": float(np.percentile(lat_send, 50)), "send_p99_ms": float(np.percentile(lat_send, 99))}  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds under the policy")
    p.add_argument("--policy", default=str(ROOT / "policies" / "hover-x500-motors.yaml"))
    args = p.parse_args(argv)
    for record in (False, True):
        r = one_flight(Path(args.policy), args.duration, record)
        print(f"lockstep flight, recording {'on ' if record else 'off'}: {r['sim_s']:.1f} sim s in {r['wall_s']:.2f} wall s "
              f"= {r['sim_per_wall']:.1f} sim s per wall s ({r['reason']}); pilot latency over {r['n']} steps: "
              f"p50 {r['p50_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.3f} ms "
              f"(until sendto returned: p50 {r['send_p50_ms']:.3f} ms, p99 {r['send_p99_ms']:.3f} ms)")  # fmt: skip


if __name__ == "__main__":
    main()
