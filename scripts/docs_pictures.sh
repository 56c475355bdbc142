#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Makes the README's picture, docs/demo.jpg, from the main job's contact sheet (scripts/demo.sh
# writes out/demo.png): scaled to 1200 pixels wide and saved as JPEG by Blender's own image API.
#   scripts/docs_pictures.sh
set -euo pipefail
cd "$(dirname "$0")/.."
[ -f out/demo.png ] || scripts/demo.sh
blender -b --factory-startup --python-exit-code 1 --python-expr "
import bpy
image = bpy.data.images.load('$(pwd)/out/demo.png')
w, h = image.size
image.scale(1200, round(h * 1200 / w))
scene = bpy.context.scene
scene.render.image_settings.file_format = 'JPEG'
scene.render.image_settings.quality = 85
image.save_render('$(pwd)/docs/demo.jpg', scene=scene)
" >/dev/null
echo "docs/demo.jpg: $(stat -c %s docs/demo.jpg) bytes"
