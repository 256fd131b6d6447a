#!/usr/bin/env bash
# The README's main job: train and evaluate ROSCOM-PPO against ATACOM-PPO on the
# circular-motion task for a short budget, and plot both (results in runs/demo/).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$ROOT/scripts/setup_env.sh" ""  # no extras; an explicit argument keeps ours from leaking in
cd "$ROOT"
roscom demo "$@"
