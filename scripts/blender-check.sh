#!/usr/bin/env bash
# Imports jobs' glTF exports into Blender (headless, with its own glTF
# importer) and checks that the object `body` moves exactly as the JSON
# result says: at every sample, its matrix_world is the sample's pose in the
# job's frame (Blender's z-up world), with no parent in between.
#
# Usage: scripts/blender-check.sh [JOB.json...]   (default: examples/*.json)
# Skips (exit 0, with a note) when Blender is not installed; Debian's package
# is `blender`. Environment: MOTION_DESIGN_BIN (default: built here), BLENDER
# (default: blender), CARGO_TARGET_DIR as cargo reads it.
set -euo pipefail
cd "$(dirname "$0")/.."

. scripts/blender-common.sh
require_blender blender-check
find_binary

if [ $# -eq 0 ]; then
    set -- examples/*.json
fi
out_dir=$target_dir/blender-check
mkdir -p "$out_dir"
failed=0
for job in "$@"; do
    name=$(basename "$job" .json)
    # The same job answered twice: as the result document and as glTF.
    for format in json gltf; do
        python3 -c '
import json, sys
job = json.load(open(sys.argv[1]))
job["output"] = {**(job.get("output") or {}), "format": sys.argv[2]}
print(json.dumps(job))
' "$job" "$format" | "$binary" solve - > "$out_dir/$name.$format"
    done
    run_blender blender-check "$out_dir/$name.log" scripts/blender-check.py \
        "$out_dir/$name.json" "$out_dir/$name.gltf" || failed=1
done
exit $failed
