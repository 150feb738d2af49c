#!/usr/bin/env bash
# Build the slamdoom Python package (python/: PyO3 + maturin, an abi3 wheel)
# and install it into the project venv, with the pinned packages its
# environments, tests and examples use. Idempotent; says what it does.
#
#   gymnasium==1.2.2           the Env / VectorEnv API (ray 2.61 pins it)
#   maturin==1.16.0            builds the wheel
#   pytest==9.2.0              python/tests
#   stable-baselines3==2.9.2   python/examples/sb3_dqn.py
#   ray[rllib]==2.61.0         python/examples/rllib_ppo.py
set -euo pipefail

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv=${SLAMDOOM_VENV:-$repo/.venv}
vpy="$venv/bin/python"
say() { printf '[python] %s\n' "$*" >&2; }
die() { printf '[python] error: %s\n' "$*" >&2; exit 1; }
[ -x "$vpy" ] || die "no venv at $venv: run 'make setup' first"

pins=(gymnasium==1.2.2 maturin==1.16.0 pytest==9.2.0 stable-baselines3==2.9.2 "ray[rllib]==2.61.0")
missing=$("$vpy" - "${pins[@]}" <<'PY'
import sys
from importlib import metadata
for pin in sys.argv[1:]:
    name, version = pin.split("==")
    name = name.split("[")[0]
    try:
        ok = metadata.version(name) == version
    except metadata.PackageNotFoundError:
        ok = False
    if not ok:
        print(pin)
PY
)
if [ -n "$missing" ]; then
  say "installing $(echo $missing | tr '\n' ' ')into $venv (ray is a large download the first time)"
  # shellcheck disable=SC2086
  "$vpy" -m pip install --disable-pip-version-check -q $missing || die "pip install failed (see above)"
fi

target=${CARGO_TARGET_DIR:-$repo/target}
out="$target/wheels"
rm -rf "$out"
say "building the wheel (maturin, release, abi3) into $out"
PYO3_PYTHON="$vpy" "$venv/bin/maturin" build --release --strip --locked -m "$repo/python/Cargo.toml" \
  --auditwheel skip --out "$out" >&2 || die "maturin build failed"
wheel=$(ls "$out"/slamdoom-*.whl)
say "installing $(basename "$wheel")"
"$vpy" -m pip install --disable-pip-version-check -q --force-reinstall --no-deps "$wheel"
(cd / && "$vpy" -c "import slamdoom") || die "the installed package does not import"
say "ok: import slamdoom works in $venv"
