#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Blender 4.3 (Python 3.13) is in Debian 13, not 12. This script keeps a Debian 13 root filesystem
# (debootstrap, from the Debian mirror apt already uses), builds microcap._core in it for its
# Python, and runs the Blender test suite with its Blender:
#   scripts/blender43.sh setup      create the root once (cached) and build into build-blender43/
#   scripts/blender43.sh test ARGS  run tests/blender under Blender 4.3 (ARGS go to pytest's runner)
#   scripts/blender43.sh run CMD    run a command inside it, with the project at /src
# Mounts live in a private mount namespace (unshare), so they vanish with the command and never
# linger over the work tree. Needs root.
set -euo pipefail
cd "$(dirname "$0")/.."
project=$(pwd)
root=${MICROCAP_TRIXIE_ROOT:-/var/cache/microcap/trixie}
packages=blender,python3-numpy,python3-pytest,g++,cmake,ninja-build,pkg-config,pybind11-dev,python3-dev,libglm-dev,nlohmann-json3-dev,libusb-1.0-0-dev,libhidapi-dev,libsqlite3-dev

die() { echo "blender43.sh: $*" >&2; exit 1; }
if [ "$(id -u)" -ne 0 ]; then
  command -v sudo >/dev/null || die "needs root (debootstrap, chroot and mounts): run as root or install sudo"
  exec sudo "$0" "$@"
fi

debian_mirror() {
  # The first Debian archive URI in apt's own sources (deb822 or one-line format).
  local uri
  uri=$(grep -hsE '^URIs:' /etc/apt/sources.list.d/*.sources 2>/dev/null |
        awk '{print $2}' | grep -E '/debian/?$' | head -1)
  [ -n "$uri" ] || uri=$(grep -hsE '^deb ' /etc/apt/sources.list /etc/apt/sources.list.d/*.list 2>/dev/null |
        awk '{print $2}' | grep -E '/debian/?$' | head -1)
  [ -n "$uri" ] || die "found no Debian archive in /etc/apt/sources.list*"
  echo "$uri"
}

in_root() {  # command... : run inside the root with the project at /src and ../shared at /shared
  # A private mount namespace needs / to be a mount; inside a plain chroot it is only a folder.
  mountpoint -q / || die "/ is not a mount point (a plain chroot?): bind-mount the chroot onto itself first (mount --bind DIR DIR; mount --make-private DIR)"
  unshare --mount --propagation private -- bash -euc '
    root=$1; project=$2; shift 2
    mkdir -p "$root/src"
    mount --bind "$project" "$root/src"
    # The real test data beside the project (../shared), read-only at /shared, so tests find it
    # where they look on the host: beside /src.
    if [ -d "$project/../shared" ]; then
      mkdir -p "$root/shared"
      mount --bind "$project/../shared" "$root/shared"
      mount -o remount,bind,ro "$root/shared"
    fi
    mount -t proc proc "$root/proc"
    if [ -f /etc/resolv.conf ]; then  # name lookups for apt inside, through the host resolver
      if [ -L "$root/etc/resolv.conf" ] || [ ! -f "$root/etc/resolv.conf" ]; then
        rm -f "$root/etc/resolv.conf"
        : >"$root/etc/resolv.conf"
      fi
      mount --bind /etc/resolv.conf "$root/etc/resolv.conf"
    fi
    mount --rbind /dev "$root/dev"
    exec chroot "$root" /usr/bin/env -i HOME=/root PATH=/usr/sbin:/usr/bin:/sbin:/bin LANG=C.UTF-8 "$@"
  ' in_root "$root" "$project" "$@"
}

setup() {
  if [ ! -x "$root/usr/bin/blender" ]; then
    command -v debootstrap >/dev/null || {
      echo "blender43.sh: installing debootstrap"
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null ||
        { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null; }
    }
    local mirror
    mirror=$(debian_mirror)
    echo "blender43.sh: creating the Debian 13 root in $root (a few minutes, once)"
    rm -rf "$root.partial"
    mkdir -p "$(dirname "$root")"
    debootstrap --variant=minbase --include="$packages" trixie "$root.partial" "$mirror" \
      >"$(dirname "$root")/debootstrap.log" 2>&1 ||
      die "debootstrap failed; see $(dirname "$root")/debootstrap.log"
    ln -sf /proc/mounts "$root.partial/etc/mtab"  # Blender lists mounted drives from it
    mv "$root.partial" "$root"
  fi
  # A root made before the project needed more packages gets them here (same list as above).
  local missing
  missing=$(in_root dpkg-query -W -f='${Package} ${Status}\n' ${packages//,/ } 2>/dev/null |
            grep -v "install ok installed" | cut -d' ' -f1 || true)
  missing="$missing $(for p in ${packages//,/ }; do in_root dpkg-query -W "$p" >/dev/null 2>&1 || echo "$p"; done)"
  if [ -n "${missing// /}" ]; then
    echo "blender43.sh: installing into the Debian 13 root:" $missing
    in_root apt-get update -qq >/dev/null
    in_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing >/dev/null ||
      die "installing $missing into $root failed"
  fi
  # Configure once; the build directory is the project's, ignored by git.
  if [ ! -f build-blender43/build.ninja ]; then
    mkdir -p build-blender43
    in_root cmake -S /src -B /src/build-blender43 -G Ninja -DCMAKE_BUILD_TYPE=Release \
      -DPython_EXECUTABLE=/usr/bin/python3 -DMICROCAP_TESTS=OFF -DMICROCAP_BENCH=OFF \
      >build-blender43/configure.log 2>&1 ||
      { cat build-blender43/configure.log >&2; die "configuring build-blender43 failed"; }
  fi
  in_root ninja -C /src/build-blender43 --quiet || die "building build-blender43 failed"
}

case "${1:-}" in
  setup) setup ;;
  test)
    shift
    setup
    in_root blender -b --factory-startup --python-exit-code 1 \
      --python /src/tests/blender/run_in_blender.py -- --build /src/build-blender43/python "$@" /src/tests/blender
    ;;
  run) shift; in_root "$@" ;;
  *) die "usage: scripts/blender43.sh setup | test [--junitxml FILE] | run CMD..." ;;
esac
