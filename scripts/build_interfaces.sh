#!/usr/bin/env bash
# Build the message packages that have no PyPI wheel (interfaces/*: tf2_msgs) from their
# definitions with the rosidl generator wheels, and install them into the venv, as colcon would
# on a ROS machine. Run by `make venv`; needs cmake and a C/C++ compiler, no network.
# A ROS 2 machine does not run this: it has the real packages (package.xml exec_depend).
set -euo pipefail
VENV="$(cd "${1:-.venv}" && pwd)"
REPO="$(cd "$(dirname "$0")/.." && pwd)"
BUILD="$(mktemp -d)"
trap 'rm -rf "$BUILD"' EXIT
export PATH="$VENV/bin:$PATH" AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
for package in "$REPO"/interfaces/*/; do
  name="$(basename "$package")"
  mkdir -p "$BUILD/$name"
  if ! (cmake -S "$package" -B "$BUILD/$name" -DCMAKE_INSTALL_PREFIX="$VENV" \
          -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
        && cmake --build "$BUILD/$name" -j 2 && cmake --install "$BUILD/$name") \
      > "$BUILD/$name.log" 2>&1; then
    cat "$BUILD/$name.log" >&2
    echo "build_interfaces: building $name failed (log above)" >&2
    exit 1
  fi
  echo "built $name into $VENV"
done
