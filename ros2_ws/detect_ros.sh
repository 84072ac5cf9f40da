# Sourced by bootstrap.sh and activate.sh: decide which ROS 2 to use.
#   QUADPEND_ROS=system  use a full ROS 2 install (already sourced, or /opt/ros/<distro>/setup.bash)
#   QUADPEND_ROS=wheels  use the PyPI wheels in the venv
#   QUADPEND_ROS=auto    (default) system if one is found, else wheels
# Sets QUADPEND_ROS_MODE and, for a system install that still needs sourcing, QUADPEND_ROS_SETUP.
# POSIX-safe under `set -u`.

quadpend_detect_ros() {
  QUADPEND_ROS_MODE=wheels
  QUADPEND_ROS_SETUP=""
  _qp_want="${QUADPEND_ROS:-auto}"
  if [ "$_qp_want" = wheels ]; then
    return 0
  fi
  # A distro already sourced by the caller (and not our own wheel venv, which sets no ROS_DISTRO).
  if [ -n "${ROS_DISTRO:-}" ] && [ -f "/opt/ros/${ROS_DISTRO}/setup.bash" ]; then
    QUADPEND_ROS_MODE=system
    QUADPEND_ROS_SETUP="/opt/ros/${ROS_DISTRO}/setup.bash"
    return 0
  fi
  for _qp_distro in kilted jazzy rolling humble; do
    if [ -f "/opt/ros/$_qp_distro/setup.bash" ]; then
      QUADPEND_ROS_MODE=system
      QUADPEND_ROS_SETUP="/opt/ros/$_qp_distro/setup.bash"
      return 0
    fi
  done
  for _qp_setup in /opt/ros/*/setup.bash; do
    if [ -f "$_qp_setup" ]; then
      QUADPEND_ROS_MODE=system
      QUADPEND_ROS_SETUP="$_qp_setup"
      return 0
    fi
  done
  if [ "$_qp_want" = system ]; then
    echo "quadpend: QUADPEND_ROS=system but no /opt/ros/<distro>/setup.bash was found" >&2
    return 1
  fi
  return 0
}
