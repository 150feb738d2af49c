#!/usr/bin/env bash
# Learner screens of issue 46, one after another: each config trains into
# $SLAMDOOM_RUNS/screens/<file name> (resumed when a run is there already),
# then plays 100 test games at eps 0.05 into <run>/eval100.json.
#   studies/dqn-screens.sh configs/screens/adam-n3-double.toml [more.toml ...]
# Needs a built binary ($SLAMDOOM_BIN, default target/release/slamdoom).
set -euo pipefail
bin=${SLAMDOOM_BIN:-target/release/slamdoom}
root=${SLAMDOOM_RUNS:-runs}/screens
mkdir -p "$root"
for cfg in "$@"; do
  name=$(basename "$cfg" .toml)
  run=$root/$name
  resume=()
  [ -f "$run/state.json" ] && resume=(--resume)
  echo "[screens] $(date -u +%FT%TZ) train $cfg -> $run ${resume[*]}" >&2
  "$bin" train --config "$cfg" --out "$run" "${resume[@]}"
  echo "[screens] $(date -u +%FT%TZ) eval $run (100 games)" >&2
  "$bin" eval --run "$run" --episodes 100 --out "$run/eval100.json"
done
