#!/usr/bin/env bash
# Renders the Blender add-on's screenshot, docs/blender-compare.png: the
# seed's Fig. 1 keyed in Blender and compared (E1, tension, E2) by the
# add-on against a server started here (scripts/blender-screenshot.py).
# Environment: MOTION_DESIGN_BIN (default: built here), BLENDER.
set -euo pipefail
cd "$(dirname "$0")/.."

. scripts/blender-common.sh
require_blender blender-screenshot
find_binary
out_dir=$target_dir/blender-screenshot
mkdir -p "$out_dir" docs
build_addon "$out_dir"
start_server "$out_dir/server.log"
run_blender blender-screenshot "$out_dir/render.log" scripts/blender-screenshot.py \
    "$url" "$zip" "$PWD/docs/blender-compare.png"
