#!/usr/bin/env bash
# The main job, from a fresh machine: sets up .venv, installs, then simulates a hover flight of
# the paper's vehicle and writes its flight-summary figure to out/.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$ROOT"
mkdir -p out
arsquad vehicles
echo
arsquad rollout --task hover --vehicle udacity --control motors --action hover --duration 10 \
    --plot out/flight.png
echo
echo "flight-summary figure: out/flight.png"
