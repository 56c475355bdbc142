#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Makes the README's pictures with Blender's own image API (scaled, saved as JPEG):
#   docs/demo.jpg  the main job's contact sheet (scripts/demo.sh writes out/demo.png), 1200 px wide;
#   docs/live.jpg  Blender's window while scripts/live.sh drives the character live (under
#                  xvfb-run when there is no display), 1000 px wide.
#   scripts/docs_pictures.sh
set -euo pipefail
cd "$(dirname "$0")/.."
[ -f out/demo.png ] || scripts/demo.sh
mkdir -p out
display=()
[ -n "${DISPLAY:-}" ] || display=(xvfb-run -a -s "-screen 0 1400x860x24")
"${display[@]}" scripts/live.sh --port 6979 --screenshot "$(pwd)/out/live.png" --after 12 >/dev/null

to_jpeg() {  # source, target, width
  blender -b --factory-startup --python-exit-code 1 --python-expr "
import bpy
image = bpy.data.images.load('$(pwd)/$1')
w, h = image.size
image.scale($3, round(h * $3 / w))
scene = bpy.context.scene
scene.render.image_settings.file_format = 'JPEG'
scene.render.image_settings.quality = 85
image.save_render('$(pwd)/$2', scene=scene)
" >/dev/null
  echo "$2: $(stat -c %s "$2") bytes"
}
to_jpeg out/demo.png docs/demo.jpg 1200
to_jpeg out/live.png docs/live.jpg 1000
