#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Blender 5.x is in Debian sid (unstable). scripts/blender43.sh --suite sid: a Debian sid root in
# /var/cache/microcap/sid ($MICROCAP_SID_ROOT), microcap._core built in it into build-blender5/:
#   scripts/blender5.sh setup | test [--junitxml FILE] | run CMD...
# sid moves every day: its Blender may be uninstallable for a while (setup then fails and says why).
exec "$(dirname "$0")/blender43.sh" --suite sid "$@"
