#!/usr/bin/env bash
# Load benchmark: the release server on loopback driven by wrk (Debian package).
#   1. small jobs (5 keys, 32 steps per interval, E2) at concurrency 32;
#   2. overload: one worker, a queue of 2, slow jobs at concurrency 256:
#      how fast the 503 refusals come back, and the server's memory before/after.
# Every request goes to 127.0.0.1 only; each phase is bounded in time.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v wrk >/dev/null || { echo "wrk is needed: apt-get install wrk" >&2; exit 1; }
cargo build --release --locked --quiet
bin=target/release/motion-design
port=${PORT:-18181}
duration=${DURATION:-10s}

rss_mib() { awk '/VmRSS/ {printf "%.1f", $2 / 1024}' "/proc/$1/status"; }

start() {
  "$bin" serve --listen "127.0.0.1:$port" "$@" >/dev/null 2>&1 &
  server=$!
  for _ in $(seq 50); do "$bin" healthcheck --url "http://127.0.0.1:$port/healthz" >/dev/null 2>&1 && return; sleep 0.1; done
  echo "server did not start" >&2; exit 1
}
stop() { kill -TERM "$server"; wait "$server" || true; }

echo "== solver alone: motion-design solve on the small job"
start_ns=$(date +%s%N); for _ in $(seq 200); do "$bin" solve bench/small-job.json >/dev/null; done
echo "per job incl. process start: $(( ($(date +%s%N) - start_ns) / 200000 )) us"
"$bin" solve bench/small-job.json | python3 -c 'import json,sys; c=json.load(sys.stdin)["convergence"]; print("solve_ms (solver only):", c["solve_ms"], "iterations:", c["iterations"])'

echo "== small jobs, concurrency 32, $duration"
start
JOB_FILE=bench/small-job.json wrk -t2 -c32 -d"$duration" -s bench/post.lua "http://127.0.0.1:$port/v1/motions" | grep -E "Requests/sec|answers|latency_ms"
stop

echo "== overload: 1 worker, queue 2, slow jobs, concurrency 256, $duration"
python3 - > target/slow-job.json <<'PY'
import json
job = json.load(open("bench/small-job.json"))
job["discretization"] = {"steps_per_interval": 5000}
job["solver"] = {"tolerance": 1e-300, "max_iterations": 10000, "time_limit_ms": 2000}
print(json.dumps(job))
PY
start --workers 1 --queue-capacity 2
echo "server RSS before: $(rss_mib "$server") MiB"
# Memory is sampled every second while the flood runs: flat means the
# samples stop growing once every connection is open.
JOB_FILE=target/slow-job.json wrk -t2 -c256 -d"$duration" --timeout 10s -s bench/post.lua \
  "http://127.0.0.1:$port/v1/motions" > target/overload.txt &
flood=$!
samples=()
while kill -0 "$flood" 2>/dev/null; do samples+=("$(rss_mib "$server")"); sleep 1; done
wait "$flood" || true
grep -E "Requests/sec|answers|latency_ms" target/overload.txt
echo "server RSS each second under overload (MiB): ${samples[*]}"
# The refusals' own time in the server (request in to response head), from
# its histogram; wrk's latency above also holds the wait of 256 connections
# for their turn on a CPU the load generator shares.
curl --silent "http://127.0.0.1:$port/metrics" | python3 -c '
import re, sys
buckets = []
for line in sys.stdin:
    m = re.match(r"motion_design_http_request_duration_seconds_bucket\{(.*)\} (\S+)", line)
    if m and "route=\"/v1/motions\"" in m[1] and "status=\"503\"" in m[1]:
        le = re.search(r"le=\"([^\"]+)\"", m[1])[1]
        buckets.append((float("inf") if le == "+Inf" else float(le), float(m[2])))
buckets.sort()
total = buckets[-1][1] if buckets else 0
def quantile(q):
    return next(le for le, n in buckets if n >= q * total)
if total:
    print(f"503 in the server: {int(total)} refusals, p50 <= {quantile(0.5) * 1e3:g} ms, "
          f"p99 <= {quantile(0.99) * 1e3:g} ms (histogram bucket bounds)")
'

echo "server RSS after:  $(rss_mib "$server") MiB"
stop
