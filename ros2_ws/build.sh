#!/usr/bin/env bash
# Build the quadpend packages with colcon into ros2_ws/{build,install,log}. Runs the bootstrap first.
# Extra arguments go to `colcon build` (e.g. --packages-select quadpend_msgs).
set -euo pipefail
WS_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
"$WS_DIR/bootstrap.sh"
# shellcheck source=ros2_ws/activate.sh
. "$WS_DIR/activate.sh"
mkdir -p "$WS_DIR/log"
cd "$WS_DIR"
if ! colcon build "$@" > "$WS_DIR/log/colcon-build.out" 2>&1; then
  tail -n 40 "$WS_DIR/log/colcon-build.out" >&2
  pkg="$(grep -oE 'Failed +<<< [a-z_]+' "$WS_DIR/log/colcon-build.out" | head -n1 | awk '{print $3}')"
  echo "quadpend build: colcon build failed${pkg:+ in package $pkg} (full output: ros2_ws/log/colcon-build.out)" >&2
  exit 1
fi
grep -E '^Summary:' "$WS_DIR/log/colcon-build.out" || true
