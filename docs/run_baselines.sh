#!/usr/bin/env bash
# The paper's main table (baselines against SDT) on the synthetic speaker, short CPU runs.
#   docs/run_baselines.sh [DATA_ROOT] [WORK_DIR]   (env: PRESET, STEPS, CLIPS, MAX_CLIPS, SAMPLES)
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=${1:-scratch/baselines/data}
WORK=${2:-scratch/baselines}
PRESET=${PRESET:-tiny}
STEPS=${STEPS:-600}
MOGLOW_STEPS=${MOGLOW_STEPS:-200}  # a MoGlow step (16 LSTM couplings) costs ~3 s here, 30x SDT's
CLIPS=${CLIPS:-300}
# One torch thread: on a shared 2-core box more threads ran a step many times slower.
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
DATA="$ROOT/synth"
G="python -m gesturegen"

if [ ! -f "$DATA/processed_137.csv" ]; then
  $G dataset synth -o "$ROOT" --speaker synth --clips "$CLIPS" --seed 0 --jobs 1
fi
COMMON=(--data "$DATA" --preset "$PRESET" --batch-size 16 --threads 1 --checkpoint-every 100
        --quiet)
train() {  # train NAME STEPS ARGS...: skip a finished run (its last step file is the budget)
  local name=$1 steps=$2; shift 2
  if [ ! -f "$WORK/runs/$name/checkpoints/step_$(printf %07d "$steps").pt" ]; then
    rm -rf "$WORK/runs/$name"
    local t0=$SECONDS
    $G train -o "$WORK/runs/$name" --steps "$steps" "${COMMON[@]}" "$@"
    echo "$name: trained in $((SECONDS - t0)) s" >&2
  fi
}
# MoGlow is the long one: it trains beside the others (one thread each).
# Adam 5e-4 with the Noam warm-up over a tenth of the run: at this size the recipe's default
# peak 1.5e-3 diverged (nll 0.8 -> 276 per channel as the warm-up passed 8e-4, 20 steps).
train moglow "$MOGLOW_STEPS" --recipe moglow --lr 5e-4 &
train audio2body "$STEPS" --recipe audio2body           # Adam 1e-3 (the recipe's default)
train vae "$STEPS" --recipe vae --lr 5e-4
train sdt-vae "$STEPS" --recipe sdt-vae --vae "$WORK/runs/vae" --lr 5e-4
train sdt-bp "$STEPS" --recipe sdt-bp --lr 5e-4
train s2g "$STEPS" --recipe s2g --lr 5e-4               # + the motion discriminator, 0.1
wait
for name in audio2body moglow sdt-vae sdt-bp s2g; do
  [ -f "$WORK/bundles/$name/model.json" ] || $G export "$WORK/runs/$name" -o "$WORK/bundles/$name"
done
B="$WORK/bundles"
$G evaluate --model "$B/audio2body" --model "$B/s2g" --model "$B/moglow" --model "$B/sdt-bp" \
  --model "$B/sdt-vae" --vae "$B/sdt-vae" --data "$DATA" --split test --samples 2 \
  --max-clips "${MAX_CLIPS:-0}" -o "$WORK/results_baselines.json"
