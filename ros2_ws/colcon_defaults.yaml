# colcon defaults for the quadpend workspace; activate.sh points COLCON_DEFAULTS_FILE here.
# Run colcon from ros2_ws/: the packages live in ../src, and build/ install/ log/ land in ros2_ws/.
build:
  base-paths: ["../src"]
  cmake-args: ["-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release"]
  event-handlers: ["console_direct-", "console_cohesion+", "desktop_notification-", "status-", "terminal_title-"]
list:
  base-paths: ["../src"]
info:
  base-paths: ["../src"]
test:
  base-paths: ["../src"]
