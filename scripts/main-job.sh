#!/usr/bin/env bash
# The main job behind `make run`: $1 = slamdoom binary, $2 = run directory.
# Trains the default config (configs/main.toml: OSM on deathmatch, ~15 min
# here), evaluates it, and leaves plots, a GIF and eval JSON in the run dir.
# Re-running continues an interrupted run from its checkpoint.
set -euo pipefail
bin=$1
run=$2
resume=()
if [ -f "$run/state.json" ]; then
  echo "[main] $run holds a run: resuming it"
  resume=(--resume)
fi
echo "[main] training configs/main.toml into $run"
"$bin" train --config configs/main.toml --out "$run" "${resume[@]}"
echo "[main] evaluating 20 test games (epsilon 0.05)"
"$bin" eval --run "$run" --episodes 20 --record "$run/episode.gif"
echo "[main] done: $run/{learning_curve.png, episode.gif, eval.json, train.csv, episodes.csv, model.safetensors}"
