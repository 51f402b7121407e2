# Sourced by the other scripts: creates or refreshes the virtual environment in .venv
# (or $FE_FUSION_VENV) when it is missing or the requirement files changed.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${FE_FUSION_VENV:-$ROOT/.venv}"
# The first interpreter that really runs (pyenv shims exist for versions not selected).
if [ -z "${PYTHON:-}" ]; then
  for candidate in python3.11 python3.12 python3; do
    if "$candidate" -c 'import sys; assert sys.version_info >= (3, 10)' 2>/dev/null; then
      PYTHON="$candidate"; break
    fi
  done
fi
: "${PYTHON:?no Python 3.10+ interpreter found (tried python3.11, python3.12, python3)}"
STAMP="$VENV/.fe_fusion_requirements.sha256"
wanted="$(cat "$ROOT"/requirements*.txt "$ROOT/setup.py" | sha256sum | cut -d' ' -f1)"
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$STAMP" 2>/dev/null)" != "$wanted" ]; then
  echo "setting up $VENV with $PYTHON ..." >&2
  "$PYTHON" -m venv "$VENV"
  export PIP_DISABLE_PIP_VERSION_CHECK=1
  "$VENV/bin/python" -m pip install -q --upgrade pip
  "$VENV/bin/python" -m pip install -q -r "$ROOT/requirements.txt" \
    -r "$ROOT/requirements-ros.txt" -r "$ROOT/requirements-dev.txt"
  "$VENV/bin/python" -m pip install -q --no-deps -e "$ROOT"
  echo "$wanted" > "$STAMP"
fi
export PATH="$VENV/bin:$PATH"
