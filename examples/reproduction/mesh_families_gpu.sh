#!/usr/bin/env bash
# The fine meshes of mesh_families.py on one GPU: WORKERS processes share the case lists
# through claim files, in order of worth; results are packed into $OUT/results.tar every
# 20 s, so a machine taken back mid-call still returns what was traced. Processes on one
# GPU take turns on it: a few, each with few BLAS threads, go further than many.
#   OUT=out WORKERS=8 [PREVIOUS=folds.jsonl] [WORK=dir] bash examples/reproduction/mesh_families_gpu.sh [JOB ...]
# Each JOB is one argument list of `mesh_families.py trace` (default: the list below).
set -u
OUT=${OUT:-out}; WORKERS=${WORKERS:-6}; LIMIT=${LIMIT:-560}; DEVICE=${DEVICE:-cuda:0}
WORK=${WORK:-$(mktemp -d)}; mkdir -p "$OUT" "$WORK"
export OMP_NUM_THREADS=${BLAS_THREADS:-2} OPENBLAS_NUM_THREADS=${BLAS_THREADS:-2} PYTHONUNBUFFERED=1 WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warp-cache} MPLBACKEND=Agg
script=examples/reproduction/mesh_families.py
{ date -Is; nvidia-smi --query-gpu=name,driver_version --format=csv,noheader 2>/dev/null
  python3 -c 'import sys, numpy, scipy, warp; print(sys.version.split()[0], "numpy", numpy.__version__, "scipy", scipy.__version__, "warp", warp.__version__)'; } > "$WORK/env.txt" 2>&1
cat "$WORK/env.txt"
# One process compiles the kernels first; the others then load them from the cache.
python3 $script trace --device "$DEVICE" --out "$WORK/warmup.jsonl" --meshes diamond:0 --n 4 --c 0 > "$WORK/warmup.log" 2>&1
SYM="diamond:0 diamond:45 hex:0/spacing"
ASYM="diamond:15 diamond:22.5 diamond:30 delaunay:0@1/spacing delaunay:0@2/spacing delaunay:0@3/spacing"
JOBS=("--n 56 --meshes $SYM --c 0" "--n 28 --meshes $ASYM --c 0" "--n 40 --meshes hex:0/spacing --c 0"
      "--n 28 40 --meshes $SYM --c 1e-5" "--n 80 --meshes diamond:0 diamond:45 --c 0" "--n 40 --meshes $ASYM --c 0"
      "--n 80 --meshes hex:0/spacing --c 0" "--n 56 --meshes $SYM --c 1e-5")
[ $# -gt 0 ] && JOBS=("$@")
worker() {
  local k=$1 log="$WORK/worker$1.log" out="$WORK/folds$1.jsonl"
  for job in "${JOBS[@]}"; do
    [ "$(date +%s)" -lt "$deadline" ] || break
    timeout $(( deadline - $(date +%s) )) python3 $script trace --device "$DEVICE" --claims "$WORK/claims" --out "$out" $job \
        >> "$log" 2>&1
  done
}
# Cases traced by an earlier call (PREVIOUS=FILE.jsonl, those that found their folds) are claimed up front.
if [ -n "${PREVIOUS:-}" ] && [ -f "$PREVIOUS" ]; then
  mkdir -p "$WORK/claims"
  python3 -c 'import json, sys; [open(sys.argv[2] + "/" + r["key"].replace(" ", "_").replace("/", "%"), "w")
              for r in map(json.loads, filter(str.strip, open(sys.argv[1]))) if r.get("ca_c") is not None]' "$PREVIOUS" "$WORK/claims"
fi
deadline=$(( $(date +%s) + LIMIT ))
pids=()
for k in $(seq 1 "$WORKERS"); do worker "$k" & pids+=($!); done
( while sleep 20; do tar -cf "$OUT/results.tar.tmp" -C "$WORK" . && mv "$OUT/results.tar.tmp" "$OUT/results.tar"; done ) &
packer=$!
wait "${pids[@]}"
kill $packer 2>/dev/null; wait $packer 2>/dev/null
tar -cf "$OUT/results.tar" -C "$WORK" .
cat "$WORK"/folds*.jsonl | wc -l; tail -n 3 "$WORK"/worker*.log
