#!/usr/bin/env bash
# The study at full resolution (n = 20, 841 nodes), CPU, float64: every run behind the
# "Full resolution" section of docs/reproduction.md, then its numbers and figures.
# Resumable: finished runs are skipped, so this can be stopped and started again.
#   bash examples/reproduction/full_resolution.sh       # from the repository root
# OUT (default out/n20) holds the run files and results tables. One run at a time
# (--workers 1): on a 2-core machine shared with other jobs.
set -uo pipefail
cd "$(dirname "$0")/../.."
EX=examples/reproduction
OUT=${OUT:-out/n20}
WARPSHEET=${WARPSHEET:-warpsheet}
PY=${PY:-python}
mkdir -p "$OUT"

sweep() {  # sweep NAME: a failed run is recorded in the table and does not stop the rest
    local name=$1; shift
    $WARPSHEET sweep "$EX/n20/$name.toml" --out "$OUT/$name" --workers 1 "$@" || echo "full_resolution: $name had failed runs (see its results.h5)"
}

sweep flexible_ca025           # item 2, seed 1: KB = 1e-3, 3e-4, 1e-4, 5e-3
sweep above_critical           # item 3: Ca = 0.4, KB = 5e-4 and the stiff sheet
sweep taco_mesh              # item 7: the taco on n = 8, 12, 16
sweep flexible_ca025_seeds     # item 2, seeds 2 and 3
sweep viscosity_stiff          # item 9: stiff branches, n = 8 and 12
sweep map_compact              # item 9: the flexible (Ca, KB) map, n = 8
if [ "${1:-}" != "--runs-only" ]; then
    $PY "$EX/full_resolution.py" --data "$OUT" --figures docs/figures
fi
