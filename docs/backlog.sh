#!/usr/bin/env bash
# Everything the trust issue's tables still need, then the ablations, in two lanes, resumable
# (issues #25, #30).
#
#   nohup bash docs/backlog.sh > runs/tables/logs/backlog.log 2>&1 &
#   python -m core.bench.backlog            # what is done, what is left (reads docs/ and runs/)
#
# Each env's run is runs/tables/<slug> (PPA_RUNS of docs/reproduce.sh), apart from the runs/<env>
# of `ppa explore`, whose own collect would overwrite a tables' dataset of another size. Per env
# it runs `docs/reproduce.sh ENV STEPS 5 30 METHODS...` with PPA_REUSE_DISCOVERY=1: the tables'
# dataset (sha256-checked) and seed-0 discovery, every method at 5 trainings x 30 episodes, PPA
# with discovery seed t for training t and ppa-stable with seeds 3t..3t+2 (all cached in
# RUN/discovery_seeds/), then copies the env's eval JSONs into docs/runs/<slug>. Finished
# trainings are kept (RUN/eval/<method>.parts/), so a killed backlog restarts where it stopped;
# a method already done costs one read.
#
# Two lanes run side by side, one CPU thread each (the machine has two cores); an env is locked
# (runs/tables/locks/<slug>.lock) so two backlogs never work on one run, and a lane waits while
# a docs/reproduce.sh started by hand works on that env. Each env's quality is measured on the
# same run as soon as its evaluations are done (docs/quality.sh ENV: it refuses a tree whose
# code differs from the commit, and copies the JSON into docs/quality/); once every env is done
# the refused ones are measured again, and docs/results.md, docs/results.csv and the README's
# summary are regenerated.
#
# Then the ablations (issue #30): docs/ablate.sh on runs/tables/LunarLander-v3 and
# runs/tables/BipedalWalker-v3 (the same runs, split and fill rule as the tables). Each lane goes
# on to them as soon as its own envs are done, without waiting for the other lane (lane 1:
# BipedalWalker then LunarLander, lane 2 the other way round); an env whose ablation the other
# lane holds is skipped, not waited for. Before its ablations a lane gives the other a head start:
# it fits the discovery seeds 14 .. 1 of the other lane's runs (python -m core.bench.backlog
# --fit-seeds, into the RUN/discovery_seeds/ cache the other lane's ppa evaluate reads upwards),
# so Pong's 14 seeds do not all wait in Pong's own lane. Once an env's nine sweeps are done its points are
# copied to docs/ablation/<env>/<param>/; docs/ablations.md is regenerated when both are. A session may copy the points stored so far
# (RUN/ablate/<param>/<param>=<value>.json) at any time: a sweep resumes from them.
#
# BACKLOG_LANE1 / BACKLOG_LANE2 (space-separated env ids) change the lanes; BACKLOG_QUALITY=0
# skips the quality step, BACKLOG_ABLATE=0 the ablations.
set -uo pipefail
cd "$(dirname "$0")/.."
export PPA_RUNS=${PPA_RUNS:-runs/tables}
export MUJOCO_GL=${MUJOCO_GL:-egl}
lane1=${BACKLOG_LANE1:-CarRacing-v3 ALE/Pong-v5}  # Pong alone is ~5 core-hours
lane2=${BACKLOG_LANE2:-HumanoidStandup-v5 BipedalWalker-v3 Acrobot-v1 CartPole-v1 LunarLander-v3}
mkdir -p "$PPA_RUNS/locks" "$PPA_RUNS/logs"

steps() {  # the tables' dataset size, read where it is recorded
  python -c "import json, sys; print(json.load(open(sys.argv[1]))['n_steps'])" \
      "docs/runs/${1//\//-}/dataset_manifest.json"
}
methods() {  # core.bench.backlog.methods_for: every method, VIPER not on the pixel envs
  python -c "import sys; from core.bench.backlog import methods_for; print(*methods_for(sys.argv[1]))" \
      "${1//\//-}"
}

quality_done() {  # docs/quality/<slug>.json has none of the gaps python -m core.bench.backlog names
  python -c "import sys; from pathlib import Path; from core.bench.backlog import quality_gaps
sys.exit(1 if quality_gaps(Path('docs'), sys.argv[1]) else 0)" "$1"
}

