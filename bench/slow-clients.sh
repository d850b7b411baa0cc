#!/usr/bin/env bash
# Overload plus slow clients, at once, against the release server on
# loopback, for DURATION (default 30 s):
#   - 1 500 connections (over the default cap of 1 024) that each send a
#     header line every 2 s and never finish their head (bench/slow_clients.py),
#   - wrk flooding POST /v1/motions with small jobs at concurrency 64 (the
#     pool takes what it can, refuses the rest with 503),
#   - a probe: GET /healthz on a new connection every 0.5 s, timing each
#     answer (2-s limit),
#   - the server's resident memory every second.
# Prints the probe's latencies and failures and the memory's range.
# Every request goes to 127.0.0.1 only; each part is bounded in time.
set -euo pipefail
cd "$(dirname "$0")/.."
for tool in wrk curl python3; do
  command -v "$tool" >/dev/null || { echo "$tool is needed (wrk: apt-get install wrk)" >&2; exit 1; }
done
cargo build --release --locked --quiet --bin motion-design
bin=${MOTION_DESIGN_BIN:-target/release/motion-design}
port=${PORT:-18182}
seconds=${DURATION:-30}
url="http://127.0.0.1:$port"
out=$(mktemp -d)
ulimit -n 8192

# One worker and a short queue: the flood is an overload (most jobs refused).
"$bin" serve --listen "127.0.0.1:$port" --workers 1 --queue-capacity 4 >/dev/null 2>&1 &
server=$!
trap 'kill "$server" 2>/dev/null; rm -rf "$out"' EXIT
for _ in $(seq 50); do "$bin" healthcheck --url "$url/healthz" >/dev/null 2>&1 && break; sleep 0.1; done

rss_mib() { awk '/VmRSS/ {printf "%.1f", $2 / 1024}' "/proc/$server/status"; }
echo "memory before: $(rss_mib) MiB"

python3 bench/slow_clients.py "$port" 1500 2 "$seconds" > "$out/slow.txt" &
slow=$!
sleep 3
JOB_FILE=bench/small-job.json wrk -t 2 -c 64 -d "$((seconds - 5))s" -s bench/post.lua "$url/v1/motions" > "$out/wrk.txt" 2>&1 &
flood=$!
(
  end=$((SECONDS + seconds - 5))
  while [ "$SECONDS" -lt "$end" ]; do
    curl -s -o /dev/null -m 2 -w '%{http_code} %{time_total}\n' "$url/healthz" || echo "failed 2"
    sleep 0.5
  done
) > "$out/probe.txt" &
probe=$!
( while kill -0 "$slow" 2>/dev/null; do rss_mib; echo; sleep 1; done ) > "$out/rss.txt" &
sampler=$!
wait "$flood" "$probe" "$slow"
kill "$sampler" 2>/dev/null || true

cat "$out/slow.txt"
grep -E "Requests/sec|answers:|latency_ms" "$out/wrk.txt" | sed 's/^/flood: /'
failed=$(awk '$1 != 200' "$out/probe.txt" | wc -l)
awk '$1 == 200 { print $2 }' "$out/probe.txt" | sort -n | awk -v failed="$failed" '
  { t[++n] = $1 }
  END { printf "health probes: %d answered 200, %d failed; latency p50 %.1f ms, p90 %.1f ms, max %.1f ms\n",
          n, failed, 1000 * t[int((n + 1) / 2)], 1000 * t[int(n * 0.9 + 0.5)], 1000 * t[n] }'
sort -n "$out/rss.txt" | awk 'NF { v[++n] = $1 } END { printf "memory during the run: %.1f to %.1f MiB (%d samples)\n", v[1], v[n], n }'
echo "memory after: $(rss_mib) MiB"
