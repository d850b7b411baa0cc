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
