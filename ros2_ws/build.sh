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
# setuptools skips byte-compiling when PYTHONDONTWRITEBYTECODE is set, and then every process of the graph
# compiles the modules it imports again (docs/performance.md, "Bytecode compiled at build time").
python -m compileall -q -j 0 "$WS_DIR"/install/*/lib/python*/site-packages > "$WS_DIR/log/compileall.out" 2>&1 \
  || { tail -n 20 "$WS_DIR/log/compileall.out" >&2; echo "quadpend build: byte-compiling ros2_ws/install failed" >&2; exit 1; }
