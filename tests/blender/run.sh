#!/usr/bin/env bash
# The Blender add-on's tests, in real Blender against a real server: builds
# the add-on's zip, starts `motion-design serve` on a free loopback port,
# runs every tests/blender/test_*.py in a factory-settings Blender (each
# installs the add-on from the zip), stops the server, and fails if any
# test failed.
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
zip=$out_dir/motion_design.zip
python3 clients/blender/build.py "$zip"
# Blender installs add-ons into its user scripts folder: one of the run's
# own, so that the tests leave the user's Blender alone.
export BLENDER_USER_SCRIPTS=$out_dir/user-scripts BLENDER_USER_CONFIG=$out_dir/user-config

port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
url=http://127.0.0.1:$port
"$binary" serve --listen "127.0.0.1:$port" --workers 2 > "$out_dir/server.log" 2>&1 &
server=$!
trap 'kill "$server" 2> /dev/null || true; wait "$server" 2> /dev/null || true' EXIT
for _ in $(seq 50); do
    if "$binary" healthcheck --url "$url/readyz" --timeout 1s > /dev/null 2>&1; then
        break
    fi
    if ! kill -0 "$server" 2> /dev/null; then
        echo "blender-tests: the server did not start:" >&2
        cat "$out_dir/server.log" >&2
        exit 1
    fi
    sleep 0.1
done

if [ $# -eq 0 ]; then
    set -- tests/blender/test_*.py
fi
passed=0
failed=0
for test in "$@"; do
    name=$(basename "$test" .py)
    if run_blender blender-test "$out_dir/$name.log" "$test" "$url" "$zip"; then
        passed=$((passed + 1))
    else
        echo "blender-tests: $name FAILED (log: $out_dir/$name.log)" >&2
        failed=$((failed + 1))
    fi
done
echo "blender-tests: $passed passed, $failed failed"
[ "$failed" -eq 0 ]
