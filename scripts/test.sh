#!/usr/bin/env bash
# The README's test command: installs roscom-opt (non-editable, as a user gets it) and runs pytest.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$ROOT/scripts/setup_env.sh" dev
# From an empty directory, so that the tests import the installed package, not the source tree.
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
cd "$WORK"
python -m pytest "$ROOT/tests" -q -p no:cacheprovider --rootdir "$ROOT" "$@"
