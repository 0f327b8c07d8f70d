#!/usr/bin/env bash
# Fresh machine → the pipeline proven and two skills shown, on the CPU:
#  1. set up .venv, generate the default procedural corpus if data/corpus is missing (~5-10 min on 2 cores);
#  2. train the trashcan expert briefly on the CPU (64 envs x 150 iterations, ~230 k env steps: proves training
#     runs and writes a policy; it is far from tracking: the committed experts took ~1000 iterations x 4096 envs);
#  3. evaluate the committed GPU-trained experts (checkpoints/<expert>/policy.pt, checkpoints/MANIFEST.json) on
#     the CPU (C MuJoCo) over their first EVAL_CLIPS clips for EVAL_HORIZON seconds each, render the first clip
#     of each as a video during that rollout (MP4 with ffmpeg, else GIF), draw a per-clip picture
#     (scripts/plot_eval.py), compare with the committed GPU eval on the same clips and print where it all is.
# Measured (docs/ecosystem.md): steps 2-3 take ~8 min on 2 cores with the corpus present.
# Knobs: EXPERT, RUN, DEVICE, NUM_ENVS, ITERS, SIM_BACKEND (training); EXPERTS, EVAL_CLIPS, EVAL_HORIZON,
# VIDEO_SIZE, OUT (showcase). Software GL renders a frame in ~0.1-0.5 s: the horizon bounds the video's cost.
# On a CUDA machine: DEVICE=cuda NUM_ENVS=4096 ITERS=1500 bash scripts/quickstart.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
. .venv/bin/activate
STAMP=$(date +%Y%m%d_%H%M%S)
EXPERT=${EXPERT:-trashcan}
RUN=${RUN:-runs/quickstart/$STAMP/train_$EXPERT}
OUT=${OUT:-runs/quickstart/$STAMP/showcase}
EXPERTS=${EXPERTS:-trashcan locomotion}
EVAL_CLIPS=${EVAL_CLIPS:-8}
EVAL_HORIZON=${EVAL_HORIZON:-8}
read -r VW VH <<<"${VIDEO_SIZE:-320 240}"
[ -f data/corpus/corpus.yaml ] || python scripts/make_data.py --out data/corpus

echo "== 1/3 short CPU training of the $EXPERT expert (proves the pipeline) -> $RUN"
python scripts/train.py stage=1 expert="$EXPERT" device="${DEVICE:-cpu}" num_envs="${NUM_ENVS:-64}" \
  max_iterations="${ITERS:-150}" run_dir="$RUN" corpus=data/corpus env.sim_backend="${SIM_BACKEND:-auto}"

# offscreen GL for the videos: EGL (GPU or Mesa's software EGL), else OSMesa; none: the evals say "[video] skipped"
if [ -z "${MUJOCO_GL:-}" ]; then
  for gl in egl osmesa; do
    if MUJOCO_GL=$gl python -c "import mujoco; mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 8, 8)" \
        >/dev/null 2>&1; then export MUJOCO_GL=$gl; break; fi
  done
fi
echo "== 2/3 committed GPU-trained experts on the CPU: first $EVAL_CLIPS clips x ${EVAL_HORIZON} s each, video of the first (MUJOCO_GL=${MUJOCO_GL:-none})"
mkdir -p "$OUT"
REPORTS=()
for E in $EXPERTS; do
  CKPT=checkpoints/$E/policy.pt
  if [ ! -f "$CKPT" ]; then echo "note: $CKPT not found; skipping $E"; continue; fi
  python scripts/eval.py stage=1 expert="$E" checkpoint="$CKPT" device=cpu corpus=data/corpus \
    num_episodes="$EVAL_CLIPS" horizon_s="$EVAL_HORIZON" output="$OUT/eval_$E.json" video=true video_path="$OUT/$E.mp4" \
    video_width="$VW" video_height="$VH"
  REPORTS+=("$OUT/eval_$E.json")
done
[ ${#REPORTS[@]} -gt 0 ] || { echo "error: no committed expert checkpoint found under checkpoints/" >&2; exit 1; }

echo "== 3/3 per-clip picture"
python scripts/plot_eval.py "${REPORTS[@]}" --out "$OUT/per_clip.png"
python - "$OUT" "${REPORTS[@]}" <<'EOF'
import importlib.util, json, sys
from pathlib import Path
spec = importlib.util.spec_from_file_location("sim2sim", "scripts/sim2sim.py")
sim2sim = importlib.util.module_from_spec(spec); sys.modules["sim2sim"] = sim2sim; spec.loader.exec_module(sim2sim)
out, reports = Path(sys.argv[1]), sys.argv[2:]
print("\nquickstart done")
for path in reports:
    r = json.loads(Path(path).read_text())
    print(f"  {r['expert']:<11} CPU (C MuJoCo): success {100 * r['success_rate']:5.1f} %, MPJPE {r['mean_body_pos_error_m']:.3f} m "
          f"on its first {r['num_episodes']} of {r['num_clips']} clips, {r['horizon_s']:g} s each")
    gpu_file = Path("checkpoints") / r["expert"] / "eval.json"
    if gpu_file.is_file():  # the committed GPU eval of the same clips (its corpus may be older: MANIFEST.json notes)
        c = sim2sim.compare_reports(json.loads(gpu_file.read_text()), r)
        if c["clips_compared"]:
            print(f"  {'':<11} GPU eval, same clips, same horizon: success {100 * c['gpu_success_rate']:5.1f} % "
                  f"(outcome agrees on {c['outcome_agreement']}/{c['clips_compared']})")
    video = r.get("video")
    print(f"  {'':<11} video of {r['episodes'][0]['clip']}: {video or 'not rendered (no offscreen GL: see the [video] line above)'}")
print(f"  per-clip picture: {out / 'per_clip.png'}\n  reports: {', '.join(reports)}")
EOF
echo "  CPU-trained $EXPERT run: $RUN (tensorboard --logdir $RUN; python scripts/plot_training.py $RUN --out $RUN/curves.png)"
