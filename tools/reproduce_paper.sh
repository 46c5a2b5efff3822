#!/usr/bin/env bash
# Regenerates every table and figure of docs/paper-reproduction.md, in the order the report
# measured them (about an hour on a 2-core machine). Each step is one command; run them one by
# one to redo a single table or figure. OUT holds the run folders (large); docs/ gets the tables
# and the small figures.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$ROOT"
OUT="${OUT:-runs/paper}"
GRID="step_size=0.015,0.03;noise=0.015,0.045;n_directions=16,32;top_directions=8,16"

# 1. the 100-seed study (both cores)
arsquad sweep hover-udacity-motors --seeds 100 --seed-range 0:1000 --rng-seed 0 --out "$OUT/sweep-hover"
# 2. hyperparameter sensitivity: 16 grid points x 3 seeds (the same seeds at every point)
arsquad sweep hover-udacity-motors --seeds 3 --seed-range 0:1000 --rng-seed 1 --grid "$GRID" --out "$OUT/sweep-grid"
# 3. baselines and arsquad's ARS under one protocol, one process, 5 seeds each
python tools/baselines.py --algos ddpg td3 ppo ars-sb3 arsquad --tasks hover takeoff --seeds 5 \
    --limit-s hover=20 takeoff=40 --out "$OUT/baselines"
# 4. the training episodes behind Figs. 4-7 (positions recorded), one DDPG and one ARS run
python tools/baselines.py --algos ddpg arsquad --tasks hover --seeds 1 --limit-s hover=120 --record --out "$OUT/fig-episodes"
# 4b. DDPG for the paper's full budget of 1000 hover episodes (Figs. 4 and 6; about 15 minutes)
python tools/baselines.py --algos ddpg --tasks hover --seeds 1 --limit-s hover=1500 --max-episodes 1000 --record --out "$OUT/ddpg-1000"
# 5. a takeoff policy for Fig. 8
python -m arsquad.cli train takeoff-udacity-motors --seed 1 --until-success --quiet --out "$OUT/takeoff-fig"
# 6. the figures and the committed tables
python tools/paper_figures.py --sweep "$OUT/sweep-hover" --grid "$OUT/sweep-grid" --baselines "$OUT/baselines" \
    --episodes "$OUT/fig-episodes" --ddpg-episodes "$OUT/ddpg-1000" --takeoff "$OUT/takeoff-fig" --out docs/figures
mkdir -p docs/results
for d in sweep-hover sweep-grid; do
    for f in runs.csv runs.md summary.csv summary.md sweep.json; do cp "$OUT/$d/$f" "docs/results/$d-$f"; done
done
for f in results.csv results.md summary.md baselines.json; do cp "$OUT/baselines/$f" "docs/results/baselines-$f"; done
for f in results.csv results.md; do cp "$OUT/ddpg-1000/$f" "docs/results/ddpg-1000-$f"; done
