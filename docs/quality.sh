#!/usr/bin/env bash
# Explanation quality of every prototype source on the seven shipped black boxes.
#   bash docs/quality.sh [RUNS_DIR]
# collects each env without frames (10,000 steps; 5,000 for Pong and CarRacing), discovers
# (200 epochs, the one split), measures `ppa quality` (stability over 3 seeds of 50-epoch
# discoveries) and writes docs/quality/<env>.json and docs/quality.md.
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-runs/quality}
for spec in "CartPole-v1 10000" "Acrobot-v1 10000" "LunarLander-v3 10000" "BipedalWalker-v3 10000" \
            "HumanoidStandup-v5 10000" "ALE-Pong-v5 5000" "CarRacing-v3 5000"; do
  set -- $spec
  run="$RUNS/$1"
  [ -f "$run/dataset/manifest.json" ] || ppa collect --policy "assets/policies/$1" --out "$run" \
      --steps "$2" --seed 0 --no-frames --no-progress --overwrite
  [ -f "$run/discovery/prototypes.json" ] || ppa discover "$run" --no-progress
  ppa quality "$run" --stability-seeds 3 --stability-epochs 50
  cp "$run/eval/quality.json" "docs/quality/$1.json"
done
python -m core.bench.quality_doc docs/quality docs/quality.md
