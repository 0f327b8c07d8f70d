#!/usr/bin/env bash
# Train the Stage-I experts named in $EXPERTS (default: locomotion trashcan) one after another, each for at most
# $SECONDS_PER_EXPERT seconds of wall time (periodic atomic checkpoints; the timeout keeps the last good one),
# then copy each run's policy, newest checkpoint and logs to $OUT. RESUME=1 continues /tmp/runs/<expert>;
# EVAL=1 evaluates each policy (JSON inside runs_logs.tgz).
set -uo pipefail
out=${OUT:-/tmp/out}
mkdir -p "$out"
for e in ${EXPERTS:-locomotion trashcan}; do
  run=/tmp/runs/$e
  extra=""
  if [ -n "${RESUME:-}" ]; then
    last=$(ls -t "$run"/model_*.pt 2>/dev/null | head -n 1)
    [ -n "$last" ] && extra="resume=$last"
  fi
  timeout -s INT "${SECONDS_PER_EXPERT:-270}" python scripts/train.py stage=1 expert="$e" device="${DEVICE:-cuda}" \
    num_envs="${NUM_ENVS:-4096}" max_iterations="${MAX_ITERS:-100000}" save_interval="${SAVE_INTERVAL:-20}" \
    run_dir="$run" corpus="${CORPUS:-data/corpus}" $extra 2>&1 | grep -v '^Module' > "$out/train_$e.log"
  tail -n 12 "$out/train_$e.log"
  cp "$run/policy.pt" "$out/policy_$e.pt" 2>/dev/null
  last=$(ls -t "$run"/model_*.pt 2>/dev/null | head -n 1)
  [ -n "$last" ] && cp "$last" "$out/model_$e.pt"
  if [ -n "${EVAL:-}" ] && [ -f "$run/policy.pt" ]; then
    timeout "${EVAL_SECONDS:-60}" python scripts/eval.py stage=1 expert="$e" checkpoint="$run/policy.pt" device="${DEVICE:-cuda}" \
      corpus="${CORPUS:-data/corpus}" output="$run/eval_$e.json" 2>&1 | grep -v '^Module' | tail -n 15
  fi
done
tar czf "$out/runs_logs.tgz" --exclude='*.pt' -C /tmp runs -C "$out" $(cd "$out" && ls train_*.log)
rm -f "$out"/train_*.log
ls -la "$out"
