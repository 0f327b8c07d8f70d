#!/usr/bin/env bash
# Train the Stage-I experts named in $EXPERTS (default: locomotion trashcan) concurrently on one GPU (one
# 4096-env run leaves it partly idle), each for at most $SECONDS_PER_EXPERT s of wall time (SIGINT at the end:
# the run saves its checkpoint), then evaluate each policy (EVAL=0 skips) and copy policy, newest checkpoint,
# eval JSON and one tarball of logs + TensorBoard events to $OUT (≤ 8 files for two experts). RESUME=1 continues /tmp/runs/<expert> from its newest model_*.pt.
# Extra train.py overrides: $TRAIN_ARGS (e.g. "ppo.init_noise_std=0.5 env.action_scale=0.25").
set -uo pipefail
out=${OUT:-/tmp/out}
mkdir -p "$out"
dev=${DEVICE:-cuda}
train_one() {
  local e=$1 run=/tmp/runs/$1 extra=""
  if [ -n "${RESUME:-}" ]; then
    local last
    last=$(ls -t "$run"/model_*.pt 2>/dev/null | head -n 1)
    [ -n "$last" ] && extra="resume=$last"
  fi
  timeout -s INT "${SECONDS_PER_EXPERT:-270}" python scripts/train.py stage=1 expert="$e" device="$dev" \
    num_envs="${NUM_ENVS:-4096}" max_iterations="${MAX_ITERS:-100000}" save_interval="${SAVE_INTERVAL:-25}" \
    run_dir="$run" corpus="${CORPUS:-data/corpus}" $extra ${TRAIN_ARGS:-} 2>&1 | grep -v '^Module' > "$out/train_$e.log"
  if [ "${EVAL:-1}" != 0 ] && [ -f "$run/policy.pt" ]; then
    timeout "${EVAL_SECONDS:-90}" python scripts/eval.py stage=1 expert="$e" checkpoint="$run/policy.pt" device="$dev" \
      corpus="${CORPUS:-data/corpus}" output="$out/eval_$e.json" 2>&1 | grep -v '^Module' | tail -n 15 > "$out/eval_$e.log"
  fi
  cp "$run/policy.pt" "$out/policy_$e.pt" 2>/dev/null
  local last
  last=$(ls -t "$run"/model_*.pt 2>/dev/null | head -n 1)
  [ -n "$last" ] && cp "$last" "$out/model_$e.pt"
}
for e in ${EXPERTS:-locomotion trashcan}; do train_one "$e" & done
wait
for e in ${EXPERTS:-locomotion trashcan}; do
  echo "== $e"; grep -E "Learning iteration|Mean episode length|Mean reward" "$out/train_$e.log" | tail -n 3
  python -c "import json,sys; r=json.load(open(sys.argv[1])); print({k: r[k] for k in ('success_rate','mean_body_pos_error_m','fall_rate','terminations')})" "$out/eval_$e.json" 2>/dev/null
done
# the device returns at most 8 files: logs and TensorBoard events travel as one tarball
mkdir -p /tmp/runs/_logs && mv "$out"/train_*.log "$out"/eval_*.log /tmp/runs/_logs/ 2>/dev/null
tar czf "$out/runs_logs.tgz" --exclude='*.pt' -C /tmp runs
ls -la "$out"
