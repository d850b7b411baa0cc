#!/usr/bin/env bash
# The Blender add-on's tests, in real Blender against a real server: builds
# the add-on's zip, starts `motion-design serve` on a free loopback port,
# runs every tests/blender/test_*.py in a factory-settings Blender (each
# installs the add-on from the zip; arguments URL ZIP TOKEN), stops the
# server, and fails if any test failed.
#
# Usage: tests/blender/run.sh [tests/blender/test_NAME.py...]   (default: all)
# Skips (exit 0, with a note) when Blender is not installed. Environment:
# MOTION_DESIGN_BIN (default: built here), BLENDER (default: blender),
# CARGO_TARGET_DIR as cargo reads it.
set -euo pipefail
cd "$(dirname "$0")/../.."

. scripts/blender-common.sh
require_blender blender-tests
find_binary

out_dir=$target_dir/blender-tests
rm -rf "$out_dir"
mkdir -p "$out_dir"
build_addon "$out_dir"
# The server asks for a bearer token, which the tests give the add-on (and
# test_refusals.py leaves out once).
token=blender-tests-$RANDOM$RANDOM
start_server "$out_dir/server.log" --api-token "$token"

if [ $# -eq 0 ]; then
    set -- tests/blender/test_*.py
fi
passed=0
failed=0
for test in "$@"; do
    name=$(basename "$test" .py)
    if run_blender blender-test "$out_dir/$name.log" "$test" "$url" "$zip" "$token"; then
        passed=$((passed + 1))
    else
        echo "blender-tests: $name FAILED (log: $out_dir/$name.log)" >&2
        failed=$((failed + 1))
    fi
done
echo "blender-tests: $passed passed, $failed failed"
[ "$failed" -eq 0 ]
