#!/usr/bin/env bash
# Regenerate every table of docs/results.md: synthetic speaker, 8 short CPU runs, evaluation.
#   docs/run_studies.sh [DATA_DIR] [WORK_DIR]   (env: PRESET, STEPS, CLIPS, MAX_CLIPS, SAMPLES)
# Runs sequentially; with nohup it survives the terminal:
#   nohup docs/run_studies.sh > studies.log 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-scratch/studies/data/synth}
WORK=${2:-scratch/studies}
PRESET=${PRESET:-tiny}
STEPS=${STEPS:-1000}  # short CPU runs: 1000 steps x batch 16 = 25 epochs of 640 clips
# One torch thread: on a shared 2-core box two threads ran a step ~15x slower (oversubscribed).
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
CLIPS=${CLIPS:-800}

if [ ! -f "$DATA/processed_137.csv" ]; then
  # The synthetic speaker of the data issue: babble audio, procedural gestures, hidden styles.
  gesturegen dataset synth -o "$(dirname "$DATA")" --speaker "$(basename "$DATA")" \
    --clips "$CLIPS" --seed 0
fi
python docs/studies.py train export evaluate probe --data "$DATA" --work "$WORK" \
  --preset "$PRESET" --steps "$STEPS" --batch-size 16 --lr 5e-4 --max-clips "${MAX_CLIPS:-120}" --samples "${SAMPLES:-2}"
python docs/studies.py curves --data "$DATA" --work "$WORK" --png docs/loss_curves.png
gesturegen templates "$WORK/bundles/clip-vae" --plot docs/templates_vae.png --data "$DATA" \
  --decode docs/decode_vae.png
gesturegen templates "$WORK/bundles/clip-bp" --plot docs/templates_bp.png --data "$DATA" \
  --vae "$WORK/bundles/clip-vae"
