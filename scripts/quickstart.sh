#!/usr/bin/env bash
# Fresh machine → a trained (small) Stage-I expert: set up .venv, generate the default procedural corpus
# (~5 min on 2 cores), train the trashcan expert for a few minutes on CPU and evaluate it.
# On the CPU the sim runs on C MuJoCo (env.sim_backend=auto picks it; SIM_BACKEND=warp for MuJoCo-Warp's CPU
# device, ~10x slower); 64 envs x 150 iterations is ~230 k env steps.
# On a CUDA machine: DEVICE=cuda NUM_ENVS=4096 ITERS=1500 bash scripts/quickstart.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
. .venv/bin/activate
EXPERT=${EXPERT:-trashcan}
RUN=${RUN:-runs/quickstart/$EXPERT}
[ -f data/corpus/corpus.yaml ] || python scripts/make_data.py --out data/corpus
python scripts/train.py stage=1 expert="$EXPERT" device="${DEVICE:-cpu}" num_envs="${NUM_ENVS:-64}" \
  max_iterations="${ITERS:-150}" run_dir="$RUN" corpus=data/corpus env.sim_backend="${SIM_BACKEND:-auto}"
python scripts/eval.py stage=1 expert="$EXPERT" checkpoint="$RUN/policy.pt" device="${DEVICE:-cpu}"
echo "quickstart done: run directory $RUN (tensorboard --logdir $RUN)"
