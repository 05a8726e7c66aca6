#!/usr/bin/env bash
# The recipe of the shipped StereoHO weights: render the MuJoCo cell's training split once, train
# the object and hand VQ-VAEs, then the image-to-shape encoder, on the CPU (2 threads, niced).
#   bash perception/stereoho/weights/train_cell.sh [OUT]        (default OUT: runs/stereoho_cell)
# Writes OUT/stereoho.pt (+ the VQ-VAEs, train states, metrics_*.jsonl, train.log). Every stage
# resumes from its last checkpoint when run again (--resume), so a stopped run continues.
# Sizes: perception/stereoho/weights/cell.yaml. Env: PYTHON (default python), STEPS_VQ_OBJECT,
# STEPS_VQ_HAND, STEPS_ENCODER, THREADS (default 2), DATA (default sim:cell:1000).
set -euo pipefail
OUT=${1:-runs/stereoho_cell}
PY=${PYTHON:-python}
CFG=perception/stereoho/weights/cell.yaml
DATA=${DATA:-sim:cell:1000}
CACHE=${CACHE:-$OUT/cache}
export OMP_NUM_THREADS=${THREADS:-2}
mkdir -p "$OUT"
common=(--data "$DATA" --cache "$CACHE" --workers 2 --config "$CFG" --out "$OUT" --ckpt-every 50 --log-every 10)
resume() { [ -f "$OUT/$1" ] && echo --resume || true; }
run() { nice -n 5 "$PY" -m perception.stereoho "$@" 2>&1 | tee -a "$OUT/train.log"; }
run train-vqvae --part object "${common[@]}" --steps "${STEPS_VQ_OBJECT:-150}" --batch 8 --lr 1e-3 \
    --surface-weight 5 --restart-dead 50 $(resume train_vqvae_object.pt)
run train-vqvae --part hand "${common[@]}" --steps "${STEPS_VQ_HAND:-100}" --batch 8 --lr 1e-3 \
    --surface-weight 5 --restart-dead 50 $(resume train_vqvae_hand.pt)
run train-encoder "${common[@]}" --steps "${STEPS_ENCODER:-3000}" --batch 4 --lr 1e-3 $(resume train_encoder.pt)
