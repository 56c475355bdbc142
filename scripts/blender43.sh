#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Blender 4.3 (Python 3.13) is in Debian 13, not 12. This script keeps a Debian 13 root filesystem
# (debootstrap, from the Debian mirror apt already uses), builds microcap._core in it for its
# Python, and runs the Blender test suite with its Blender:
#   scripts/blender43.sh root       create the root once (cached), with its packages; no build
#   scripts/blender43.sh setup      the root, then build into build-blender43/
#   scripts/blender43.sh test ARGS  run tests/blender under Blender 4.3 (ARGS go to pytest's runner)
#   scripts/blender43.sh run CMD    run a command inside it, with the project at /src
# With --suite sid first (as scripts/blender5.sh does) the same for Debian sid (unstable) and its
# Blender 5.x: root /var/cache/microcap/sid ($MICROCAP_SID_ROOT), build dir build-blender5/.
# Mounts live in a private mount namespace (unshare), so they vanish with the command and never
# linger over the work tree. Needs root.
set -euo pipefail
cd "$(dirname "$0")/.."
project=$(pwd)
suite=trixie
if [ "${1:-}" = --suite ]; then suite=${2:?--suite needs a Debian suite name}; shift 2; fi
case "$suite" in
  trixie)
    me=blender43.sh; label="Debian 13"; build=build-blender43
    root=${MICROCAP_TRIXIE_ROOT:-/var/cache/microcap/trixie}
    log=$(dirname "$root")/debootstrap.log ;;
  sid)
    me=blender5.sh; label="Debian sid"; build=build-blender5
    root=${MICROCAP_SID_ROOT:-/var/cache/microcap/sid}
    log=$(dirname "$root")/debootstrap-sid.log ;;
  *) echo "blender43.sh: unknown suite $suite (trixie or sid)" >&2; exit 1 ;;
esac
# libegl1 + libegl-mesa0 + libopengl0: Blender renders headless (Workbench contact sheets) through EGL.
packages=blender,libegl1,libegl-mesa0,libopengl0,xvfb,xauth,libgl1-mesa-dri,python3-numpy,python3-pytest,g++,cmake,ninja-build,pkg-config,pybind11-dev,python3-dev,libglm-dev,nlohmann-json3-dev,libusb-1.0-0-dev,libhidapi-dev,libsqlite3-dev
# Blender 5's own builds bundle cattrs and requests for its extensions/asset system (bl_pkg);
# Debian's package does not depend on them, and without them bl_pkg fails to register.
[ "$suite" = trixie ] || packages+=,python3-cattr,python3-requests
# debootstrap does not resolve virtual packages, and sid's blender depends on some (e.g.
# libopenexr-3-4-33-imath-3-2, provided by libopenexr-3-4-33): there apt installs blender after.
bootstrap_packages=$packages
[ "$suite" = trixie ] || bootstrap_packages=${packages#blender,}

die() { echo "$me: $*" >&2; exit 1; }
# The root or its Blender cannot be had from the mirror today (sid breaks now and then): exit 3,
# which scripts/test.sh reports as skipped, not failed.
unavailable() { echo "$me: $*" >&2; exit 3; }
if [ "$(id -u)" -ne 0 ]; then
  command -v sudo >/dev/null || die "needs root (debootstrap, chroot and mounts): run as root or install sudo"
  exec sudo "$0" --suite "$suite" "$@"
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

make_root() {  # the Debian root with its packages (network and disk bound: no compiling)
  # One maker at a time (scripts/test.sh makes the roots in the background while it compiles):
  # a second one waits here, then finds the root made.
  mkdir -p "$(dirname "$root")"
  local lock
  exec {lock}>"$root.lock"
  flock "$lock"
  if [ ! -x "$root/usr/bin/apt-get" ]; then
    command -v debootstrap >/dev/null || {
      echo "$me: installing debootstrap"
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null ||
        { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null; }
    }
    local mirror
    mirror=$(debian_mirror)
    echo "$me: creating the $label root in $root (a few minutes, once)"
    rm -rf "$root.partial"
    mkdir -p "$(dirname "$root")"
    debootstrap --variant=minbase --include="$bootstrap_packages" "$suite" "$root.partial" "$mirror" \
      >"$log" 2>&1 || {
        grep -E '^E:|^W: Failure|depends on|not installable|Couldn.t' "$log" | sort -u | tail -8 >&2 || true
        unavailable "debootstrap of $suite from $mirror failed, so there is no $label root; see $log"; }
    ln -sf /proc/mounts "$root.partial/etc/mtab"  # Blender lists mounted drives from it
    # sid's Release files carry a Valid-Until date (a stable release's do not): a mirror that
    # lags behind, or a root kept for weeks, must still let apt install from it.
    [ "$suite" = trixie ] ||
      echo 'Acquire::Check-Valid-Until "false";' >"$root.partial/etc/apt/apt.conf.d/99microcap-valid-until"
    mv "$root.partial" "$root"
  fi
  # A root made before the project needed more packages gets them here (same list as above).
  local missing
  missing=$(in_root dpkg-query -W -f='${Package} ${Status}\n' ${packages//,/ } 2>/dev/null |
            grep -v "install ok installed" | cut -d' ' -f1 || true)
  missing="$missing $(for p in ${packages//,/ }; do in_root dpkg-query -W "$p" >/dev/null 2>&1 || echo "$p"; done)"
  if [ -n "${missing// /}" ]; then
    echo "$me: installing into the $label root:" $missing
    in_root apt-get update -qq >"$root.apt.log" 2>&1 || {
      cat "$root.apt.log" >&2
      [ -x "$root/usr/bin/blender" ] || unavailable "apt-get update in the $label root failed, so blender cannot be installed"
      die "apt-get update in $root failed"; }
    in_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing \
      >"$root.apt.log" 2>&1 || {
        tail -30 "$root.apt.log" >&2
        [ -x "$root/usr/bin/blender" ] || unavailable "blender cannot be installed into the $label root today (apt says why above)"
        die "installing $missing into $root failed"; }
  fi
  # Configure once; the build directory is the project's, ignored by git.
  flock -u "$lock"
}

setup() {
  make_root
  if [ ! -f "$build/build.ninja" ]; then
    mkdir -p "$build"
    in_root cmake -S /src -B "/src/$build" -G Ninja -DCMAKE_BUILD_TYPE=Release \
      -DPython_EXECUTABLE=/usr/bin/python3 -DMICROCAP_TESTS=OFF -DMICROCAP_BENCH=OFF \
      >"$build/configure.log" 2>&1 ||
      { cat "$build/configure.log" >&2; die "configuring $build failed"; }
  fi
  in_root ninja -C "/src/$build" --quiet || die "building $build failed"
}

case "${1:-}" in
  root) make_root ;;
  setup) setup ;;
  test)
    shift
    setup
    in_root blender -b --factory-startup --python-exit-code 1 \
      --python /src/tests/blender/run_in_blender.py -- --build "/src/$build/python" "$@" /src/tests/blender
    ;;
  run) shift; in_root "$@" ;;
  *) die "usage: scripts/$me root | setup | test [--junitxml FILE] | run CMD..." ;;
esac
