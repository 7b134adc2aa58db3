#!/usr/bin/env bash
# Reproduce one env's row of docs/results.md (the Table 2 protocol of docs/results.md).
#
#   docs/reproduce.sh ENV [STEPS] [TRAININGS] [EPISODES] [METHODS...]
#
# ENV is a registry id (ALE/Pong-v5 is spelled as such; its folder is ALE-Pong-v5). The run
# goes to runs/<slug> (PPA_RUNS=DIR: DIR/<slug>; docs/backlog.sh uses runs/tables); its dataset
# manifest, discovery summary and eval JSONs are copied into docs/runs/<slug>, from which
# `ppa table` builds the tables (nothing in docs/ is re-run).
#
# Only the methods named are evaluated and copied: the other eval JSONs in docs/runs/<slug>
# stay as they are. A method whose RUN/eval/METHOD.json, or the tables' docs/runs/<slug>/eval/
# METHOD.json, already is TRAININGS x EPISODES on the run's dataset (and discovery) is not
# re-run (python -m core.bench.backlog --finished: `ppa evaluate` drops its stored trainings
# once done). PPA_REUSE_DISCOVERY=1 installs
# docs/runs/<slug>/discovery (the tables' seed-0 discovery: config and prototypes) into a new
# run whose dataset has the very sha256 the committed evaluations record, instead of refitting
# it; PPA's trainings 1.. still fit their
# own discovery seeds (cached in runs/<slug>/discovery_seeds/, so a stopped run resumes), and
# a seed-0 refit, checked to give the very same prototypes, supplies the model files docs/
# does not keep (h_theta, embedding: ppa quality's measures in h_theta).
# PPA_NOFILL=1 also evaluates PPA with --fill-missing none (into docs/runs/<slug>/nofill/).
# PPA_BACKEND=ray runs every PW-Net training and its episodes as a Ray task (docs/ray.md);
# PPA_ADDRESS=HEAD:6379 (or auto) joins a running cluster. Finished trainings are kept, so a
# stopped evaluation resumes, on either backend.
set -euo pipefail
backend=(--backend "${PPA_BACKEND:-local}")
[ -z "${PPA_ADDRESS:-}" ] || backend+=(--address "$PPA_ADDRESS")
env_id=${1:?usage: docs/reproduce.sh ENV [STEPS] [TRAININGS] [EPISODES] [METHODS...]}
steps=${2:-20000}
trainings=${3:-5}
episodes=${4:-30}
shift $(( $# < 4 ? $# : 4 ))
methods=("$@")
[ ${#methods[@]} -gt 0 ] || methods=(blackbox ppa heuristic kmeans learned random viper)
slug=${env_id//\//-}
run=${PPA_RUNS:-runs}/$slug
docs=docs/runs/$slug
[ -f "$run/dataset/manifest.json" ] || ppa collect --policy "assets/policies/$slug" --out "$run" \
    --steps "$steps" --seed 0 --no-frames --no-progress
if [ ! -f "$run/discovery/prototypes.json" ] && [ "${PPA_REUSE_DISCOVERY:-0}" = 1 ]; then
  python -m core.bench.tables_check "$run" "$docs" --install-discovery
fi
if [ "${PPA_REUSE_DISCOVERY:-0}" = 1 ] && [ ! -f "$run/discovery/embedding.npy" ]; then
  # docs/ keeps the discovery's summary only: refit seed 0 (deterministic) for its h_theta
  refit=$run-refit0
  mkdir -p "$refit" && ln -sfn "../$slug/dataset" "$refit/dataset"
  [ -f "$refit/discovery/prototypes.json" ] || ppa discover "$refit" --seed 0 --no-progress
  if python -m core.bench.tables_check "$run" "$docs" --adopt "$refit"; then rm -rf "$refit"
  else echo "reproduce.sh: WARNING: the refit is not the tables' discovery; no h_theta measures" >&2
  fi
fi
[ -f "$run/discovery/prototypes.json" ] || ppa discover "$run" --seed 0 --no-progress
for m in "${methods[@]}"; do  # a method already evaluated so on this dataset is kept
  if python -m core.bench.backlog --finished "$run" "$m" "$trainings" "$episodes" --or-tables "$docs"; then
    echo "$m: already $trainings x $episodes on this dataset (the run's or the tables'), kept"
    continue
  fi
  ppa evaluate "$run" --method "$m" --trainings "$trainings" --episodes "$episodes" --no-progress \
      "${backend[@]}"
done
if [ "${PPA_NOFILL:-0}" = 1 ]; then  # PPA also without the missing-class fill (HumanoidStandup)
  nofill=$run-nofill
  mkdir -p "$nofill" && ln -sfn "../$slug/dataset" "$nofill/dataset" && ln -sfn "../$slug/discovery" "$nofill/discovery"
  mkdir -p "$run/discovery_seeds" && ln -sfn "../$slug/discovery_seeds" "$nofill/discovery_seeds"  # the same seeds
  python -m core.bench.backlog --finished "$nofill" ppa "$trainings" "$episodes" ||
    ppa evaluate "$nofill" --method ppa --fill-missing none --trainings "$trainings" \
        --episodes "$episodes" --no-progress "${backend[@]}"
fi
mkdir -p "$docs/discovery" "$docs/eval"
cp "$run/dataset/manifest.json" "$docs/dataset_manifest.json"
cp "$run"/discovery/{config.json,history.csv,prototypes.json} "$docs/discovery/"
for m in "${methods[@]}"; do [ ! -f "$run/eval/$m.json" ] || cp "$run/eval/$m.json" "$docs/eval/"; done
[ "${PPA_NOFILL:-0}" = 1 ] && rm -rf "$docs/nofill"
if [ -f "$run-nofill/eval/ppa.json" ]; then mkdir -p "$docs/nofill" && cp "$run-nofill/eval/ppa.json" "$docs/nofill/"; fi
