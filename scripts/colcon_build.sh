#!/usr/bin/env bash
# Build the ROS 2 workspace ros2_ws/ (every package under src/, linked from ros2_ws/src/) with
# colcon, as a ROS user would: `cd ros2_ws && colcon build`. Sets up .venv (scripts/setup.sh)
# and colcon's own venv (.venv-colcon, pinned by requirements-colcon.txt) first if needed.
# Arguments go to `colcon build` (e.g. --build-base B --install-base I, --packages-select P).
# Then: source ros2_ws/install/setup.bash (or the --install-base's setup.bash).
set -euo pipefail
# The whole script is one function, read in full before it runs: editing this file while it runs
# cannot change what a running set-up does.
main() {
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${PYTHON:-python3}"
cvenv="${NCS_COLCON_VENV:-$root/.venv-colcon}"
bash "$root/scripts/setup.sh"
stamp="$cvenv/.ncs-colcon-stamp"
want="$(sha256sum < "$root/requirements-colcon.txt" | cut -d" " -f1)"
if ! { [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x "$cvenv/bin/colcon" ]; }; then
  log="$(mktemp "${TMPDIR:-/tmp}/ncs-colcon-setup.XXXXXX.log")"
  { [ -x "$cvenv/bin/python" ] || "$py" -m venv "$cvenv"; } >>"$log" 2>&1 \
    && "$cvenv/bin/python" -m pip install --disable-pip-version-check -r "$root/requirements-colcon.txt" >>"$log" 2>&1 \
    || { echo "colcon set-up: installing colcon into $cvenv failed; its output is in $log" >&2; exit 1; }
  echo "$want" > "$stamp"
  rm -f "$log"
fi
# shellcheck source=ros_env.sh
source "$root/scripts/ros_env.sh"
cd "$root/ros2_ws"
exec colcon build "$@"
}
main "$@"; exit $?
