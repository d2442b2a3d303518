# Read by colcon (colcon-defaults) when run in this folder: `cd ros2_ws && colcon build`.
build:
  # the interface package's tests (ament_lint) are not built: the project's tests are in tests/
  cmake-args: ["-DBUILD_TESTING=OFF"]
