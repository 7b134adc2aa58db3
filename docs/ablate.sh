#!/usr/bin/env bash
# The nine hyper-parameter sweeps of the paper's ablation figures, on one run, at the protocol.
#
#   docs/ablate.sh RUN [EPOCHS] [TRAININGS] [EPISODES]
#
# The paper's grid of every parameter (ppa ablate --paper-grid: its 5-7 values per panel,
# core.bench.ablate.PAPER_GRID), EPOCHS (200) discovery epochs, TRAININGS (5) PW-Net trainings
# x EPISODES (30) episodes per point. Training t of a point discovers with seed t and trains
# its PW-Net with seed t, so each point's ± holds discovery's seed variance; each point also
# records its prototypes' stability across the seeds and how many distinct sets they gave.
# Finished points, and the finished trainings of an unfinished one, are kept: a stopped sweep
# resumes where it stopped. Results: RUN/ablate/<param>/{<param>=<value>.json,results.csv,plot.png};
# copy the points to docs/ablation/<env>/<param>/ and run python -m core.bench.ablations_doc.
#
# PPA_WORKERS=N runs N points side by side (default 1). PPA_BACKEND=ray runs every point as a Ray task (docs/ray.md); PPA_ADDRESS=HEAD:6379 (or auto)
# joins a running cluster. A sweep stopped on one backend resumes on the other.
set -euo pipefail
backend=(--backend "${PPA_BACKEND:-local}")
[ -z "${PPA_ADDRESS:-}" ] || backend+=(--address "$PPA_ADDRESS")
run=${1:?usage: docs/ablate.sh RUN [EPOCHS] [TRAININGS] [EPISODES]}
epochs=${2:-200}
trainings=${3:-5}
episodes=${4:-30}
for param in m gamma n_beta n_alpha T delta alpha eps prototypes_per_class; do
  ppa ablate "$run" --param "$param" --paper-grid --epochs "$epochs" --trainings "$trainings" \
      --episodes "$episodes" --workers "${PPA_WORKERS:-1}" --no-progress "${backend[@]}"
done
