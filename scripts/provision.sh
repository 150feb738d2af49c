#!/usr/bin/env bash
# Provision slamdoom's project-local Python environment, idempotently.
#
# Creates $SLAMDOOM_VENV (default: <repo>/.venv) with the pinned engine and
# torch wheels from PyPI. Safe to run any number of times: it only installs
# what is missing or at the wrong version, and says what it is doing.
#
#   vizdoom==1.3.2   the game engine, driven by crates/doom/worker/worker.py
#   torch==2.13.0    its libtorch is what the `tch` crate builds and links against
set -euo pipefail

VIZDOOM_VERSION=1.3.2
TORCH_VERSION=2.13.0

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv=${SLAMDOOM_VENV:-$repo/.venv}
say() { printf '[provision] %s\n' "$*" >&2; }
die() { printf '[provision] error: %s\n' "$*" >&2; exit 1; }

py=${SLAMDOOM_PYTHON:-python3}
command -v "$py" >/dev/null 2>&1 || die "python3 not found on PATH: install Python 3.10+ with pip and venv, or set SLAMDOOM_PYTHON"

if [ ! -x "$venv/bin/python" ]; then
  say "creating Python venv at $venv"
  "$py" -m venv "$venv" || die "'$py -m venv' failed: install the venv module (Debian: apt-get install python3-venv)"
fi
vpy="$venv/bin/python"
"$vpy" -m pip --version >/dev/null 2>&1 || die "pip is missing in $venv: delete it and re-run, or install python3-pip"

have() { # have PKG VERSION -> 0 if installed at exactly that version
  local got
  got=$("$vpy" - "$1" <<'PY' 2>/dev/null
import sys
from importlib import metadata
try:
    print(metadata.version(sys.argv[1]))
except metadata.PackageNotFoundError:
    pass
PY
)
  [ "${got%%+*}" = "$2" ]
}

want=()
have vizdoom "$VIZDOOM_VERSION" || want+=("vizdoom==$VIZDOOM_VERSION")
have torch "$TORCH_VERSION" || want+=("torch==$TORCH_VERSION")
if [ ${#want[@]} -gt 0 ]; then
  say "installing ${want[*]} into $venv (torch is a large download the first time: a few minutes)"
  "$vpy" -m pip install --disable-pip-version-check -q "${want[@]}" numpy \
    || die "pip install ${want[*]} failed (see the messages above)"
fi
"$vpy" -c "import vizdoom, torch" 2>/dev/null || die "the venv at $venv cannot import vizdoom and torch: delete it and re-run"
say "ok: $venv has vizdoom $VIZDOOM_VERSION and torch $TORCH_VERSION"
