#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Opens Blender with the MicroCap add-on and the reference character, with the simulator
# streaming the built-in performance live over UDP (MicroCap frames, 127.0.0.1:PORT), and drives
# the character live: the panel's Start, then a T-pose calibration with a countdown while the
# simulated performer holds the T-pose. Runs until Blender is closed.
#   scripts/live.sh [--port PORT] [--screenshot FILE [--after S] [--status FILE]]
# --screenshot: S seconds (default 10) after live started, save a screenshot of the window, write
# the live status (--status, JSON) and quit: for tests and the docs' pictures. Needs a display:
# without $DISPLAY (or $WAYLAND_DISPLAY) it says so and exits with code 2 (xvfb-run gives one).
set -euo pipefail
cd "$(dirname "$0")/.."
port=6970
session_args=()
while (($#)); do
  case $1 in
    --port) port=$2; shift 2 ;;
    --screenshot|--after|--status) session_args+=("$1" "$2"); shift 2 ;;
    *) echo "live.sh: unknown argument '$1' (usage: live.sh [--port PORT] [--screenshot FILE [--after S] [--status FILE]])" >&2; exit 2 ;;
  esac
done
if [ -z "${DISPLAY:-}" ] && [ -z "${WAYLAND_DISPLAY:-}" ]; then
  echo "live.sh: no display (\$DISPLAY is unset): live mode opens Blender's window. Run it in a" >&2
  echo "desktop session or under xvfb-run, or use scripts/demo.sh for the headless conversion." >&2
  exit 2
fi
scripts/setup.sh >/dev/null
blender -b --factory-startup --python scripts/make_character.py -- --out build/character.blend >/dev/null
url="udp://127.0.0.1:$port?protocol=microcap"
# The built-in performance, a 3 s T-pose first (to calibrate on), played back and forth.
build/bin/microcap simulate --to "udp://127.0.0.1:$port" --prelude tpose:3 --noise 0.3 --loop 20 \
  --truth build/live-truth.npz &
sim=$!
trap 'kill "$sim" 2>/dev/null || true' EXIT
echo "live.sh: simulator streaming to $url"
blender --factory-startup build/character.blend --python scripts/live_session.py -- --url "$url" "${session_args[@]}"
