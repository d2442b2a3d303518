#!/bin/bash
# Builds rcl_pingpong (bench/rtt/rcl_pingpong.c) against the headers and shared libraries the
# PyPI ROS wheels install into the venv: bash bench/rtt/build.sh [OUT_BINARY]
set -e
HERE="$(cd "$(dirname "$0")" && pwd)"
V=${VENV:-$HERE/../../.venv}
OUT=${1:-${TMPDIR:-/tmp}/ncs_rtt/rcl_pingpong}
mkdir -p "$(dirname "$OUT")"
INC=$(for d in "$V"/include/*/; do printf -- '-I%s ' "$d"; done)
PYLIB=$("$V/bin/python" -c "import sysconfig;print(sysconfig.get_config_var('LIBDIR'))")
PYVER=$("$V/bin/python" -c "import sys;print(f'{sys.version_info[0]}.{sys.version_info[1]}')")
# librcl from the wheels also links the *_rosidl_generator_py libraries: link libpython too
gcc -O2 -Wall -o "$OUT" "$HERE/rcl_pingpong.c" $INC -L"$V/lib" \
  -lrcl -lrmw -lrcutils -lrosidl_runtime_c -lncs_interfaces__rosidl_typesupport_c -lncs_interfaces__rosidl_generator_c \
  -Wl,--no-as-needed -L"$PYLIB" -lpython"$PYVER" -Wl,-rpath,"$PYLIB" -Wl,--as-needed \
  -Wl,--allow-shlib-undefined -Wl,-rpath-link,"$V/lib" $(for d in "$V"/lib/python"$PYVER"/site-packages/ros_*.libs; do printf -- '-Wl,-rpath-link,%s ' "$d"; done)
echo "$OUT"
