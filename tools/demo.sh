#!/usr/bin/env bash
# The main job, from a fresh machine: set up .venv and install; train a hover policy for PX4's
# x500 with ARS (seconds); start the built-in vehicle as a PX4-like MAVLink autopilot; fly the
# policy through the MAVLink pilot (arm, take off, OFFBOARD, land, disarm); write out/flight.rrd
# and the flight-summary PNG; stop everything it started.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$ROOT"
mkdir -p out
rm -rf out/run
echo "== 1. train: ARS from a zero policy until 95% of 100 randomised hover episodes succeed"
arsquad train hover-x500-motors --until-success --out out/run
echo
echo "== 2. evaluate it in pure simulation on 100 fresh randomised episodes"
arsquad eval out/run/policy.yaml --episodes 100 --randomize --seed 1
echo
PORT=$(python -c 'import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
echo "== 3. the built-in vehicle speaks MAVLink like PX4 (udp 127.0.0.1:$PORT); the pilot flies the policy"
arsquad sim --vehicle x500 --mavlink "udpout:127.0.0.1:$PORT" --duration 300 > out/sim.log 2>&1 &
SIM_PID=$!
trap 'kill $SIM_PID 2>/dev/null || true; wait $SIM_PID 2>/dev/null || true' EXIT
arsquad fly out/run/policy.yaml --connect "udpin://127.0.0.1:$PORT" --duration 10 \
    --rrd out/flight.rrd --plot out/flight.png
echo
echo "recording:      out/flight.rrd   view it with: arsquad view out/flight.rrd"
echo "flight summary: out/flight.png   training figures: arsquad plot out/run"
