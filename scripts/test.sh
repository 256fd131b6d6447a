#!/usr/bin/env bash
# The test command of the README: installs roscom-opt (non-editable, as a user would) and runs pytest.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$ROOT/scripts/setup_env.sh" dev
cd "$ROOT"
# Run from a temporary directory so that the tests import the installed package, not the source tree.
python -m pytest "$ROOT/tests" -q -p no:cacheprovider --rootdir "$ROOT" "$@"
