#!/usr/bin/env bash
# Sends every example job to a running server with curl and prints its
# energies and convergence, one line per job.
#
# Usage: examples/send.sh [BASE_URL]
#   BASE_URL defaults to $MOTION_DESIGN_URL; when only $MOTION_DESIGN_LISTEN
#   (the server's listen address, host:port) is set, to that address, a
#   wildcard host (0.0.0.0, [::]) reached on loopback; else to
#   http://127.0.0.1:8080, the server's default. Start the server first:
#   cargo run --release -- serve
set -euo pipefail
if [[ $# -gt 0 ]]; then
    base=$1
elif [[ -n ${MOTION_DESIGN_URL:-} ]]; then
    base=$MOTION_DESIGN_URL
elif [[ -n ${MOTION_DESIGN_LISTEN:-} ]]; then
    listen=$MOTION_DESIGN_LISTEN
    case $listen in
        0.0.0.0:*) listen=127.0.0.1:${listen#0.0.0.0:} ;;
        '[::]:'*) listen=[::1]:${listen#'[::]:'} ;;
    esac
    base=http://$listen
else
    base=http://127.0.0.1:8080
fi
base=${base%/}
cd "$(dirname "$0")"

printf '%-20s %14s %14s %14s %12s %6s %s\n' job objective e2 e1 fit iters reason
for job in *.json; do
    # Ask for the result document whatever the job's output.format says.
    answer=$(curl --silent --show-error --fail-with-body \
        --header 'content-type: application/json' --header 'accept: application/json' \
        --data-binary "@$job" "$base/v1/motions") || {
        echo "$job: $answer" >&2
        exit 1
    }
    python3 -c '
import json, sys
name, result = sys.argv[1], json.load(sys.stdin)
e, c = result["energy"], result["convergence"]
print("%-20s %14.8g %14.8g %14.8g %12.4g %6d %s" % (
    name, e["objective"], e["e2"], e["e1"], e["fit"], c["iterations"], c["reason"]))
' "$job" <<<"$answer"
done
