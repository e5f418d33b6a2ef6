#!/usr/bin/env bash
# Every GPU measurement of docs/performance.md, in one call of a short lease, in order of worth:
#   1. pytest -m cuda (every CUDA test), 2. where a step's time goes (benchmarks/profile_cuda.py;
#   also on a baseline tree packed as .baseline.tar.xz, when present), 3. the whole n = 20 runs
#   (benchmarks/full_run.py), 4. benchmarks/cuda_run.sh (Stokeslet pairs/s, RK4 step, ensembles, scaling).
# Results go to $WORK and are packed into $OUT/results.tar after every part, so a lease
# taken back mid-call still returns what was measured. Needs Warp on PYTHONPATH.
#   OUT=out bash benchmarks/cuda_session.sh [PARTS]     # PARTS: tests,profile,full,bench (default all)
# On the lent machine (no Warp there; 64 MiB per call holds the 9.5 MiB tree and half the kit):
#   here: ../shared/hooks/warp-device-kit .wk 1.20.1; xz -9 warp-clang.so > warp-clang.so.xz and split it so that
#         call 1 carries .wk/part1 + .whl + .wkc1/clang.a and call 2 .wk/part2 + .wkc2/clang.b (each < 64 MiB)
#   call 1: mkdir -p /root/wk && cp .wk/part1/* .wkc1/clang.a /root/wk/ &&
#           python3 -m pip install -q --no-index --no-deps --target /root/site .whl/*.whl
#   call 2 (within the 30 s the machine stays warm): cat /root/wk/piece.00 .wk/part2/piece.01 | tar -xJ -C /tmp &&
#           cat /root/wk/clang.a .wkc2/clang.b | xz -dc > /tmp/warp-kit/warp/bin/warp-clang.so &&
#           export PYTHONPATH=/tmp/warp-kit:/root/site:$PWD && OUT=$OUT bash benchmarks/cuda_session.sh
# (2026-12-22: pytest, psutil, tqdm and h5py are in the device image, so .whl is not needed; tomli_w is not,
# and examples/reproduction/n20/gpu_ensemble.py needs it to write its JSON: carry a copy of the tomli_w
# package as a folder, e.g. .tw/, and link it in: mkdir -p /tmp/tw && ln -sfn $PWD/.tw /tmp/tw/tomli_w, with
# /tmp/tw on PYTHONPATH. Call 1 then carries about 63.2 MiB of the 64 MiB on a 16.8 MB tree: little room is left.)
set -u
OUT=${OUT:-out}
PARTS=${1:-tests,profile,full,bench}
WORK=$(mktemp -d)
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warp-cache} MPLBACKEND=Agg
pack() { tar -cf "$OUT/results.tar" -C "$WORK" . ; }
{ date -Is; nvidia-smi --query-gpu=name,driver_version,clocks.sm,clocks.max.sm,clocks.mem,power.draw --format=csv
  python3 -c 'import sys, numpy, scipy, warp; print(sys.version); print("numpy", numpy.__version__, "scipy", scipy.__version__, "warp", warp.__version__)'
  nproc; grep -m1 "model name" /proc/cpuinfo; uptime
  python3 -c 'import time; t = time.perf_counter(); import warp; warp.init(); print("warp.init", round(time.perf_counter() - t, 2), "s", warp.get_cuda_devices())'
} > "$WORK/env.txt" 2>&1
cat "$WORK/env.txt"; pack
if [[ $PARTS == *tests* ]]; then
  timeout ${TEST_T:-200} python3 -m pytest -m cuda -v --durations=12 -p no:cacheprovider --junitxml="$WORK/junit_cuda.xml" \
      tests/test_cuda.py > "$WORK/pytest_cuda.log" 2>&1
  echo "pytest rc=$?" >> "$WORK/env.txt"; tail -n 25 "$WORK/pytest_cuda.log"; pack
fi
if [[ $PARTS == *profile* ]]; then
  timeout ${PROFILE_T:-150} python3 benchmarks/profile_cuda.py ${PROFILE_ARGS:---no-nondeterministic} --json "$WORK/profile_cuda.json" \
      > "$WORK/profile_cuda.log" 2>&1
  echo "profile rc=$?" >> "$WORK/env.txt"; grep -v "^    " "$WORK/profile_cuda.log"; pack
  if [ -f .baseline.tar.xz ]; then  # the same profile of an older tree, in the same call
    mkdir -p "$WORK/base" && tar -xJf .baseline.tar.xz -C "$WORK/base" && cp benchmarks/profile_cuda.py "$WORK/base/benchmarks/"
    (cd "$WORK/base" && PYTHONPATH=${PYTHONPATH/$PWD/$WORK/base} timeout ${BASE_T:-80} python3 benchmarks/profile_cuda.py \
        --precisions float64 --json "$WORK/profile_baseline.json") > "$WORK/profile_baseline.log" 2>&1
    echo "profile baseline rc=$?" >> "$WORK/env.txt"; grep -v "^    " "$WORK/profile_baseline.log"; pack
  fi
fi
if [[ $PARTS == *full* ]]; then
  timeout ${FULL_T:-110} python3 benchmarks/full_run.py --device cuda:0 --out "$WORK/full_cuda" > "$WORK/full_cuda.log" 2>&1
  echo "full_run rc=$?" >> "$WORK/env.txt"; cat "$WORK/full_cuda.log"; pack
fi
if [[ $PARTS == *bench* ]]; then
  OUT="$WORK/bench" timeout ${BENCH_T:-300} bash benchmarks/cuda_run.sh > "$WORK/cuda_run.log" 2>&1
  tail -n 60 "$WORK/cuda_run.log"; pack
fi
tail -n 4 "$WORK/env.txt"
