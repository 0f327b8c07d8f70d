#!/usr/bin/env bash
# The pipeline runner on a GPU host (docs/pipeline.md): advances the committed results inside $BUDGET_S seconds,
# writing MANIFEST.json + one archive per step into $OUT (bring it back with `scripts/gpu/pipeline.py unpack`).
set -euo pipefail
cd "$(dirname "$0")/../.."
export OUT=${OUT:-/tmp/out} BUDGET_S=${BUDGET_S:-540}
nvidia-smi --query-gpu=name,memory.used,memory.total,utilization.gpu --format=csv,noheader 2>/dev/null || true
exec python scripts/gpu/pipeline.py run
