#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Builds the Blender add-on zips, one per Blender / Python version, into build/:
#   build/microcap_blender-VERSION-blenderB-pyP-linux-x64.zip
# each holding microcap_blender/ (the add-on, with blender_manifest.toml for 4.2+ and bl_info for
# older Blenders) and, inside it, the native package microcap/ (its _core*.so and rigs/) so that
# core.py's bundled import works, plus the mapping presets (mappings/).
#   build/python            the host's build: Debian 12's Blender 3.4, Python 3.11
#   build-blender43/python  the Debian 13 root's (scripts/blender43.sh): Blender 4.3, Python 3.13
#   build-blender5/python   the Debian sid root's (scripts/blender5.sh): Blender 5.x, Python 3.14
# A build directory without a built _core is skipped and said so. Exits non-zero if no zip was made.
# Install: Blender < 4.2: Preferences > Add-ons > Install (bpy.ops.preferences.addon_install);
# 4.2+: blender --command extension install-file -r user_default --enable ZIP.
set -euo pipefail
cd "$(dirname "$0")/.."
project=$(pwd)
out=${MICROCAP_PACKAGE_OUT:-$project/build}
version=$(sed -n 's/^version = "\(.*\)"/\1/p' addon/microcap_blender/blender_manifest.toml)
[ -n "$version" ] || { echo "package.sh: no version in blender_manifest.toml" >&2; exit 1; }
mkdir -p "$out"
made=0
for spec in "build/python:3.4" "build-blender43/python:4.3" "build-blender5/python:5"; do
  pkg=${spec%%:*}/microcap
  blender_version=${spec##*:}
  so=$(ls "$pkg"/_core.cpython-*.so 2>/dev/null | head -1 || true)
  if [ -z "$so" ]; then
    echo "package.sh: skipping Blender $blender_version: no built native module in $pkg (build it first)"
    continue
  fi
  tag=$(basename "$so" | sed -n 's/^_core\.cpython-\([0-9]\)\([0-9]*\)-.*/\1.\2/p')
  stage=$(mktemp -d)
  trap 'rm -rf "$stage"' EXIT
  dest=$stage/microcap_blender
  mkdir -p "$dest"
  cp -r addon/microcap_blender/. "$dest/"
  # The C++ engineer may be rebuilding build/: copy the package under the build lock.
  flock /tmp/microcap-build.lock cp -r "$pkg" "$dest/microcap"
  mkdir -p "$dest/mappings"
  cp rigs/mappings/*.json "$dest/mappings/"
  find "$dest" -name __pycache__ -type d -prune -exec rm -rf {} +
  find "$dest" -name '*.pyc' -delete
  python3 - "$dest/microcap/_core"*.so <<'PY'
import sys  # refuse a half-written module (the ELF header must be there)
with open(sys.argv[1], "rb") as f:
    assert f.read(4) == b"\x7fELF", f"{sys.argv[1]} is not a complete shared object"
PY
  zipfile="$out/microcap_blender-$version-blender$blender_version-py$tag-linux-x64.zip"
  rm -f "$zipfile"
  python3 - "$stage" "$zipfile" <<'PY'
import os, sys, zipfile  # (python's zipfile: the Debian 13 root has no zip command)
stage, target = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as z:
    for folder, dirs, files in os.walk(os.path.join(stage, "microcap_blender")):
        dirs.sort()
        for name in sorted(files):
            path = os.path.join(folder, name)
            z.write(path, os.path.relpath(path, stage))
PY
  rm -rf "$stage"
  trap - EXIT
  echo "package.sh: $zipfile (Blender $blender_version, Python $tag)"
  made=$((made + 1))
done
((made > 0)) || { echo "package.sh: nothing packaged" >&2; exit 1; }
