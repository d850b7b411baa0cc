#!/usr/bin/env bash
# Load benchmark: the release server on loopback, driven by wrk (Debian's
# package; closed loop: each connection sends its next request when the last
# is answered) and oha (`cargo install oha`; open loop: requests leave at a
# fixed rate whether or not earlier ones were answered, and each latency is
# counted from when its request was due, so no waiting is hidden).
#   1. small jobs (5 keys, 32 steps per interval, E2) at concurrency 32;
#   2. overload: one worker and a queue of 2 held by three long asynchronous
#      jobs, then floods of jobs that can only be refused: how fast the 503
#      refusals come back, and the server's memory every second;
#   3. the ceiling: a bare axum server answering the same 503, driven alike.
# Every request goes to 127.0.0.1 only; each phase is bounded in time.
set -euo pipefail
cd "$(dirname "$0")/.."
for tool in wrk oha curl python3; do
  command -v "$tool" >/dev/null || { echo "$tool is needed (wrk: apt-get install wrk; oha: cargo install oha)" >&2; exit 1; }
done
cargo build --release --locked --quiet --bin motion-design --example bare-refusal
bin=target/release/motion-design
port=${PORT:-18181}
duration=${DURATION:-10s}
# The open-loop rate: below what the server can answer (so that what is
# measured is the refusal, not a backlog), far above what one worker can take.
rate=${RATE:-10000}
url="http://127.0.0.1:$port"

rss_mib() { awk '/VmRSS/ {printf "%.1f", $2 / 1024}' "/proc/$1/status"; }

wait_healthy() {
  for _ in $(seq 50); do "$bin" healthcheck --url "$url/healthz" >/dev/null 2>&1 && return; sleep 0.1; done
  echo "server did not start" >&2; exit 1
}
start() {
  "$bin" serve --listen "127.0.0.1:$port" "$@" >/dev/null 2>&1 &
  server=$!
  wait_healthy
}
stop() { kill -TERM "$server"; wait "$server" || true; server=; }
server=
trap '[ -n "$server" ] && kill "$server" 2>/dev/null' EXIT

# wrk, closed loop: CONNECTIONS JOB_FILE
closed_loop() {
  JOB_FILE=$2 wrk -t2 -c"$1" -d"$duration" --timeout 10s -s bench/post.lua "$url/v1/motions" |
    grep -E "Requests/sec|answers|latency_ms"
}

# oha, open loop at $rate requests/s over 256 connections: JOB_FILE
open_loop() {
  oha --no-tui --output-format json -z "$duration" -c 256 -q "$rate" --latency-correction \
    -m POST -H "content-type: application/json" -D "$1" "$url/v1/motions" | python3 -c '
import json, sys
r = json.load(sys.stdin)
s, p = r["summary"], r["latencyPercentiles"]
print("offered %s/s, answered %.0f/s, statuses %s" % (sys.argv[1], s["requestsPerSec"], r["statusCodeDistribution"]))
print("latency_ms: p50=%.2f p90=%.2f p99=%.2f max=%.2f" % tuple(1e3 * x for x in (p["p50"], p["p90"], p["p99"], s["slowest"])))
' "$rate"
}

echo "== solver alone: motion-design solve on the small job"
start_ns=$(date +%s%N); for _ in $(seq 200); do "$bin" solve bench/small-job.json >/dev/null; done
echo "per job incl. process start: $(( ($(date +%s%N) - start_ns) / 200000 )) us"
"$bin" solve bench/small-job.json | python3 -c 'import json,sys; c=json.load(sys.stdin)["convergence"]; print("solve_ms (solver only):", c["solve_ms"], "iterations:", c["iterations"])'

echo "== small jobs, concurrency 32, $duration"
start
closed_loop 32 bench/small-job.json
stop

echo "== overload: 1 worker and a queue of 2, held by three long jobs"
python3 - <<'PY'
import json
job = json.load(open("bench/small-job.json"))
job["discretization"] = {"steps_per_interval": 5000}
job["solver"] = {"tolerance": 1e-300, "max_iterations": 10**6, "time_limit_ms": 2000}
json.dump(job, open("target/slow-job.json", "w"))
# Held jobs must outlast every flood: 20000 steps per interval run for
# minutes before their iteration cap (which counts on each grid).
job["discretization"] = {"steps_per_interval": 20000}
job["solver"] = {"tolerance": 1e-300, "max_iterations": 10000, "time_limit_ms": 3_600_000}
json.dump(job, open("target/hold-job.json", "w"))
PY
start --workers 1 --queue-capacity 2 --max-time-limit 1h
held=()
for _ in 1 2 3; do
  location=$(curl --silent --fail --dump-header - --output /dev/null -H "content-type: application/json" \
    --data-binary @target/hold-job.json "$url/v1/jobs" | awk 'tolower($1) == "location:" {print $2}' | tr -d '\r')
  [ -n "$location" ] || { echo "a long job was not accepted" >&2; exit 1; }
  held+=("$location")
done
echo "held: ${held[*]}"
echo "server RSS before: $(rss_mib "$server") MiB"
: > target/overload-rss.txt
( while kill -0 "$server" 2>/dev/null; do rss_mib "$server" >> target/overload-rss.txt; echo >> target/overload-rss.txt; sleep 1; done ) &
sampler=$!
echo "-- wrk, closed loop, concurrency 32"
closed_loop 32 target/slow-job.json
echo "-- wrk, closed loop, concurrency 256"
closed_loop 256 target/slow-job.json
echo "-- oha, open loop, 256 connections"
open_loop target/slow-job.json
kill "$sampler"
echo "server RSS each second under overload (MiB): $(tr '\n' ' ' < target/overload-rss.txt)"
# The refusals' own time in the server (request in to response head), from
# its histogram: what the clients above see beyond it is their wait for a
# CPU that the load generator, the HTTP runtime and the solver share.
curl --silent "$url/metrics" | python3 -c '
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
for location in "${held[@]}"; do curl --silent --output /dev/null -X DELETE "$url$location"; done
echo "server RSS after:  $(rss_mib "$server") MiB"
stop

echo "== the ceiling: bare axum answering 503 (bench/bare_refusal.rs)"
target/release/examples/bare-refusal "127.0.0.1:$port" &
server=$!
for _ in $(seq 50); do curl --silent --output /dev/null -X POST "$url/v1/motions" && break; sleep 0.1; done
echo "-- wrk, closed loop, concurrency 256"
closed_loop 256 target/slow-job.json
echo "-- oha, open loop, 256 connections"
open_loop target/slow-job.json
stop