one_env() {  # the env's evaluations, then its quality (a refusal, e.g. a dirty tree, is retried at the end)
  local env_id=$1 slug=${1//\//-}
  while pgrep -f "docs/reproduce.sh $env_id " >/dev/null; do sleep 60; done
  local nofill=0  # HumanoidStandup's table also shows PPA without the missing-class fill
  [ "$env_id" = HumanoidStandup-v5 ] && nofill=1
  # shellcheck disable=SC2046
  flock "$PPA_RUNS/locks/$slug.lock" env PPA_REUSE_DISCOVERY=1 PPA_NOFILL=$nofill \
      bash docs/reproduce.sh "$env_id" "$(steps "$env_id")" 5 30 $(methods "$env_id") || return 1
  [ "${BACKLOG_QUALITY:-1}" = 1 ] || return 0
  quality_done "$slug" && { echo "docs/quality/$slug.json: already what #25 asks, kept"; return 0; }
  flock "$PPA_RUNS/locks/$slug.lock" env QUALITY_RUNS="$PPA_RUNS" bash docs/quality.sh "$env_id" \
      || echo "backlog: quality of $env_id refused or failed (above); retried at the end"
}

ablate() {  # one env's nine sweeps; its points copied into docs/ablation/<short>/<param>/
  local slug=$1 run=$PPA_RUNS/$1 short
  short=$(echo "${slug%-v*}" | tr '[:upper:]' '[:lower:]')
  bash docs/ablate.sh "$run" || return 1
  for d in "$run"/ablate/*/; do
    [ "$(basename "$d")" != shared ] || continue  # trainings kept by setting, not points
    mkdir -p "docs/ablation/$short/$(basename "$d")"
    cp "$d"/*=*.json "docs/ablation/$short/$(basename "$d")/"
  done
}

ablations() {  # a lane's ablations, each env under its lock; one the other lane holds is skipped
  local name=$1 status=0 rc
  shift
  for slug in "$@"; do
    [ -d "$PPA_RUNS/$slug/discovery" ] || { echo "$(date -u +%FT%TZ) $name: no run $PPA_RUNS/$slug to ablate"; status=1; continue; }
    echo "$(date -u +%FT%TZ) $name: ablations of $slug"
    flock -n -E 75 "$PPA_RUNS/locks/$slug.lock" bash -c "$(declare -f ablate); ablate $slug" \
        >> "$PPA_RUNS/logs/ablate-$slug.log" 2>&1
    rc=$?
    case $rc in
      0) echo "$(date -u +%FT%TZ) $name: ablations of $slug done"; touch "$PPA_RUNS/logs/ablate-$slug.done" ;;
      75) echo "$(date -u +%FT%TZ) $name: $slug is locked by the other lane, skipped" ;;
      *) echo "$(date -u +%FT%TZ) $name: ablations of $slug FAILED (see $PPA_RUNS/logs/ablate-$slug.log)"; status=1 ;;
    esac
  done
  return $status
}

head_start() {  # the other lane's runs: fit and cache their discovery seeds 14 .. 1 (highest first)
  local name=$1 run
  shift
  for env_id in "$@"; do
    run=$PPA_RUNS/${env_id//\//-}
    [ -f "$run/discovery/config.json" ] || continue  # not made yet: its own lane fits them
    echo "$(date -u +%FT%TZ) $name: discovery seeds of $run (head start for the other lane)"
    python -m core.bench.backlog --fit-seeds "$run" 15 >> "$PPA_RUNS/logs/seeds-${env_id//\//-}.log" 2>&1 \
      || echo "$(date -u +%FT%TZ) $name: seeds of $run FAILED (see $PPA_RUNS/logs/seeds-${env_id//\//-}.log)"
  done
}

lane() {  # NAME "ENV..." "ABLATION_SLUG..." "OTHER_ENV...": the envs' tables, a head start on the
  # other lane's discovery seeds, then (BACKLOG_ABLATE=1) ablations
  local name=$1 envs=$2 abl=$3 other=$4 status=0
  for env_id in $envs; do
    echo "$(date -u +%FT%TZ) $name: $env_id"
    if one_env "$env_id" > "$PPA_RUNS/logs/${env_id//\//-}.log" 2>&1; then
      echo "$(date -u +%FT%TZ) $name: $env_id done"
    else
      echo "$(date -u +%FT%TZ) $name: $env_id FAILED (see $PPA_RUNS/logs/${env_id//\//-}.log)"
      status=1
    fi
  done
  # shellcheck disable=SC2086
  head_start "$name" $other
  if [ "${BACKLOG_ABLATE:-1}" = 1 ]; then
    # shellcheck disable=SC2086
    ablations "$name" $abl || status=1
  fi
  return $status
}

lane lane1 "$lane1" "BipedalWalker-v3 LunarLander-v3" "$lane2" & p1=$!
lane lane2 "$lane2" "LunarLander-v3 BipedalWalker-v3" "$lane1" & p2=$!
ok=0
wait $p1 || ok=1
wait $p2 || ok=1
if [ $ok != 0 ]; then
  echo "backlog: an env or an ablation failed (above); quality and the docs wait for it" >&2
  exit 1
fi
if [ "${BACKLOG_QUALITY:-1}" = 1 ]; then  # the envs whose docs/quality JSON is not yet the issue's
  again=()
  for env_id in $lane1 $lane2; do
    quality_done "${env_id//\//-}" || again+=("$env_id")
  done
  [ ${#again[@]} = 0 ] || QUALITY_RUNS=$PPA_RUNS bash docs/quality.sh "${again[@]}" || exit 1
fi
python -m core.bench.results_doc && echo "backlog: docs/results.md, docs/results.csv and README regenerated"
[ "${BACKLOG_ABLATE:-1}" = 1 ] || exit 0
for slug in BipedalWalker-v3 LunarLander-v3; do
  [ -f "$PPA_RUNS/logs/ablate-$slug.done" ] || { echo "backlog: $slug's ablations are not done" >&2; exit 1; }
done
python -m core.bench.ablations_doc && echo "backlog: docs/ablations.md regenerated"
