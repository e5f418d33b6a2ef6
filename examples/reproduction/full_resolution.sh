#!/usr/bin/env bash
# The study at full resolution (n = 20, 841 nodes), CPU, float64: every run behind the
# "Full resolution" section of docs/reproduction.md, then its numbers and figures.
#   bash examples/reproduction/full_resolution.sh            # from the repository root
#   SCALE=4 bash examples/reproduction/full_resolution.sh    # 4x the wall-time budget per run
# Resumable: finished runs are skipped, and a run that its wall-time budget stopped is
# continued from its checkpoint by the next call (so a larger SCALE extends it). One run
# at a time, in the order below (n20/budget_run.py has the budgets).
# OUT (default out/n20) holds the run files and results tables.
set -uo pipefail
cd "$(dirname "$0")/../.."
EX=examples/reproduction
OUT=${OUT:-out/n20}
PY=${PY:-python}
WARPSHEET=${WARPSHEET:-warpsheet}
SCALE=${SCALE:-1.25}
mkdir -p "$OUT/tolerance_check"
# The KB = 1e-3 taco at rtol 1e-6 to strain 37: the tolerance check, and the start of
# n20/taco_continue.toml (which reads this file's last frame).
TACO6="$OUT/tolerance_check/kb=0.001_seed=1_rtol1e-6.h5"
[ -f "$TACO6" ] || $WARPSHEET run --set ca=0.25 --set kb=1e-3 --set c=0 --set seed=1 --set perturb=1e-3 --set mesh.n=20 \
    --set strain=37 --set integrator=bs32 --set rtol=1e-6 --set atol=1e-8 --set output_every=0.25 --set steady_tol=1e-4 \
    --set steady_window=5 --set max_half_length=20 --quiet --out "$TACO6"
# item 2 (n = 20, seed 1) and its continued taco, item 3 and its check, the stiff flat
# state, item 7 (coarser tacos), item 9 (stiff branches, flexible map), item 2's seeds (n = 8,
# and seeds 2 and 3 of KB = 1e-3 at n = 20)
$PY "$EX/n20/budget_run.py" --out "$OUT" --scale "$SCALE" \
    flexible_ca025 taco_continue above_critical stiff_ca04_check stiff_ca025 taco_mesh viscosity_stiff map_compact \
    flexible_ca025_seeds kappa flexible_ca025_seeds_n20
if [ "${1:-}" != "--runs-only" ]; then
    $PY "$EX/full_resolution.py" --data "$OUT" --figures docs/figures
fi
