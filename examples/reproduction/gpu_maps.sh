#!/usr/bin/env bash
# The n = 20 stability maps' nonlinear runs as GPU ensembles (n20/gpu_ensemble.py --map), each
# sheet run by fixed-step RK4 to the steady test, then the kept results and their figures:
# - compact (c = 0): the 36 runs at KB = 3e-4 and 1e-3 (seeds 1 to 3), in legs to strain 550,
#   and the 24 cells at KB >= 2e-3 (seed 1), grouped so that each group's step is its sheets';
# - stretched (c = 1e-5): the 96 runs, four ensembles each with its own step (the step rule
#   takes the reference mesh's l_min and misses the squeezed elements of a stretched sheet).
#   STEADY=DIR bash examples/reproduction/gpu_maps.sh [compact] [stretched]   # from the repository root
# STEADY holds the flat and stretched steady states of examples/reproduction/stability.py's
# --work (runs/stability-n20; `gpu_ensemble.py --trim-steady` makes a copy small enough to
# carry). OUT (default out/gpu_maps) holds the full results; each JSON is kept with its
# trajectories thinned in RESULTS, as gpu_ensemble_CARD_map_*.json, which full_resolution.sh
# draws the maps from. Processes started together share the one GPU.
set -uo pipefail
cd "$(dirname "$0")/../.."
EX=examples/reproduction
PY=${PY:-python}
OUT=${OUT:-out/gpu_maps}
STEADY=${STEADY:-runs/stability-n20}
DEVICE=${DEVICE:-cuda:0}
CARD=${CARD:-h100}
RESULTS=${RESULTS:-$EX/n20/results}
mkdir -p "$OUT" "$RESULTS"
PARTS=${*:-compact stretched}
G="$PY $EX/n20/gpu_ensemble.py --device $DEVICE --steady-dir $STEADY"

keep() {  # keep MAP NAME...: thin OUT/NAME.json into RESULTS
    local map=$1; shift
    for name in "$@"; do
        $PY "$EX/n20/gpu_ensemble.py" --thin 2.5 "$OUT/$name.json" "$RESULTS/gpu_ensemble_${CARD}_map_${map}_n20${name#"$map"}.json"
    done
}

if [[ " $PARTS " == *" compact "* ]]; then
    LOW="--map compact --ca 0.1 0.15 0.2 0.25 0.3 0.35 --kb 3e-4 1e-3 --seeds 1 2 3"
    $G $LOW --strain 150 --out "$OUT/compact"
    $G $LOW --strain 350 --initial "$OUT/compact.npz" --out "$OUT/compact_more"
    $G $LOW --strain 550 --initial "$OUT/compact_more.npz" --out "$OUT/compact_more2"
    H="--map compact --seeds 1"
    $G $H --strain 20 --out "$OUT/compact_high_flat" \
        --cells 0.1,1e-2 0.15,1e-2 0.2,1e-2 0.25,1e-2 0.3,1e-2 0.35,1e-2 0.1,5e-3 &
    $G $H --strain 250 --out "$OUT/compact_high_kb5e-3" --cells 0.15,5e-3 0.2,5e-3 0.25,5e-3 0.3,5e-3 0.35,5e-3 0.1,3e-3 &
    $G $H --strain 250 --out "$OUT/compact_high_kb2e-3" --cells 0.15,3e-3 0.2,3e-3 0.25,3e-3 0.3,3e-3 0.35,3e-3 \
        0.1,2e-3 0.15,2e-3 0.2,2e-3 0.25,2e-3 0.3,2e-3 0.35,2e-3 &
    wait
    # the sheets still moving, on from where they stopped (--carry onto the same mesh)
    $G $H --strain 100 --carry "$OUT/compact_high_flat.npz" --out "$OUT/compact_high_flat_more" --cells 0.35,1e-2 0.1,5e-3
    $G $H --strain 600 --carry "$OUT/compact_high_kb2e-3.npz" --out "$OUT/compact_high_kb2e-3_more" \
        --cells 0.3,3e-3 0.35,3e-3 0.3,2e-3 0.35,2e-3
    NAMES="compact compact_more compact_more2 compact_high_flat compact_high_kb5e-3 compact_high_kb2e-3
           compact_high_flat_more compact_high_kb2e-3_more"
    keep compact $NAMES
    $PY "$EX/n20/gpu_ensemble.py" --plot-map docs/figures/reproduction-gpu-map-compact-n20.png \
        $(for name in $NAMES; do echo "$RESULTS/gpu_ensemble_${CARD}_map_compact_n20${name#compact}.json"; done)
fi

if [[ " $PARTS " == *" stretched "* ]]; then
    S="--map stretched --ca 0.38 0.4 0.42 0.45 0.47 0.5"
    $G $S --kb 1e-4 2e-4 --seeds 1 2 3 --dt 2e-3 --strain 300 --time-limit 230 --out "$OUT/stretched_kb1e-4_2e-4" &
    $G $S --kb 3e-4 5e-4 --seeds 1 2 3 --dt 2e-3 --strain 300 --time-limit 230 --out "$OUT/stretched_kb3e-4_5e-4" &
    $G $S --kb 1e-3 --seeds 1 2 3 --dt 1e-3 --strain 300 --time-limit 230 --out "$OUT/stretched_kb1e-3" &
    $G $S --kb 3e-3 --seeds 1 --dt 3e-4 --strain 100 --out "$OUT/stretched_kb3e-3"
    wait
    # the first three on from where they stopped
    $G $S --kb 1e-4 2e-4 --seeds 1 2 3 --dt 2e-3 --strain 600 --time-limit 400 \
        --initial "$OUT/stretched_kb1e-4_2e-4.npz" --out "$OUT/stretched_kb1e-4_2e-4_more" &
    $G $S --kb 3e-4 5e-4 --seeds 1 2 3 --dt 2e-3 --strain 600 --time-limit 400 \
        --initial "$OUT/stretched_kb3e-4_5e-4.npz" --out "$OUT/stretched_kb3e-4_5e-4_more" &
    $G $S --kb 1e-3 --seeds 1 2 3 --dt 1e-3 --strain 600 --time-limit 400 \
        --initial "$OUT/stretched_kb1e-3.npz" --out "$OUT/stretched_kb1e-3_more" &
    wait
    NAMES="stretched_kb1e-4_2e-4 stretched_kb3e-4_5e-4 stretched_kb1e-3 stretched_kb3e-3 stretched_kb1e-4_2e-4_more
           stretched_kb3e-4_5e-4_more stretched_kb1e-3_more"
    keep stretched $NAMES
    $PY "$EX/n20/gpu_ensemble.py" --plot-map docs/figures/reproduction-gpu-map-stretched-n20.png \
        $(for name in $NAMES; do echo "$RESULTS/gpu_ensemble_${CARD}_map_stretched_n20${name#stretched}.json"; done)
fi
