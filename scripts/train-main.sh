#!/usr/bin/env bash
# train-main.sh — the main job: SO-SAC with the recovery recipe on real TORCS lane keeping
# (g-track-1, the lineage's setting, reward paper-a; configs/main-torcs.toml), ending with a
# summary and a learning-curve plot. Where TORCS cannot be installed (not Debian),
# it says so and trains SO-DDPG on MuJoCo InvertedPendulum-v5 instead.
#
#   scripts/train-main.sh [extra sorl train options]
set -euo pipefail
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
"$REPO/scripts/setup.sh" --no-torcs
SORL="$REPO/.venv/bin/sorl"
if "$REPO/scripts/install-torcs.sh" && "$SORL" torcs check >/dev/null 2>&1; then
  exec "$SORL" train --config "$REPO/configs/main-torcs.toml" "$@"
fi
echo "train-main: TORCS is not available here (see the messages above); falling back to" \
     "the MuJoCo task InvertedPendulum-v5" >&2
exec "$SORL" train --config "$REPO/configs/main-mujoco.toml" "$@"
