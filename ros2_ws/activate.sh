# Enter the quadpend environment in the current shell:   source ros2_ws/activate.sh
#
# Activates the venv, sources the ROS 2 underlay (a full /opt/ros install when there is one, else the
# PyPI wheels inside the venv) and the colcon overlay (ros2_ws/install/setup.bash) when it was built.
# Safe to source from scripts that run under `set -u` or `set -e`: the caller's options are restored.
# Run ros2_ws/bootstrap.sh (or `make setup`) first.

_qp_opts="$-"
set +u
set +e

_qp_ws="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)"
_qp_venv="${QUADPEND_VENV:-$_qp_ws/.venv}"
# shellcheck source=ros2_ws/detect_ros.sh
. "$_qp_ws/detect_ros.sh"
quadpend_detect_ros

if [ ! -x "$_qp_venv/bin/python" ]; then
  echo "quadpend: no venv at $_qp_venv; run 'make setup' (ros2_ws/bootstrap.sh) first" >&2
else
  if [ "$QUADPEND_ROS_MODE" = system ] && [ -n "$QUADPEND_ROS_SETUP" ]; then
    # shellcheck disable=SC1090
    . "$QUADPEND_ROS_SETUP"
  fi
  # shellcheck disable=SC1091
  . "$_qp_venv/bin/activate"
  if [ "$QUADPEND_ROS_MODE" = wheels ]; then
    # shellcheck disable=SC1091
    . "$_qp_venv/local_setup.sh"
  fi
  if [ -f "$_qp_ws/install/setup.bash" ]; then
    # shellcheck disable=SC1091
    . "$_qp_ws/install/setup.bash"
  fi
  # the `quadpend` command (an ament_python console script, installed beside the node executables)
  case ":$PATH:" in
    *":$_qp_ws/install/quadpend_control/lib/quadpend_control:"*) ;;
    *) export PATH="$_qp_ws/install/quadpend_control/lib/quadpend_control:$PATH" ;;
  esac
  export QUADPEND_ROOT="$(dirname "$_qp_ws")"
  export COLCON_DEFAULTS_FILE="$_qp_ws/colcon_defaults.yaml"
fi

case "$_qp_opts" in *u*) set -u ;; esac
case "$_qp_opts" in *e*) set -e ;; esac
unset _qp_opts _qp_ws _qp_venv
