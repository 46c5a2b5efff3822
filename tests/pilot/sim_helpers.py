"""Helpers for the pilot tests (and tools/bench_pilot.py): free ports, `arsquad sim` as a
subprocess (always stopped). Not a conftest: tests/autopilot has the `conftest` module name."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import contextlib
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def free_udp_port() -> int:
    """A UDP port free on 127.0.0.1 (never 14540/14550)."""
    rng = random.Random()
    for _ in range(200):
        port = rng.randrange(20000, 60000)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        return port
    raise RuntimeError("no free UDP port")


@contextlib.contextmanager
def sim_process(port: int, *args: str, vehicle: str = "x500"):
    """`arsquad sim` sending to udp 127.0.0.1:port; stopped (and waited for) on exit."""
    cmd = [sys.executable, "-m", "arsquad.cli", "sim", "--vehicle", vehicle,
           "--mavlink", f"udpout:127.0.0.1:{port}", "--duration", "300", *args]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(0.3)
        if proc.poll() is not None:
            raise RuntimeError(f"sim exited at once: {proc.stdout.read()}")
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
