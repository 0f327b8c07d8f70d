#!/usr/bin/env bash
# Stage-I PPO scaling over GPUs of one host (issue 14): env steps/s at N = ${GPUS:-1 2 4} ranks of 4096 envs
# each, merged into ${OUTPUT:-docs/benchmarks/multigpu.json} with efficiency = sps(N) / (N * sps(1)) (goal >= 0.9).
# Run from the repo root with the pinned stack importable. NVLink multicast stays off (NCCL_NVLS_ENABLE=0).
# Env: NUM_ENVS (per rank), ITERS, WARMUP, BENCH_CORPUS=DIR (default: synthetic clips), DEVICE (cuda).
set -euo pipefail
export NCCL_NVLS_ENABLE=0 TORCH_SYMM_MEM_DISABLE_MULTICAST=1 NVSHMEM_DISABLE_NVLS=1
out=${OUTPUT:-docs/benchmarks/multigpu.json}
tmp=$(mktemp -d)
for n in ${GPUS:-1 2 4}; do
  timeout "${RUN_T:-900}" python -m torch.distributed.run --standalone --nproc_per_node="$n" \
    scripts/bench_train.py --backends warp --device "${DEVICE:-cuda}" --num-envs "${NUM_ENVS:-4096}" \
    --iterations "${ITERS:-10}" --warmup "${WARMUP:-2}" ${BENCH_CORPUS:+--corpus $BENCH_CORPUS} \
    --output "$tmp/n$n.json"
done
python - "$tmp" "$out" <<'EOF'
import json, subprocess, sys
from pathlib import Path
runs = []
for p in Path(sys.argv[1]).glob("n*.json"):  # one scripts/bench_train.py result per N
    r = json.loads(p.read_text())
    runs.append({k: r[k] for k in ("date", "device", "world_size", "num_envs_per_rank", "iterations", "torch")}
                | {"backend": r.get("backend"), "env_steps_per_s": r["results"][0]["train_env_steps_per_s"]})
runs.sort(key=lambda r: r["world_size"])
base = next((r["env_steps_per_s"] for r in runs if r["world_size"] == 1), None)
for r in runs:
    r["efficiency"] = round(r["env_steps_per_s"] / (r["world_size"] * base), 3) if base else None
commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
result = {"status": "measured", "commit": commit or None, "goal": "efficiency >= 0.9 at every N", "runs": runs}
Path(sys.argv[2]).parent.mkdir(parents=True, exist_ok=True)
Path(sys.argv[2]).write_text(json.dumps(result, indent=2) + "\n")
print(json.dumps(result, indent=2))
EOF
