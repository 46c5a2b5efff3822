#!/usr/bin/env bash
# Retrain the shipped policies in policies/ (each command is also in policies/README.md).
# Usage: bash tools/train_policies.sh [name ...]   (default: all of them)
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$ROOT"
names=("$@")
[ ${#names[@]} -gt 0 ] || names=(hover-udacity-motors hover-x500-motors hover-x500-ctbr hover-crazyflie-motors takeoff-udacity-motors
                                 hover-px4-sih-ctbr hover-ardupilot-quad-ctbr
                                 hover-x500-ctbr-robust hover-x500-motors-robust)
for name in "${names[@]}"; do
    rm -rf "runs/$name"
    case "$name" in
        *-robust) target=() ;;  # their config's own target in the randomised world (policies/README.md)
        *) target=(--target 1.0) ;;
    esac
    arsquad train "$name" --until-success "${target[@]}" --out "runs/$name" --quiet
    cp "runs/$name/policy.yaml" "policies/$name.yaml"
done
