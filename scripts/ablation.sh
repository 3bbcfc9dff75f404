#!/usr/bin/env bash
# The ablation of docs/ablation.md: vln vs vln+ids, two data sizes, three seeds, on the default build.
# Usage: bash scripts/ablation.sh [DATASET=shards] [OUT=runs/ablation] [STEPS] [STREAMS]
# Each run: train, then eval-nav and eval-ids on val_unseen; runs go in STREAMS parallel streams.
set -euo pipefail
DATA=${1:-shards}
OUT=${2:-runs/ablation}
STEPS=${3:-200}
STREAMS=${4:-2}
BIN=${BIN:-.venv/bin/navida-data}
export NAVIDA_NO_PROGRESS=1
mkdir -p "$OUT"
jobs=()
for episodes in 100 220; do
  for objective in vln vln+ids; do
    for seed in 0 1 2; do
      jobs+=("$episodes $objective $seed")
    done
  done
done
run() {
  set -e
  read -r episodes objective seed <<<"$1"
  name="${objective/+/_}-e${episodes}-s${seed}"
  ck="$OUT/$name.pt"
  start=$(date +%s)
  $BIN train "$DATA" --objective "$objective" --steps "$STEPS" --seed "$seed" --train-episodes "$episodes" \
      --batch-size 8 --checkpoint-every 50 --out "$ck" > "$OUT/$name.train.log" 2>&1
  $BIN eval-nav "$ck" "$DATA" --split val_unseen --release-early-stop > "$OUT/$name.nav.log" 2>&1
  $BIN eval-ids "$ck" "$DATA" --split val_unseen > "$OUT/$name.ids.log" 2>&1
  echo "$name $(( $(date +%s) - start )) s"
}
export -f run
export BIN DATA OUT STEPS
printf '%s\n' "${jobs[@]}" | xargs -P "$STREAMS" -I{} bash -c 'run "{}"'
