#!/usr/bin/env bash
# Create .venv (idempotent) with the pinned dependencies, every Python package under src/
# installed in editable mode (with its ament index entry and share/ data files), and the ROS 2
# interface package src/ncs_interfaces built from pip wheels alone and installed into the venv.
#
# Re-running is cheap: each part runs again only when what it depends on changed since its last
# successful run (a stamp per part). Environment: PYTHON (interpreter that creates the venv,
# default python3), NCS_VENV (the venv, default .venv), NCS_JOBS (parallel build jobs).
# Needs: Python 3.10-3.12 with its headers (Python.h), a C and a C++ compiler, access to PyPI.
# A failure prints one line naming the step and its log.
set -euo pipefail
# The whole script is one function, read in full before it runs: editing this file while it runs
# cannot change what a running set-up does.
main() {
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
py="${PYTHON:-python3}"
venv="${NCS_VENV:-$root/.venv}"
venv="$(mkdir -p "$(dirname "$venv")" && cd "$(dirname "$venv")" && pwd)/$(basename "$venv")"
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE  # a parent from another venv must not pin our loader path
log="$(mktemp "${TMPDIR:-/tmp}/ncs-setup.XXXXXX.log")"

fail() { [ -s "$log" ] || rm -f "$log"; echo "set-up: $*" >&2; exit 1; }
# step WHAT CMD...: run CMD with its output in the log; on failure one line and exit 1
step() {
  local what="$1"; shift
  echo "== $what: $*" >>"$log"
  "$@" >>"$log" 2>&1 || fail "$what failed (exit $?); its output is in $log"
}
digest() { sha256sum | cut -d" " -f1; }
# one set-up at a time per venv (a test's colcon build may start one while another runs)
mkdir -p "$venv"
if command -v flock >/dev/null; then
  exec 9>"$venv/.ncs-setup.lock"
  flock 9
fi

# 1. Python packages ------------------------------------------------------------------------
stamp="$venv/.ncs-setup-stamp"
want="$( (cat requirements.txt requirements-build.txt src/*/setup.py src/*/setup.cfg; ls src/*/*/__init__.py) \
         | digest)"
if ! { [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x "$venv/bin/ncs" ]; }; then
  command -v "$py" >/dev/null || fail "no Python interpreter '$py' (set PYTHON=/path/to/python3.11)"
  if [ ! -x "$venv/bin/python" ]; then
    step "creating the venv $venv" "$py" -m venv "$venv"
  fi
  pip=("$venv/bin/python" -m pip install --disable-pip-version-check)
  # run-time and build-time pins together, so that neither set can move the other's versions
  step "installing the pinned requirements" "${pip[@]}" -r requirements.txt -r requirements-build.txt
  pkgs=()
  for d in src/*/; do
    [ -f "$d/setup.py" ] && [ "$d" != src/ncs_cli/ ] && pkgs+=(-e "$d")
  done
  step "installing the packages under src/ (editable)" "${pip[@]}" --no-deps "${pkgs[@]}"
  # the `ncs` command (ncs_cli) last, in its own call: re-installing a package that held the
  # script before (ncs_engine, up to its move) must not remove it after ncs_cli wrote it
  step "installing the ncs command (src/ncs_cli, editable)" "${pip[@]}" --no-deps -e src/ncs_cli/
  [ -x "$venv/bin/ncs" ] || fail "no $venv/bin/ncs after installing src/ncs_cli"
  echo "$want" > "$stamp"
  rm -f "$venv/.ncs-data-stamp"
fi
# An editable install leaves out setup.py's data_files (the ament index entry, package.xml, the
# DDS profile and parameter files in share/<pkg>/): install them into the venv, where
# ncs_core.share finds them as in any installed prefix (again whenever one of them changes).
dstamp="$venv/.ncs-data-stamp"
dwant="$( (cat src/*/setup.py; for f in src/*/package.xml src/*/resource/* ros2_ws/dds/* ros2_ws/config/* \
           docs/paper_tables.yaml; do echo "== $f"; cat "$f"; done) | digest)"
if ! { [ -f "$dstamp" ] && [ "$(cat "$dstamp")" = "$dwant" ]; }; then
  for d in src/*/; do
    [ -f "$d/setup.py" ] || continue
    (cd "$d" && step "installing the data files of $d" "$venv/bin/python" setup.py -q install_data \
        --install-dir "$venv" --force)
  done
  echo "$dwant" > "$dstamp"
fi

# 1b. The engine's C kernel --------------------------------------------------------------------
# built here, so that the first run compiles nothing; it is named by a digest of its sources,
# flags and compiler, so a changed source is rebuilt by the next run with nothing to run by hand
command -v "${CC:-cc}" >/dev/null || fail "no C compiler ('${CC:-cc}'): the engine's kernel is C; install gcc"
step "building the engine's C kernel" "$venv/bin/python" -m ncs_engine.build

# 2. The interface package (ament_cmake + rosidl) -------------------------------------------
istamp="$venv/.ncs-interfaces-stamp"
recipe=1  # bump when the build below changes in a way that needs a rebuild
iwant="$( (echo "$recipe"; cat requirements-build.txt
           find src/ncs_interfaces -type f | LC_ALL=C sort | while read -r f; do echo "== $f"; cat "$f"; done) | digest)"
