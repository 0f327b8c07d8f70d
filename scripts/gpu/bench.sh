#!/usr/bin/env bash
# GPU benchmarks behind docs/benchmarks/*.json. Run from the repo root with the pinned stack importable;
# results go to ${OUT:-docs/benchmarks}. Per-benchmark time limits: SIM_T, MOTION_T, TRAIN_T (s);
# SKIP_TRAIN_BENCH=1 skips the PPO throughput run; BENCH_CORPUS=DIR uses a real corpus for it.
set -uo pipefail
out=${OUT:-docs/benchmarks}
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
# correctness first (its first MJWarp step compiles kernels for about a minute on a fresh host); stop on failure
timeout "${CHECK_T:-300}" python scripts/gpu/check_cuda.py 2>&1 | grep -v '^Module' | tee "$out/check_cuda.log"
if [ "${PIPESTATUS[0]}" != 0 ]; then echo "check_cuda failed or timed out: no benchmarks run" >&2; exit 1; fi
timeout "${SIM_T:-240}" python scripts/bench_sim.py --device cuda --worlds 1024 4096 8192 --steps "${SIM_STEPS:-200}" \
  --out "$out/sim.json" 2>&1 | tee "$out/bench.log"
timeout "${MOTION_T:-90}" python scripts/bench_motion.py --device cuda --cuda-graph --out "$out/motion.json" 2>&1 | tee -a "$out/bench.log"
if [ -z "${SKIP_TRAIN_BENCH:-}" ]; then
  timeout "${TRAIN_T:-150}" python scripts/bench_train.py --device cuda --num-envs 4096 --iterations "${TRAIN_ITERS:-10}" \
    --warmup 2 --expert "${BENCH_EXPERT:-trashcan}" ${BENCH_CORPUS:+--corpus $BENCH_CORPUS} \
    --output "$out/stage1_train.json" 2>&1 | tee -a "$out/bench.log"
fi
