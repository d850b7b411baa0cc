-- wrk script: POST the job in JOB_FILE to /v1/motions, count answers by status.
local file = io.open(os.getenv("JOB_FILE"), "r")
wrk.method = "POST"
wrk.body = file:read("*a")
file:close()
wrk.headers["Content-Type"] = "application/json"

local threads = {}
function setup(thread)
  thread:set("ok", 0)
  thread:set("refused", 0)
  thread:set("other", 0)
  table.insert(threads, thread)
end

function response(status, headers, body)
  if status == 200 then ok = ok + 1
  elseif status == 503 then refused = refused + 1
  else other = other + 1 end
end

function done(summary, latency, requests)
  local ok, refused, other = 0, 0, 0
  for _, t in ipairs(threads) do
    ok = ok + t:get("ok"); refused = refused + t:get("refused"); other = other + t:get("other")
  end
  io.write(string.format("answers: 200=%d 503=%d other=%d\n", ok, refused, other))
  io.write(string.format("latency_ms: p50=%.2f p90=%.2f p99=%.2f max=%.2f\n",
    latency:percentile(50) / 1000, latency:percentile(90) / 1000,
    latency:percentile(99) / 1000, latency.max / 1000))
end
