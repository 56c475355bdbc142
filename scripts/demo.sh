#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# The main job, end to end, on a fresh Debian 12 machine:
#   1. scripts/setup.sh: install what is missing and build into build/;
#   2. simulate a suit of 16 IMUs on MicroCap's built-in performance (T-pose, walk, arm raise,
#      squat, turn), record the stream into a take and assign its sensors from the truth;
#   3. convert the take in `blender -b` onto the reference character (scripts/batch_convert.py):
#      out/demo.blend (the character with the take as an Action), out/demo.bvh and a rendered
#      contact sheet out/demo.png.
# Usage: scripts/demo.sh [--force]   (--force converts again even if out/ is up to date)
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
force=()
[ "${1:-}" = "--force" ] && force=(--force)

scripts/setup.sh
microcap=build/bin/microcap
work=build/demo
mkdir -p "$work" out

echo "demo: simulating the built-in performance (16 sensors, 100 Hz, 2 s T-pose first)"
rm -f "$work/demo.bin" "$work/demo.mctake"
"$microcap" simulate --to "file://$work/demo.bin" --prelude tpose:2 --fast --noise 0.3 --seed 7
"$microcap" record "file://$work/demo.bin?protocol=microcap" --out "$work/demo.mctake"
"$microcap" assign "$work/demo.mctake" --truth "$work/demo.bin.truth.npz" >/dev/null
"$microcap" info "$work/demo.mctake" | sed -n 1,3p

echo "demo: converting onto the reference character in Blender (background)"
blender -b --factory-startup --python-exit-code 1 --python scripts/make_character.py -- \
    --out build/character.blend 2>&1 | grep -E "^make_character" || true
blender -b --factory-startup --python-exit-code 1 --python scripts/batch_convert.py -- \
    "$work/demo.mctake" --out out --formats blend,bvh,png --force 2>&1 \
  | grep -E "^(\[|batch_convert|  |overall)" || true
for f in out/demo.blend out/demo.bvh out/demo.png; do
  [ -s "$f" ] || { echo "demo: $f was not written" >&2; exit 1; }
done

cat <<MSG

demo: done.
  $root/out/demo.blend   the reference character with the solved take as an Action (NLA strip)
  $root/out/demo.bvh     the solved H-Anim motion (BVH, metres, Y up)
  $root/out/demo.png     a contact sheet of 8 poses rendered with Workbench
Open the .blend with:   blender $root/out/demo.blend    (then press Space to play)
Import the BVH into any scene with File > Import > Motion Capture (.bvh), scale 1.0.
MSG
