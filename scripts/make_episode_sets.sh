#!/usr/bin/env bash
# Regenerates the episode sets shipped in ans_debit/data (deterministic: same files byte for byte).
set -euo pipefail
cd "$(dirname "$0")/.."
A=.venv/bin/ans-debit
$A episodes make-split --split val  --task imagenav          --scenes 14 --per-bin 10 --seed 0 --out ans_debit/data/imagenav_val.json.gz
$A episodes make-split --split test --task imagenav          --scenes 14 --per-bin 10 --seed 0 --out ans_debit/data/imagenav_test.json.gz
$A episodes make-split --split val  --task instance_imagenav --scenes 14 --per-bin 5  --seed 0 --out ans_debit/data/instance_imagenav_val.json.gz
$A episodes make-split --split test --task instance_imagenav --scenes 14 --per-bin 5  --seed 0 --out ans_debit/data/instance_imagenav_test.json.gz
