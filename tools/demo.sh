#!/usr/bin/env bash
# The main job, from a fresh machine: set up .venv and install; train a hover policy for PX4's
# x500 with ARS (seconds; collective thrust and body rates, with a random action delay); start
# the built-in vehicle as a PX4-like MAVLink autopilot; fly the policy through the MAVLink pilot
# (arm, take off, OFFBOARD, land, disarm); write out/flight.rrd and the flight-summary PNG; then,
# where the PX4 SITL binary is (ARSQUAD_PX4, or ../shared/autopilots/px4/bin/px4), fly the same
# policy on real PX4 with arsquad's physics (out/px4-flight.rrd); stop everything it started.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$ROOT"
mkdir -p out
rm -rf out/run
echo "== 1. train: ARS from a zero policy until 95% of 100 randomised hover episodes succeed"
arsquad train hover-x500-ctbr --until-success --out out/run
echo
echo "== 2. evaluate it in pure simulation on 100 fresh randomised episodes"
arsquad eval out/run/policy.yaml --episodes 100 --randomize --seed 1
echo
PORT=$(python -c 'import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
echo "== 3. the built-in vehicle speaks MAVLink like PX4 (udp 127.0.0.1:$PORT); the pilot flies the policy"
arsquad sim --vehicle x500 --mavlink "udpout:127.0.0.1:$PORT" --duration 300 > out/sim.log 2>&1 &
SIM_PID=$!
PX4_PID=
stop() {
    for pid in $SIM_PID $PX4_PID; do kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; done
}
trap stop EXIT
arsquad fly out/run/policy.yaml --connect "udpin://127.0.0.1:$PORT" --duration 10 \
    --rrd out/flight.rrd --plot out/flight.png
kill $SIM_PID 2>/dev/null || true
echo
echo "recording:      out/flight.rrd   view it with: arsquad view out/flight.rrd"
echo "flight summary: out/flight.png   training figures: arsquad plot out/run"
PX4="${ARSQUAD_PX4:-$ROOT/../shared/autopilots/px4/bin/px4}"
if [ -x "$PX4" ]; then
    echo
    echo "== 4. real PX4 SITL ($PX4) on arsquad's x500 physics, in lockstep at 2x; the same policy flies it"
    arsquad sitl px4 --vehicle x500 --px4 "$PX4" --speed 2 --duration 600 > out/sitl-px4.log 2>&1 &
    PX4_PID=$!
    arsquad fly out/run/policy.yaml --connect udpin://127.0.0.1:14540 --heartbeat-wait 30 --duration 10 \
        --rrd out/px4-flight.rrd
    echo "recording:      out/px4-flight.rrd   (PX4's side: out/sitl-px4.log)"
else
    echo
    echo "(no PX4 SITL binary at $PX4: set ARSQUAD_PX4 to fly the policy on real PX4 too)"
fi
