# Source me (bash): the environment a ROS user gets from /opt/ros/jazzy/setup.bash, for this
# project's ROS 2 from PyPI (.venv, made by scripts/setup.sh) and colcon (.venv-colcon, made by
# scripts/colcon_build.sh). Then `cd ros2_ws && colcon build` builds every package under src/,
# and `source ros2_ws/install/setup.bash` puts the overlay on top.
_ncs_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_ncs_venv="${NCS_VENV:-$_ncs_root/.venv}"
_ncs_colcon="${NCS_COLCON_VENV:-$_ncs_root/.venv-colcon}"
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE  # a parent from another venv must not pin the loader path
export VIRTUAL_ENV="$_ncs_venv"       # CMake's FindPython3 (rosidl's generators) takes this venv
export PATH="$_ncs_venv/bin:$_ncs_colcon/bin:$PATH"  # python3: the venv's; colcon: its own venv's
export AMENT_PREFIX_PATH="$_ncs_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_ncs_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
unset _ncs_root _ncs_venv _ncs_colcon
