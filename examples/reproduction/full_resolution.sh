#!/usr/bin/env bash
# The study at full resolution (n = 20, 841 nodes), CPU, float64: every run behind the
# "Full resolution" section of docs/reports/reproduction.md, then its numbers and figures.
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
# item 2 to a steady state: every seeds run that stopped at its strain limit, continued in
# legs of 100 strain to 400 in all (n20/steady_continue.py; resumable)
$PY "$EX/n20/steady_continue.py" "$OUT"/flexible_ca025_seeds_n20/runs/*.h5 "$OUT"/flexible_ca025/runs/*.h5 \
    --out "$OUT/steady" --leg 100 --until 400
# KB = 1e-4: seed 1 on to 600; seeds 2 and 3 from 400 at rtol 1e-5 (does a tighter rtol pass the test?)
$PY "$EX/n20/steady_continue.py" "$OUT"/flexible_ca025/runs/kb=0.0001_seed=1__*.h5 --out "$OUT/steady" --leg 100 --until 600
for s in 2 3; do
    $PY "$EX/n20/steady_continue.py" "$OUT/steady/seed=${s}_kb=0.0001__to400.h5" --out "$OUT/steady_rtol1e-5" \
        --leg 40 --until 440 --set rtol=1e-5 --set atol=1e-9
done
# items 1 and 9, stiff sheets by continuation (docs/reports/continuation.md): every branch of c = 0, 1e-5
# and 5e-5 with its spectra, the time-stepping checks, the half-turn branch carried to n = 14
# and 28, and the viscosity along every branch (out/branch_points; resumable per stage)
for c in 0 1e-5 5e-5; do
    $PY "$EX/branch_points.py" --n 20 --c $c --stages trace,rk4 --trace-corrector-iter 20
done
$PY "$EX/branch_points.py" --n 20 --c 0 1e-5 5e-5 --stages rk4 --rk4-strain 60 --rk4-integrator bs32 --rk4-redo-unsettled
$PY "$EX/branch_points.py" --n 20 --c 5e-5 --stages asymmetric
$PY "$EX/branch_points.py" --n 20 --c 1e-5 5e-5 --stages confirm
$PY "$EX/branch_points.py" --n 14 --c 1e-5 --stages carried
$PY "$EX/branch_points.py" --n 28 --c 1e-5 --stages carried --carry-relax-strain 30 --carry-corrector-iter 30
# item 6, flexible bifurcation diagrams: ramps up in Ca at KB = 2e-3, 1e-3 and 3e-4 (about 1.5 h),
# and the KB = 3e-4 ramp continued from its last state (flexible_ramps_high.toml reads it from
# out/n20, so OUT must be out/n20 for it)
$WARPSHEET sweep "$EX/n20/flexible_ramps.toml" --out "$OUT/flexible_ramps" --workers 1
$WARPSHEET sweep "$EX/n20/flexible_ramps_high.toml" --out "$OUT/flexible_ramps_high" --workers 1
# ... KB = 5e-3 up from its steady Ca = 0.25 taco (about 2 h of one core), and the ramps down
# from the stretched states the KB = 1e-3, 3e-4 and 2e-3 ramps reached (40 to 60 min each)
# and the KB = 5e-3 ramp down from the stretched state its up ramp reached at Ca 0.41 (about 1.5 h)
for name in flexible_ramps_kb5e-3 flexible_ramps_down_kb1e-3 flexible_ramps_down_kb3e-4 flexible_ramps_down_kb2e-3 \
        flexible_ramps_down_kb5e-3; do
    $WARPSHEET sweep "$EX/n20/$name.toml" --out "$OUT/$name" --workers 1
done
# the KB = 5e-3 down ramp's 0.345 step, next to the stiff fold, was still falling at its 40-strain
# limit: 80 strain more (about 30 min) show whether it collapses
$PY "$EX/n20/steady_continue.py" "$OUT"/flexible_ramps_down_kb5e-3/ramps/*/refine-006-0_ca=0.345.h5 \
    --out "$OUT/flexible_ramps_down_kb5e-3/continued" --leg 40 --until 120
