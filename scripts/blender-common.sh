# shellcheck shell=bash
# Sourced by the scripts that drive Blender headless (scripts/blender-check.sh,
# tests/blender/run.sh), from the repository's root. Reads BLENDER (default:
# blender), MOTION_DESIGN_BIN (default: built here) and CARGO_TARGET_DIR.

blender=${BLENDER:-blender}
target_dir=${CARGO_TARGET_DIR:-target}

# Exits 0 with a note when Blender is not installed (Debian's package is
# `blender`): these checks skip where there is no Blender.
require_blender() {
    if ! command -v "$blender" > /dev/null; then
        echo "$1: $blender is not installed; skipped" >&2
        exit 0
    fi
}

# Sets `binary` to the motion-design release binary.
find_binary() {
    binary=${MOTION_DESIGN_BIN:-}
    if [ -z "$binary" ]; then
        cargo build --release --locked --quiet --bin motion-design
        binary=$target_dir/release/motion-design
    fi
}

# run_blender PREFIX LOG SCRIPT ARG...: runs the Python SCRIPT in a factory
# Blender with ARGs after `--`, its output in LOG; prints the lines starting
# with PREFIX, and on failure the reasons too. Its status is the script's.
run_blender() {
    local prefix=$1 log=$2 script=$3
    shift 3
    if "$blender" -b --factory-startup --python-exit-code 1 --python "$script" -- "$@" > "$log" 2>&1; then
        grep "^$prefix" "$log"
    else
        # Blender's own chatter is long; the check's lines and any traceback say why.
        grep -E "^($prefix|Traceback|  File|[A-Za-z]*Error)" "$log" >&2 || cat "$log" >&2
        return 1
    fi
}

# start_server LOG [FLAG...]: starts `$binary serve FLAG...` on a free
# loopback port, its output in LOG, stopped when the calling script exits;
# waits until it is ready and sets `url` to its base URL.
start_server() {
    local log=$1 port
    shift
    port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    url=http://127.0.0.1:$port
    "$binary" serve --listen "127.0.0.1:$port" --workers 2 "$@" > "$log" 2>&1 &
    server=$!
    trap 'kill "$server" 2> /dev/null || true; wait "$server" 2> /dev/null || true' EXIT
    for _ in $(seq 50); do
        if "$binary" healthcheck --url "$url/readyz" --timeout 1s > /dev/null 2>&1; then
            return 0
        fi
        if ! kill -0 "$server" 2> /dev/null; then
            break
        fi
        sleep 0.1
    done
    echo "the server did not get ready:" >&2
    cat "$log" >&2
    exit 1
}

# build_addon DIR: builds the add-on's zip into DIR and sets `zip` to it;
# Blender will install add-ons into DIR's own user folders (for this
# script's Blender runs), so that the user's Blender is left alone.
build_addon() {
    zip=$1/motion_design.zip
    python3 clients/blender/build.py "$zip"
    export BLENDER_USER_SCRIPTS=$1/user-scripts BLENDER_USER_CONFIG=$1/user-config
}
