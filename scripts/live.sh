#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Opens Blender with the MicroCap add-on and the reference character, with the simulator
# streaming the built-in performance live over UDP (MicroCap frames on 127.0.0.1:6970) until
# Blender is closed. Needs a display: without $DISPLAY (or $WAYLAND_DISPLAY) it says so and
# exits with code 2.
#   scripts/live.sh [PORT]
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${DISPLAY:-}" ] && [ -z "${WAYLAND_DISPLAY:-}" ]; then
  echo "live.sh: no display (\$DISPLAY is unset): live mode opens Blender's window. Run it in a" >&2
  echo "desktop session, or use scripts/demo.sh for the headless conversion." >&2
  exit 2
fi
port=${1:-6970}
scripts/setup.sh
blender -b --factory-startup --python scripts/make_character.py -- --out build/character.blend >/dev/null
build/bin/microcap simulate --to "udp://127.0.0.1:$port" --prelude tpose:3 --noise 0.3 &
sim=$!
trap 'kill "$sim" 2>/dev/null || true' EXIT
# The add-on from addon/, the native package from build/python; the source URL is left for the
# add-on's live panel (another engineer's UI) in the scene's custom property.
MICROCAP_LIVE_SOURCE="udp://127.0.0.1:$port?protocol=microcap" \
blender build/character.blend --python-expr "
import sys, bpy
sys.path[:0] = ['$PWD/addon', '$PWD/build/python']
import addon_utils
try:
    import microcap_blender
    microcap_blender.register()
except Exception as exc:
    print('live.sh: the add-on did not register:', exc)
bpy.context.scene['microcap_live_source'] = 'udp://127.0.0.1:$port?protocol=microcap'
print('live.sh: simulator streaming to udp://127.0.0.1:$port (protocol microcap)')
"
