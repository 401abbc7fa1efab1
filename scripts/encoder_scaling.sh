#!/usr/bin/env bash
# One recipe of the encoder's scaling curve (docs/training.md): `ans-debit train rpev` at each step budget
# given, one run directory per budget under ROOT/RECIPE-<steps>, each scored on the 1000 fixed val pairs
# (ROOT/pairs-val, made once) into ROOT/RECIPE-<steps>/eval-val.json. Every step resumes: a finished run
# with its scores is skipped, an interrupted one continues exactly (--resume). One core for training plus
# the rendering worker.
# usage: scripts/encoder_scaling.sh ROOT RECIPE "STEPS ..." [train rpev flags of the recipe ...]
set -euo pipefail
root=$1 recipe=$2 budgets=$3
shift 3
ad=${ANS_DEBIT:-ans-debit}
mkdir -p "$root"
if [ ! -f "$root/pairs-val/pairs.json" ]; then
  $ad pairs make --split val --pairs 1000 --seed 0 --out "$root/pairs-val.tmp"
  mv "$root/pairs-val.tmp" "$root/pairs-val"
fi
for steps in $budgets; do
  run="$root/$recipe-$steps"
  [ -f "$run/eval-val.json" ] && continue
  resume=()
  [ -f "$run/config.json" ] && resume=(--resume)
  [ -f "$run/model.safetensors" ] || $ad train rpev --steps "$steps" "$@" --threads 1 --workers 1 --seed 0 \
    --eval-every 250 --ckpt-every 50 --out "$run" "${resume[@]}" --json > "$run.train.json"
  $ad eval rpev --checkpoint "$run" --pairs-dir "$root/pairs-val" --json > "$run/eval-val.json.tmp"
  mv "$run/eval-val.json.tmp" "$run/eval-val.json"
done
