#!/usr/bin/env bash
# GPU benchmarks behind docs/benchmarks/*.json. Run from the repo root with the pinned stack importable;
# results go to ${OUT:-docs/benchmarks}.
set -uo pipefail
out=${OUT:-docs/benchmarks}
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
timeout 240 python scripts/bench_sim.py --device cuda --worlds 1024 4096 8192 --out "$out/sim.json" 2>&1 | grep -v '^Module' | tee "$out/bench.log"
timeout 90 python scripts/bench_motion.py --device cuda --cuda-graph --out "$out/motion.json" 2>&1 | grep -v '^Module' | tee -a "$out/bench.log"
[ -n "${SKIP_TRAIN_BENCH:-}" ] || timeout 150 python scripts/bench_train.py --device cuda --num-envs 4096 --iterations 10 --expert ${BENCH_EXPERT:-trashcan} \
  ${BENCH_CORPUS:+--corpus $BENCH_CORPUS} --output "$out/stage1_train.json" 2>&1 | grep -v '^Module' | tee -a "$out/bench.log"
