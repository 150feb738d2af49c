#!/usr/bin/env bash
# The main job behind `make run`: $1 = slamdoom binary, $2 = run directory.
#
# 1. The published agents (models/<row>: trained for the paper's table) play
#    the same 20 test games side by side, beside random play, and the one
#    with a map is recorded playing: what a trained agent does, and what the
#    map adds. ($2/published/: compare.md, compare.png, compare.json, *.gif)
# 2. A short training run of the default config (configs/main.toml: FPV +
#    oracle map on deathmatch, 30k steps: the whole pipeline end to end, far
#    too short to learn the game), evaluated on 20 games and recorded.
#    Re-running continues an interrupted run from its checkpoint.
# About 15 minutes on 2 cores.
set -euo pipefail
bin=$1
run=$2
mkdir -p "$run"

agents=()
for row in baseline osm dueling-per rsm; do
  if [ -f "models/$row/model.safetensors" ]; then agents+=("models/$row"); fi
done
if [ ${#agents[@]} -gt 0 ]; then
  echo "[main] 1/2 the published agents (${agents[*]}) and random play, 20 test games each"
  "$bin" compare --runs "${agents[@]}" --random --episodes 20 --out "$run/published"
  for a in "${agents[@]}"; do
    row=$(basename "$a")
    echo "[main] recording $a playing one game: $run/published/$row.gif"
    "$bin" record --run "$a" --out "$run/published/$row.gif"
  done
else
  echo "[main] 1/2 no published agents in models/ yet (slamdoom export --run RUN --out models/ROW): skipped"
fi

resume=()
if [ -f "$run/state.json" ]; then
  echo "[main] $run holds a run: resuming it"
  resume=(--resume)
fi
echo "[main] 2/2 training configs/main.toml into $run"
"$bin" train --config configs/main.toml --out "$run" "${resume[@]}"
echo "[main] evaluating 20 test games (epsilon 0.05)"
"$bin" eval --run "$run" --episodes 20 --record "$run/episode.gif"
echo "[main] done: $run/published/{compare.md,compare.png,*.gif} (trained agents),"
echo "[main]       $run/{learning_curve.png, episode.gif, eval.json, train.csv, episodes.csv, model.safetensors}"
