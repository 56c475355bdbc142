#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Installs every Debian package MicroCap needs (only what is missing; quiet when all is there),
# then configures and builds into build/. Safe to run again: it does only what is left to do.
#   scripts/setup.sh              release build in build/
#   scripts/setup.sh --packages   only the packages (scripts/test.sh, before it makes the roots)
#   scripts/setup.sh --sanitize   also an ASan + UBSan build (C++ tests and Python module) in
#                                 build-sanitize/
set -euo pipefail
cd "$(dirname "$0")/.."

packages=(
  build-essential cmake ninja-build pkg-config
  libglm-dev nlohmann-json3-dev pybind11-dev python3-dev python3-numpy python3-pytest
  python3-pytest-xdist  # the Python suites run on every core (scripts/test.sh)
  libgtest-dev libbenchmark-dev libsqlite3-dev libusb-1.0-0-dev libhidapi-dev
  clang libclang-rt-14-dev
  blender libegl1 libegl-mesa0  # EGL + Mesa: Blender renders headless (demo.sh) through them
  xvfb xauth libgl1-mesa-dri libglx-mesa0  # a display and software OpenGL for Blender's window (live.sh tests, xvfb-run)
  debootstrap  # the Debian 13 and sid roots for Blender 4.3 and 5.x (scripts/blender43.sh)
  slurm-wlm munge  # a one-node Slurm cluster for batch_convert.py --slurm (tests/python/test_slurm_batch.py)
  liblo-tools python3-liblo  # an independent OSC implementation: the VMC tests' real peer (oscsend, liblo)
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "microcap setup: installing ${missing[*]}"
  as_root=()
  if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null || { echo "microcap setup: run as root or install sudo to install: ${missing[*]}" >&2; exit 1; }
    as_root=(sudo)
  fi
  export DEBIAN_FRONTEND=noninteractive
  "${as_root[@]}" apt-get update -qq
  "${as_root[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

[ "${1:-}" = "--packages" ] && exit 0

# The system's Python (the one Blender 3.4 from Debian embeds), not any other python3 on PATH.
python=/usr/bin/python3

configure_and_build() {  # dir, extra cmake args...
  local dir=$1; shift
  mkdir -p "$dir"
  # Configuring again is cheap and picks up changed options; its chatter goes to a log.
  cmake -S . -B "$dir" -G Ninja -DPython_EXECUTABLE="$python" "$@" >"$dir/configure.log" 2>&1 ||
    { cat "$dir/configure.log" >&2; echo "microcap setup: configuring $dir failed" >&2; exit 1; }
  local out
  out=$(ninja -C "$dir" --quiet 2>&1) ||
    { echo "$out" >&2; echo "microcap setup: building $dir failed" >&2; exit 1; }
  # Quiet when there was nothing to do; compiler warnings are shown when there was.
  case "$out" in *"no work to do"*) ;; *) [ -z "$out" ] || echo "$out" ;; esac
}

configure_and_build build -DCMAKE_BUILD_TYPE=Release -DMICROCAP_SANITIZE=OFF
if [ "${1:-}" = "--sanitize" ]; then
  # -O1 is what the sanitizers recommend, and it builds faster than -O2.
  configure_and_build build-sanitize -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g" -DMICROCAP_SANITIZE=ON \
    -DMICROCAP_PYTHON=ON -DMICROCAP_TESTS=ON -DMICROCAP_BENCH=OFF
fi
