#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# The sidebar's MicroCap tab during a live session with warnings, as a picture: the simulator
# streams the built-in performance from 13 of the 16 default sensors (the three right-leg ones
# send nothing), the session calibrates on a second of walking (every sensor moved in the pose),
# and Blender's window (under xvfb-run when there is no display) saves the sidebar.
#   scripts/panel_screenshot.sh [--out FILE] [--status FILE] [--port PORT]
# Default --out docs/images/panel-warnings.png. BLENDER=... picks the Blender (default: blender).
# Needs build/ (scripts/setup.sh) and, without a display, xvfb-run (package xvfb).
set -euo pipefail
cd "$(dirname "$0")/.."
out=docs/images/panel-warnings.png
status=
port=6981
while (($#)); do
  case $1 in
    --out) out=$2; shift 2 ;;
    --status) status=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    *) echo "panel_screenshot.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
[ -x build/bin/microcap ] || { echo "panel_screenshot.sh: no build/bin/microcap: run scripts/setup.sh" >&2; exit 2; }
display=()
if [ -z "${DISPLAY:-}" ] && [ -z "${WAYLAND_DISPLAY:-}" ]; then
  command -v xvfb-run >/dev/null || { echo "panel_screenshot.sh: no display and no xvfb-run (package xvfb)" >&2; exit 2; }
  display=(xvfb-run -a -s "-screen 0 1280x800x24")
fi
blender=${BLENDER:-blender}
tmp=$(mktemp -d)
trap 'kill "${sim:-}" 2>/dev/null || true; rm -rf "$tmp"' EXIT
# A file given on the command line keeps Blender's splash screen away (it would take the clicks).
"$blender" -b --factory-startup --python-expr \
  "import bpy; bpy.ops.wm.save_as_mainfile(filepath='$tmp/empty.blend')" >/dev/null
sensors=()
for joint in Hips Chest lowerneck Head LeftShoulder LeftElbow LeftWrist RightShoulder RightElbow \
             RightWrist LeftHip LeftKnee LeftAnkle; do
  sensors+=(--sensor "$joint")
done
build/bin/microcap simulate --to "udp://127.0.0.1:$port" "${sensors[@]}" --noise 0.3 --loop 5 \
  --truth "$tmp/truth.npz" >/dev/null &
sim=$!
status_args=()
[ -z "$status" ] || status_args=(--status "$(realpath -m "$status")")
"${display[@]}" "$blender" --factory-startup --enable-event-simulate "$tmp/empty.blend" \
  --python scripts/panel_screenshot.py -- --url "udp://127.0.0.1:$port?protocol=microcap" \
  --out "$(realpath -m "$out")" "${status_args[@]}"
[ -f "$out" ] || { echo "panel_screenshot.sh: no picture was saved" >&2; exit 1; }
echo "panel_screenshot.sh: $out ($(stat -c %s "$out") bytes)"
