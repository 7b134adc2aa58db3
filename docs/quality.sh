#!/usr/bin/env bash
# Explanation quality of every prototype source, measured on the tables' own runs.
#
#   bash docs/quality.sh [ENV...]
#
# For each ENV (a registry id, ALE/Pong-v5 spelled as such; default: the seven of
# docs/results.md) it runs `ppa quality` with its defaults on runs/<slug>, the run
# `docs/reproduce.sh ENV` made for the tables (20,000 steps, seed 0, discovery at 200 epochs):
# 100 random draws (deletion on the first 20), stability over 5 seeds, ppa's at the run's own
# discovery epochs (RUN/discovery and the seeds `ppa evaluate` fitted, cached in
# runs/<slug>/discovery_seeds/, so none is refitted when the tables' evaluation ran). Once every
# env is measured it copies each runs/<slug>/eval/quality.json to docs/quality/<slug>.json and
# renders docs/quality.md.
#
# It refuses, before measuring anything:
#   - a dirty tree (tracked files changed, results and generated docs aside): every JSON
#     records the commit it was measured at.
#     QUALITY_ALLOW_DIRTY=1 measures anyway; the JSONs then record "clean_tree": false and
#     docs/quality.md prints "DIRTY tree" in the line above each table;
#   - a run that is missing (make it with docs/reproduce.sh ENV);
#   - a run that is not the tables': its dataset sha256 must be the one docs/runs/<slug>/eval/*.json
#     record, its discovery/{config,prototypes}.json those in docs/runs/<slug>/discovery/.
# QUALITY_RUNS (default runs) and QUALITY_DOCS (default docs: holds runs/, quality/ and quality.md)
# point it elsewhere, e.g. at a small run to test it.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${QUALITY_RUNS:-runs}
docs=${QUALITY_DOCS:-docs}
[ $# -gt 0 ] || set -- CartPole-v1 Acrobot-v1 LunarLander-v3 BipedalWalker-v3 HumanoidStandup-v5 \
                       ALE/Pong-v5 CarRacing-v3
# results and the docs made from them are not code (core.provenance.RESULT_PATHS, the same list)
results=(README.md docs/runs docs/quality docs/ablation docs/img docs/results.md docs/results.csv
         docs/quality.md docs/ablations.md tests/viewer/screenshots)
code=(-- . "${results[@]/#/:(exclude)}")
if [ -n "$(git status --porcelain --untracked-files=no "${code[@]}")" ]; then
  if [ "${QUALITY_ALLOW_DIRTY:-0}" = 1 ]; then
    echo "docs/quality.sh: WARNING: the tree is dirty; every JSON records clean_tree false" >&2
  else
    git status --short --untracked-files=no "${code[@]}" >&2
    echo "docs/quality.sh: the tree is dirty (above): commit first, or QUALITY_ALLOW_DIRTY=1" >&2
    exit 1
  fi
fi
slugs=()
for env_id in "$@"; do
  slug=${env_id//\//-}
  run=$runs/$slug
  [ -f "$run/discovery/prototypes.json" ] || {
    echo "docs/quality.sh: $run has no discovery: make it with docs/reproduce.sh $env_id" >&2; exit 1; }
  python -m core.bench.tables_check "$run" "$docs/runs/$slug" --discovery
  slugs+=("$slug")
done
for slug in "${slugs[@]}"; do
  ppa quality "$runs/$slug"
done
mkdir -p "$docs/quality"
for slug in "${slugs[@]}"; do
  cp "$runs/$slug/eval/quality.json" "$docs/quality/$slug.json"
done
python -m core.bench.quality_doc "$docs/quality" "$docs/quality.md"
