#!/usr/bin/env bash
# The main job behind `make run`: $1 = slamdoom binary, $2 = run directory.
set -euo pipefail
bin=$1
run=$2
mkdir -p "$run"
echo "[main] the trainer has not landed yet (issue: agent); playing the scripted explore policy instead"
echo "[main] 3 deathmatch episodes -> $run/episode.gif, $run/eval.json"
"$bin" play --scenario deathmatch --policy explore --episodes 3 --record "$run/episode.gif" --json > "$run/eval.json"
cat "$run/eval.json"