# the other brackets whose on-branch end was still moving at its strain limit (ramp.py's
# "unsettled"): each such step run on in legs of 40 strain, to the steady test or a total
# strain (about 1 h in all)
check() {  # NAME, the step file (a glob under OUT), the total strain at which to give up
    $PY "$EX/n20/steady_continue.py" "$OUT"/$2 --out "$OUT/bracket_checks/$1" --leg 40 --until $3
}
check up_kb5e-3 'flexible_ramps_kb5e-3/ramps/*/refine-004-0_ca=0.395.h5' 140
check up_kb2e-3 'flexible_ramps/ramps/up_kb=0.002__*/step-007_ca=0.42.h5' 140
check up_kb1e-3 'flexible_ramps/ramps/up_kb=0.001__*/step-007_ca=0.42.h5' 140
check up_high 'flexible_ramps_high/ramps/*/step-000_ca=0.44.h5' 220
check down_kb2e-3 'flexible_ramps_down_kb2e-3/ramps/*/step-004_ca=0.35.h5' 200
check down_kb3e-4 'flexible_ramps_down_kb3e-4/ramps/*/refine-009-0_ca=0.355.h5' 120
# item 3 from folded starts: KB = 5e-4 at Ca = 0.4 from three steady Ca = 0.25 folds, each
# continued to the steady test or 380 strain (about 20 min)
$WARPSHEET sweep "$EX/n20/above_critical_folded.toml" --out "$OUT/above_critical_folded" --workers 1
$PY "$EX/n20/steady_continue.py" "$OUT"/above_critical_folded/runs/*.h5 --out "$OUT/above_critical_folded/continued" \
    --leg 40 --until 380
# items 4 and 5: the compact stability map at n = 20 with its time-stepping markers (seeds 1 to 3
# at KB <= 1e-3, seed 1 up to KB = 5e-3; about 2.5 h of one core; cached in runs/stability-n20),
# then the runs still flat after 20 strain (the KB = 5e-3 column, about 1.5 h, and Ca 0.1 at
# KB = 3e-3) continued to the steady test, and the map drawn again with those final shapes
MAP_OUT=docs/stability/n20
[ "${1:-}" != "--runs-only" ] || MAP_OUT=runs/stability-n20
MAP_ARGS="compact --map-mesh 20 --map-grid 6x6 --map-run-seeds 1,2,3 --map-run-seeds-kb-max 1e-3"
$PY examples/reproduction/stability.py $MAP_ARGS --work runs/stability-n20 --out runs/stability-n20
$PY "$EX/n20/steady_continue.py" runs/stability-n20/run-compact-ca0.{35,3,25,2,15}-kb0.005-n20-strain20.h5 \
    --out "$OUT/map_kb5e-3_steady" --leg 40 --until 200 --set steady_tol=1e-4 --set steady_window=5
$PY "$EX/n20/steady_continue.py" runs/stability-n20/run-compact-ca0.1-kb0.003-n20-strain20.h5 \
    --out "$OUT/map_kb3e-3_steady" --leg 40 --until 100 --set steady_tol=1e-4 --set steady_window=5
# ... and the folded runs of the KB = 3e-3 and 2e-3 columns, in legs of 40 strain (about 1.5 h)
$PY "$EX/n20/steady_continue.py" runs/stability-n20/run-compact-ca0.{35,3,25,2,15}-kb0.003-n20-strain20.h5 \
    --out "$OUT/map_kb3e-3_steady" --leg 40 --until 200 --set steady_tol=1e-4 --set steady_window=5
$PY "$EX/n20/steady_continue.py" runs/stability-n20/run-compact-ca0.{35,3,25,2,15,1}-kb0.002-n20-strain20.h5 \
    --out "$OUT/map_kb2e-3_steady" --leg 40 --until 100 --set steady_tol=1e-4 --set steady_window=5
# ... and the KB <= 1e-3 runs (seeds 1 to 3, folded by strain 20) to strain 140 (about 2 h of one
# core per seed set; `full_resolution.py --only map_low_kb` draws them)
for kb in 0.0003 0.001; do
  $PY "$EX/n20/steady_continue.py" runs/stability-n20/run-compact-ca0.{1,15,2,25,3,35}-kb$kb-n20-strain20.h5 \
      --out "$OUT/map_low_kb${kb}_seed1" --leg 40 --until 140 --set steady_tol=1e-4 --set steady_window=5
  $PY "$EX/n20/steady_continue.py" runs/stability-n20/run-compact-ca0.{1,15,2,25,3,35}-kb$kb-n20-strain20-seed{2,3}.h5 \
      --out "$OUT/map_low_kb${kb}_seeds23" --leg 40 --until 140 --set steady_tol=1e-4 --set steady_window=5
done
# ... KB = 3e-4 on to strain 260, and the KB = 1e-3 roll still moving at 140 (about 50 min on
# 2 cores; the steady test allows a chattering dipole, warpsheet.runner.settled_with_noise)
A="--leg 40 --until 260 --set steady_tol=1e-4 --set steady_window=5"
$PY "$EX/n20/steady_continue.py" runs/stability-n20/run-compact-ca0.{1,15,2,25,3,35}-kb0.0003-n20-strain20.h5 \
    --out "$OUT/map_low_kb0.0003_seed1" $A
$PY "$EX/n20/steady_continue.py" runs/stability-n20/run-compact-ca0.{1,15,2,25,3,35}-kb0.0003-n20-strain20-seed{2,3}.h5 \
    --out "$OUT/map_low_kb0.0003_seeds23" $A
$PY "$EX/n20/steady_continue.py" runs/stability-n20/run-compact-ca0.3-kb0.001-n20-strain20-seed3.h5 \
    --out "$OUT/map_low_kb0.001_seeds23" $A
# why settled tacos missed the steady test: rim contact, and the test replayed on every chain
$PY "$EX/n20/settled_chains.py" "$OUT"/map_low_kb* --table docs/stability/n20/settled-chains.md
# ... and that the dipole's scatter is not the integrator's: 4 strain more at rtol 1e-4 and 1e-5
for r in 1e-4 1e-5; do
  $PY "$EX/n20/steady_continue.py" "$OUT/map_low_kb0.001_seed1/run-compact-ca0.1-kb0.001-n20-strain20__to140.h5" \
      --out "$OUT/rtol_check_$r" --leg 4 --until 144 --set rtol=$r --set atol=$($PY -c "print($r * 1e-4)")
done
$PY "$EX/n20/settled_chains.py" "$OUT"/rtol_check_1e-4 "$OUT"/rtol_check_1e-5
# the taco at Ca = 0.3, KB = 1e-2 is on the neutral curve: spectra of two neighbouring cells (about 10 min)
$PY "$EX/n20/neutral_taco.py" --work runs/stability-n20
$PY examples/reproduction/stability.py $MAP_ARGS --work runs/stability-n20 --out "$MAP_OUT" --map-continued "$OUT/map_kb5e-3_steady" \
    --map-continued "$OUT/map_kb3e-3_steady" --map-continued "$OUT/map_kb2e-3_steady"
# ... and drawn again with the final shapes of the GPU ensembles as its markers (gpu_maps.sh
# makes n20/results/gpu_ensemble_h100_map_compact_n20*.json; map-compact-runs.md keeps the CPU runs' record)
$PY examples/reproduction/stability.py $MAP_ARGS --map-no-spectra --work runs/stability-n20 --out "$MAP_OUT" \
    $(for s in "" _more _more2 _high_flat _high_kb5e-3 _high_kb2e-3 _high_flat_more _high_kb2e-3_more; do
      echo --map-final examples/reproduction/n20/results/gpu_ensemble_h100_map_compact_n20$s.json; done)
# items 4 and 5 for the stretched c = 1e-5 states: the stiff sheet at Ca = 0.5 from rest, each Ca's
# stretched steady state from it (157 s), the 36 spectra in two processes (KB <= 5e-4, and 1e-3 and
# 3e-3: 1048 s and 2362 s), the runs (seeds 1 to 3 at KB <= 1e-3, seed 1 at 3e-3; about 1.5 h
# of one core), the KB = 1e-4 column again on n = 14 and 17 (the n = 14 map's fast bend checked;
# 2 and 3 min) and the leading rates checked from amplitude 1e-6 (stretched_rate_check.py, 8 min)
S_ARGS="stretched --map-mesh 20 --map-grid 6x6 --work runs/stability-n20"
$PY examples/reproduction/stability.py $S_ARGS --no-map-runs --map-no-spectra --out runs/stability-n20
$PY examples/reproduction/stability.py $S_ARGS --no-map-runs --map-spectra-kb 1e-4,2e-4,3e-4,5e-4 --out runs/stability-n20 &
$PY examples/reproduction/stability.py $S_ARGS --no-map-runs --map-spectra-kb 1e-3,3e-3 --out runs/stability-n20
wait
$PY examples/reproduction/stability.py $S_ARGS --map-no-spectra --map-run-kb-max 5e-4 --map-run-seeds 1,2,3 --out runs/stability-n20 &
$PY examples/reproduction/stability.py $S_ARGS --map-no-spectra --map-run-kb-min 1e-3 --map-run-seeds 1,2,3 \
    --map-run-seeds-kb-max 1e-3 --out runs/stability-n20
wait
for n in 14 17; do
    $PY examples/reproduction/stability.py stretched --map-mesh $n --map-grid 6x6 --no-map-runs --map-spectra-kb 1e-4 \
        --work runs/stability-n$n --out runs/stability-n$n
done
$PY "$EX/n20/stretched_rate_check.py" --work runs/stability-n20
# the KB = 1e-3 runs, still flat at strain 20 (their modes grow at +0.09 to +0.15), seed 1 to strain 100
# (2 x 3 chains, about 25 min)
for half in "a:0.38 0.4 0.42" "b:0.45 0.47 0.5"; do
    $PY "$EX/n20/steady_continue.py" $(for ca in ${half#*:}; do echo runs/stability-n20/run-stretched-ca$ca-kb0.001-n20-strain20.h5; done) \
        --out "$OUT/stretched_kb1e-3_${half%%:*}" --leg 40 --until 100 --set steady_tol=1e-4 --set steady_window=5 &
done
wait
# ... and seed 1 of every KB <= 5e-4 cell to strain 140 (2 x 12 chains; 60 in about 15 min, 140 in 40 more)
for half in "c:0.0001 0.0002" "d:0.0003 0.0005"; do
    $PY "$EX/n20/steady_continue.py" $(for kb in ${half#*:}; do for ca in 0.38 0.4 0.42 0.45 0.47 0.5; do
        echo runs/stability-n20/run-stretched-ca$ca-kb$kb-n20-strain20.h5; done; done) \
        --out "$OUT/stretched_seed1_${half%%:*}" --leg 40 --until 140 --set steady_tol=1e-4 --set steady_window=5 &
done
wait
# ... seeds 2 and 3 of the KB = 1e-3 cells to strain 100 (12 chains, about 90 min of one core), and
# (below) of the KB <= 5e-4 cells (2 x 24 chains, about 70 min)
$PY "$EX/n20/steady_continue.py" $(for s in 2 3; do for ca in 0.38 0.4 0.42 0.45 0.47 0.5; do
    echo runs/stability-n20/run-stretched-ca$ca-kb0.001-n20-strain20-seed$s.h5; done; done) \
    --out "$OUT/stretched_kb1e-3_seeds23" --leg 40 --until 100 --set steady_tol=1e-4 --set steady_window=5
for s in 2 3; do
    $PY "$EX/n20/steady_continue.py" $(for kb in 0.0001 0.0002 0.0003 0.0005; do for ca in 0.38 0.4 0.42 0.45 0.47 0.5; do
        echo runs/stability-n20/run-stretched-ca$ca-kb$kb-n20-strain20-seed$s.h5; done; done) \
        --out "$OUT/stretched_seed$s" --leg 40 --until 100 --set steady_tol=1e-4 --set steady_window=5 &
done
wait
STRETCHED_OUT=docs/stability/n20
[ "${1:-}" != "--runs-only" ] || STRETCHED_OUT=runs/stability-n20
$PY examples/reproduction/stability.py $S_ARGS --map-no-spectra --map-run-seeds 1,2,3 --map-run-seeds-kb-max 1e-3 --out "$STRETCHED_OUT" \
    --map-continued "$OUT/stretched_kb1e-3_a" --map-continued "$OUT/stretched_kb1e-3_b" \
    --map-continued "$OUT/stretched_seed1_c" --map-continued "$OUT/stretched_seed1_d" \
    --map-continued "$OUT/stretched_seed2" --map-continued "$OUT/stretched_seed3" \
    --map-continued "$OUT/stretched_kb1e-3_seeds23"
# The map drawn again with the final shapes of the GPU ensembles as its markers (gpu_maps.sh makes
# n20/results/gpu_ensemble_h100_map_stretched_n20_*.json; map-stretched-runs.md keeps the CPU runs):
$PY examples/reproduction/stability.py $S_ARGS --map-no-spectra --out "$STRETCHED_OUT" \
    $(for s in kb1e-4_2e-4 kb3e-4_5e-4 kb1e-3 kb3e-3 kb1e-4_2e-4_more kb3e-4_5e-4_more kb1e-3_more; do
      echo --map-final examples/reproduction/n20/results/gpu_ensemble_h100_map_stretched_n20_$s.json; done)
# what picks the shape where the GPU's strain-20 shape differs from the CPU's: four integrator settings, and
# the other mirror image of the stiff start (10 runs of 20 strain, about 30 min; stretched-selection-check.md)
$PY "$EX/n20/stretched_selection_check.py" --work runs/stability-n20
if [ "${1:-}" != "--runs-only" ]; then
    $PY "$EX/branch_points.py" --n 20 --c 0 1e-5 5e-5 --stages figures,viscosity,asym-figure --figures docs/figures
    $PY "$EX/full_resolution.py" --data "$OUT" --figures docs/figures
fi