if ! { [ -f "$istamp" ] && [ "$(cat "$istamp")" = "$iwant" ] \
       && [ -f "$venv/share/ament_index/resource_index/packages/ncs_interfaces" ]; }; then
  t0=$(date +%s%N)
  vpy="$venv/bin/python3"
  pyinc="$("$vpy" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
  npinc="$("$vpy" -c 'import numpy; print(numpy.get_include())')"
  [ -f "$pyinc/Python.h" ] || fail "no Python.h in $pyinc: install this Python's development headers (e.g. python3.11-dev)"
  command -v "${CC:-cc}" >/dev/null || fail "no C compiler ('${CC:-cc}'): install gcc"
  command -v "${CXX:-c++}" >/dev/null || fail "no C++ compiler ('${CXX:-c++}'): install g++"
  # CMake from the pinned PyPI wheel (requirements-build.txt), not the system's: the same version
  # on every machine, present on a fresh one.
  cmake="$venv/bin/cmake"
  [ -x "$cmake" ] || fail "no $cmake (the cmake wheel of requirements-build.txt is not installed)"
  # The generator wheels' *_rosidl_generator_pyExport.cmake name the wheel build host's Python
  # and numpy include folders (/opt/python/cp3XX-cp3XX/...): point them at this venv's.
  mapfile -t exports < <(grep -l "/opt/python/" "$venv"/share/*/cmake/*_rosidl_generator_pyExport.cmake 2>/dev/null || true)
  if [ "${#exports[@]}" -gt 0 ]; then
    step "pointing the rosidl exports at this venv's include folders" sed -i -E \
      -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/lib/python3\.[0-9]+/site-packages/numpy/[^;\"]*/include#${npinc}#g" \
      -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/include/python3\.[0-9]+#${pyinc}#g" "${exports[@]}"
    if grep -q "/opt/python/" "${exports[@]}"; then
      fail "include folders of the wheel build host left in: $(grep -l /opt/python/ "${exports[@]}" | head -1)"
    fi
  fi
  build="$(mktemp -d "${TMPDIR:-/tmp}/ncs-interfaces-build.XXXXXX")"
  export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
  export CMAKE_PREFIX_PATH="$venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
  export PATH="$venv/bin:$PATH"
  step "configuring src/ncs_interfaces" "$cmake" -S src/ncs_interfaces -B "$build" \
    -DCMAKE_BUILD_TYPE=Release -DBUILD_TESTING=OFF \
    -DCMAKE_PREFIX_PATH="$venv" -DCMAKE_INSTALL_PREFIX="$venv" -DPython3_EXECUTABLE="$vpy"
  step "building src/ncs_interfaces" "$cmake" --build "$build" -j "${NCS_JOBS:-$(nproc)}"
  # Installed through a staging folder, each file renamed into place: `cmake --install` rewrites
  # an existing file in place, which would pull a shared library from under a process using it.
  stage="$build/stage"
  DESTDIR="$stage" step "installing src/ncs_interfaces (staged)" "$cmake" --install "$build"
  place() {
    local f
    (cd "$stage$venv" && find . ! -type d) | while read -r f; do
      mkdir -p "$venv/$(dirname "$f")" && cp -a "$stage$venv/$f" "$venv/$f.ncs-new" \
        && mv -f "$venv/$f.ncs-new" "$venv/$f" || return 1
    done
  }
  step "installing src/ncs_interfaces into $venv" place
  step "importing the installed ncs_interfaces" "$vpy" -c \
    "from ncs_interfaces.msg import Sample, Ticks, LaneBlock; from ncs_interfaces.srv import PrepareEpisode, CloseRecording; from ncs_interfaces.action import RunEpisode"
  rm -rf "$build"
  echo "$iwant" > "$istamp"
  ms=$(( ($(date +%s%N) - t0) / 1000000 ))
  echo "set-up: ncs_interfaces built and installed into $venv in $((ms / 1000)).$(( ms % 1000 / 100 )) s" >&2
fi
rm -f "$log"
echo "set-up: $venv ready" >&2
}
main "$@"; exit $?
