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
SCALE=${SCALE:-1.25}
mkdir -p "$OUT"
# item 2 (n = 20, seed 1), item 3, the stiff flat state, item 7 (coarser tacos),
# item 9 (stiff branches, flexible map), item 2's seeds (n = 8)
$PY "$EX/n20/budget_run.py" --out "$OUT" --scale "$SCALE" \
    flexible_ca025 above_critical stiff_ca025 taco_mesh viscosity_stiff map_compact flexible_ca025_seeds
if [ "${1:-}" != "--runs-only" ]; then
    $PY "$EX/full_resolution.py" --data "$OUT" --figures docs/figures
fi
