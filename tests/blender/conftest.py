# SPDX-License-Identifier: GPL-3.0-or-later
"""Puts the add-on's folder (addon/, holding the microcap_blender package) on sys.path, so the
Blender tests import it as an installed add-on would be imported; run_in_blender.py puts the
built microcap package there. The same on Blender 3.4 here and 4.3 in the Debian 13 root
(scripts/blender43.sh bind-mounts the whole project at /src)."""
import os
import sys

ADDON_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "addon")
if ADDON_DIR not in sys.path:
    sys.path.insert(0, ADDON_DIR)
