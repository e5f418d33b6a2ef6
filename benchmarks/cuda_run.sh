#!/usr/bin/env bash
# The GPU measurements of docs/performance.md (results under $OUT): both benchmarks on cuda:0,
# every path checked against the shortcut-free plain kernel on the same GPU (the "err" column).
# Needs Warp on PYTHONPATH; pykeops wheels in .whl/ are installed if present.
#   bash benchmarks/cuda_run.sh          # quick: what fits a short lease (~2.5 min)
#   MODE=full bash benchmarks/cuda_run.sh  # every size, tile and split width, pykeops (~8 min)
set -u
OUT=${OUT:-out}
MODE=${MODE:-quick}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/tmp/warp-cache
if [ "$MODE" = full ] && ls .whl/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl && export PYTHONPATH=$PYTHONPATH:/tmp/site
fi
{ date -Is; nvidia-smi --query-gpu=name,driver_version,clocks.sm,clocks.max.sm,clocks.mem,power.draw --format=csv;
  python3 -c 'import sys, numpy, scipy, warp; print(sys.version); print("numpy", numpy.__version__, "scipy", scipy.__version__, "warp", warp.__version__)';
  nproc; uptime; } > "$OUT/env.txt" 2>&1
if [ "$MODE" = full ]; then
  S_ARGS="--sizes 841,4141,16381,65161 --split-threads 16,32,64,128 --tiles 64,128,256 --split-max-n 70000"; S_T=170
  P_ARGS="--budget 3"; P_T=235
else
  S_ARGS="--sizes 841,16381,65161 --split-threads 32,128 --tiles 64,128,256 --split-max-n 70000 --no-keops --repeats 9"; S_T=150
  P_ARGS="--budget 1.5 --batches 1,16,64,256 --ensemble-kinds flexible-norep:256 --sizes 841,4141,16381,40000,99905"; P_T=115
fi
timeout $S_T python3 benchmarks/stokeslet.py --device cuda:0 $S_ARGS --json "$OUT/stokeslet_cuda.json" > "$OUT/stokeslet_cuda.log" 2>&1
echo "stokeslet rc=$?" >> "$OUT/env.txt"
timeout $P_T python3 benchmarks/step.py --device cuda:0 $P_ARGS --json "$OUT/step_cuda.json" > "$OUT/step_cuda.log" 2>&1
echo "step rc=$?" >> "$OUT/env.txt"
tail -n 30 "$OUT/stokeslet_cuda.log"; tail -n 40 "$OUT/step_cuda.log"; tail -n 3 "$OUT/env.txt"
