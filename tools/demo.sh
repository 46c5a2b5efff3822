#!/usr/bin/env bash
# The main job, from a fresh machine: sets up .venv and installs, then trains a hover policy for
# PX4's x500 with ARS (seconds), evaluates it on 100 randomised episodes, and records a flight
# (Rerun .rrd and the flight-summary PNG) in out/.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$ROOT"
mkdir -p out
rm -rf out/run
echo "== train: ARS from a zero policy until 95% of 100 randomised hover episodes succeed"
arsquad train hover-x500-motors --until-success --out out/run
echo
echo "== evaluate the trained policy on 100 fresh randomised episodes"
arsquad eval out/run/policy.yaml --episodes 100 --randomize --seed 1 --rrd out/flight.rrd
arsquad plot out/run --out out
echo
echo "recording: out/flight.rrd   (view it with: arsquad view out/flight.rrd)"
echo "figures:   out/fig2_rewards.png out/fig3_flight.png out/fig8_trajectory.png"
