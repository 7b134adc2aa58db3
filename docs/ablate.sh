#!/usr/bin/env bash
# The nine hyper-parameter sweeps of the paper's ablation figures, on one run.
#
#   docs/ablate.sh RUN [EPOCHS] [TRAININGS] [EPISODES]
#
# Three values per parameter, spanning the paper's ranges (its figures use 5-7). Each point is
# one discovery (EPOCHS epochs) and TRAININGS PW-Net trainings x EPISODES episodes; finished
# points are kept, so a stopped sweep resumes. Results: RUN/ablate/<param>/{results.csv,plot.png}.
#
# PPA_BACKEND=ray runs every point as a Ray task (docs/ray.md); PPA_ADDRESS=HEAD:6379 (or auto)
# joins a running cluster. A sweep stopped on one backend resumes on the other.
set -euo pipefail
backend=(--backend "${PPA_BACKEND:-local}")
[ -z "${PPA_ADDRESS:-}" ] || backend+=(--address "$PPA_ADDRESS")
run=${1:?usage: docs/ablate.sh RUN [EPOCHS] [TRAININGS] [EPISODES]}
epochs=${2:-30}
trainings=${3:-2}
episodes=${4:-10}
sweep() {
  ppa ablate "$run" --param "$1" --values "${@:2}" --epochs "$epochs" --trainings "$trainings" \
      --episodes "$episodes" --workers 1 --no-progress "${backend[@]}"
}
sweep prototypes_per_class 1 3 5
sweep m 2 5 8
sweep gamma 0.3 0.9 0.999
sweep n_alpha 1 3 6
sweep n_beta 0.5 1.5 3
sweep T 0.7 0.8 0.95
sweep delta 0.8 2 3.2
sweep alpha 5 15 32
sweep eps 0.001 0.05 0.2
