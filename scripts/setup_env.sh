#!/usr/bin/env bash
# Create or reuse the project's virtual environment and install roscom-opt into it.
# Usage: source scripts/setup_env.sh [extras]   (extras e.g. "dev")
# Dependencies are installed when pyproject.toml changes; the package itself is
# reinstalled (non-editable, as a user gets it) every time, so tests never see a stale copy.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${ROSCOM_VENV:-$ROOT/.venv}"
EXTRAS="${1:-}"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
# shellcheck disable=SC1091
. "$VENV/bin/activate"
STAMP="$VENV/.roscom-deps-${EXTRAS:-base}"
if [ ! -f "$STAMP" ] || [ "$ROOT/pyproject.toml" -nt "$STAMP" ] || [ "$ROOT/constraints/cpu.txt" -nt "$STAMP" ]; then
  python -m pip install --quiet --upgrade pip
  # The CPU build of torch first, so that stable-baselines3's plain `torch` finds it satisfied.
  python -m pip install --quiet -c "$ROOT/constraints/cpu.txt" torch
  python -m pip install --quiet -c "$ROOT/constraints/cpu.txt" "$ROOT${EXTRAS:+[$EXTRAS]}"
  touch "$STAMP"
fi
python -m pip install --quiet --no-deps --force-reinstall "$ROOT"
