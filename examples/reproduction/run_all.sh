#!/usr/bin/env bash
# Every engine run behind docs/reports/reproduction.md, then every figure in docs/figures.
# Resumable: finished runs are skipped, so this can be stopped and started again.
#   bash examples/reproduction/run_all.sh            # from the repository root
# OUT (default out/reproduction) holds the run files and results tables, WORKERS
# (default 2) the Dask LocalCluster size. Coarse meshes (n = 6 and 8) sized for a
# 2-core CPU; for full resolution change [mesh] n (and dt_max) in the TOML files
# and pass --device cuda on a GPU.
set -uo pipefail
cd "$(dirname "$0")/../.."
EX=examples/reproduction
OUT=${OUT:-out/reproduction}
WORKERS=${WORKERS:-2}
mkdir -p "$OUT"

sweep() {  # sweep NAME [--set ...]: a failed run is recorded in the table and does not stop the rest
    local name=$1; shift
    warpsheet sweep "$EX/$name.toml" --out "$OUT/$name" --workers "$WORKERS" "$@" || echo "run_all: $name had failed runs (see its results.h5)"
}

stretched() {  # stretched N FILE: a flat stiff c = 1e-5 sheet stretched to l = 6 at Ca = 0.48 on the disc N
    [ -f "$2" ] || warpsheet run --set kb=inf --set c=1e-5 --set ca=0.48 --set mesh.n="$1" --set strain=20 \
        --set max_half_length=6 --set dt_max=2.5e-3 --set steady_tol=0 --set output_every=0.25 --quiet --out "$2"
}

sweep stiff_ramps
sweep stiff_mesh
sweep flexible_ca025
sweep flexible_above_critical
sweep above_critical_ramp
sweep map_compact
stretched 6 "$OUT/stretched_c1e-5_n6.h5"
sweep map_stretched --set initial="$OUT/stretched_c1e-5_n6.h5"
sweep flexible_ramps
stretched 8 "$OUT/stretched_c1e-5_n8.h5"
sweep transients
python "$EX/extend_critical.py" --data "$OUT" --workers "$WORKERS"
python "$EX/make_figures.py" --data "$OUT" --figures docs/figures
