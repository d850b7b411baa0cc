//! The Lua scripts of the Redis store. Each step of a job's life that reads
//! and then writes runs as one script, so that replicas never interleave
//! inside it (Redis runs a script alone). Keys are built in the scripts from
//! the prefix: the store is for one Redis server (or a primary with
//! replicas), not for Redis Cluster.
//!
//! Keys, under `{prefix}`:
//! - `:stream`, group `solvers`: one entry per job waiting or running; an
//!   entry is acknowledged and deleted when its job's final state is written,
//!   so `XLEN` minus the group's pending count is the number waiting.
//! - `:job:{id}`: the job's hash (status, timestamps, progress, attempts,
//!   owner, cancel flag, body, and the result when small), with a TTL.
//! - `:result:{id}`, `:text:{id}`: a result (or glTF text) too big for the hash.
//! - `:finished` (sorted by finish time), `:sizes`, `:retained`: the
//!   retention's count and byte budget, shared by every replica.

use std::sync::LazyLock;

use redis::Script;

/// Shared by the scripts that end a job: the retention rule.
const RETENTION: &str = r#"
local function forget(prefix, id)
  redis.call('ZREM', prefix .. ':finished', id)
  local size = tonumber(redis.call('HGET', prefix .. ':sizes', id) or '0')
  redis.call('HDEL', prefix .. ':sizes', id)
  if size > 0 then redis.call('DECRBY', prefix .. ':retained', size) end
  redis.call('DEL', prefix .. ':job:' .. id, prefix .. ':result:' .. id, prefix .. ':text:' .. id)
end

-- Counts a finished job in the retention and forgets, oldest first, what
-- is past its age, beyond the count, or beyond the bytes (the newest stays).
local function retire(prefix, id, bytes, now, max_age, max_count, max_bytes)
  redis.call('ZADD', prefix .. ':finished', now, id)
  redis.call('HSET', prefix .. ':sizes', id, bytes)
  redis.call('INCRBY', prefix .. ':retained', bytes)
  for _, old in ipairs(redis.call('ZRANGEBYSCORE', prefix .. ':finished', '-inf', now - max_age)) do
    forget(prefix, old)
  end
  while true do
    local count = redis.call('ZCARD', prefix .. ':finished')
    local total = tonumber(redis.call('GET', prefix .. ':retained') or '0')
    if not (count > max_count or (total > max_bytes and count > 1)) then break end
    forget(prefix, redis.call('ZRANGE', prefix .. ':finished', 0, 0)[1])
  end
end

local function done_with_entry(prefix, entry)
  redis.call('XACK', prefix .. ':stream', 'solvers', entry)
  redis.call('XDEL', prefix .. ':stream', entry)
end
"#;

/// Admission and queueing in one step, so that the bound holds across
/// replicas: refused (0) when `capacity` jobs already wait.
/// ARGV: prefix, id, capacity, ttl_ms, then the hash's field/value pairs.
pub static SUBMIT: LazyLock<Script> = LazyLock::new(|| {
    Script::new(
        r#"
local prefix, id = ARGV[1], ARGV[2]
local stream = prefix .. ':stream'
local waiting = redis.call('XLEN', stream)
if waiting > 0 then
  local ok, pending = pcall(redis.call, 'XPENDING', stream, 'solvers')
  if ok then waiting = waiting - pending[1] end
end
if waiting >= tonumber(ARGV[3]) then return 0 end
local job = prefix .. ':job:' .. id
redis.call('HSET', job, unpack(ARGV, 5))
redis.call('PEXPIRE', job, ARGV[4])
redis.call('HSET', job, 'entry', redis.call('XADD', stream, '*', 'id', id))
return 1
"#,
    )
});

/// A worker takes a delivered (or reclaimed) entry: counts the attempt and
/// marks the job running under its name. Returns `{'gone'}` for a job
/// deleted or expired, `{'finished'}` for one that already ended (both
/// acknowledged), `{'poison', attempts}` past the attempts allowed, or
/// `{'claimed', attempts, body}`.
/// ARGV: prefix, id, entry, consumer, max_attempts, ttl_ms, now_ms.
pub static CLAIM: LazyLock<Script> = LazyLock::new(|| {
    Script::new(&format!(
        "{RETENTION}{}",
        r#"
local prefix, id, entry = ARGV[1], ARGV[2], ARGV[3]
local job = prefix .. ':job:' .. id
local status = redis.call('HGET', job, 'status')
if not status then
  done_with_entry(prefix, entry)
  return {'gone'}
end
if status ~= 'queued' and status ~= 'running' then
  done_with_entry(prefix, entry)
  return {'finished'}
end
local attempts = redis.call('HINCRBY', job, 'attempts', 1)
if attempts > tonumber(ARGV[5]) then return {'poison', attempts} end
redis.call('HSET', job, 'status', 'running', 'owner', ARGV[4], 'entry', entry, 'started_at', ARGV[7])
redis.call('HDEL', job, 'progress')
redis.call('PEXPIRE', job, ARGV[6])
return {'claimed', attempts, redis.call('HGET', job, 'body')}
"#
    ))
});

/// The lease, renewed while solving: resets the entry's idle time (which
/// `XAUTOCLAIM` reads as the lease), refreshes the TTL and writes the
/// progress. Returns -1 when the job is no longer this worker's (deleted,
/// or reclaimed after a lapse), 1 when it was asked to cancel, else 0.
/// ARGV: prefix, id, entry, consumer, ttl_ms, progress (JSON, or empty).
pub static RENEW: LazyLock<Script> = LazyLock::new(|| {
    Script::new(
        r#"
local prefix, id, entry = ARGV[1], ARGV[2], ARGV[3]
local job = prefix .. ':job:' .. id
if redis.call('HGET', job, 'owner') ~= ARGV[4] then return -1 end
redis.call('XCLAIM', prefix .. ':stream', 'solvers', ARGV[4], 0, entry, 'JUSTID')
redis.call('PEXPIRE', job, ARGV[5])
if ARGV[6] ~= '' then redis.call('HSET', job, 'progress', ARGV[6]) end
if redis.call('HGET', job, 'cancel') == '1' then return 1 end
return 0
"#,
    )
});

/// The final state, written once: only by the job's owner (a worker whose
/// lease lapsed and was reclaimed writes nothing), or by a claimer failing a
/// poison job (`owner` empty). Acknowledges the entry and retires the job.
/// Returns 1 when written.
/// ARGV: prefix, id, entry, consumer, status, now_ms, ttl_ms, bytes,
/// max_age_ms, max_count, max_bytes, then field/value pairs for the hash,
/// then `|`, then the big result and text (empty when inline or none).
pub static FINISH: LazyLock<Script> = LazyLock::new(|| {
    Script::new(&format!(
        "{RETENTION}{}",
        r#"
local prefix, id, entry = ARGV[1], ARGV[2], ARGV[3]
local job = prefix .. ':job:' .. id
local owner = redis.call('HGET', job, 'owner')
if not redis.call('HGET', job, 'status') then
  done_with_entry(prefix, entry)
  return 0
end
if ARGV[4] ~= '' and owner ~= ARGV[4] then return 0 end
local fields, big, i = {}, {}, 12
while ARGV[i] ~= '|' do
  table.insert(fields, ARGV[i])
  i = i + 1
end
local ttl = ARGV[7]
redis.call('HSET', job, 'status', ARGV[5], 'finished_at', ARGV[6], unpack(fields))
redis.call('HDEL', job, 'owner', 'progress', 'entry')
redis.call('PEXPIRE', job, ttl)
if ARGV[i + 1] ~= '' then redis.call('SET', prefix .. ':result:' .. id, ARGV[i + 1], 'PX', ttl) end
if ARGV[i + 2] ~= '' then redis.call('SET', prefix .. ':text:' .. id, ARGV[i + 2], 'PX', ttl) end
done_with_entry(prefix, entry)
retire(prefix, id, tonumber(ARGV[8]), tonumber(ARGV[6]), tonumber(ARGV[9]), tonumber(ARGV[10]), tonumber(ARGV[11]))
return 1
"#
    ))
});

/// Cancels a job: a queued one ends at once (its entry leaves the queue),
/// a running one is flagged for its
/// worker's next renewal. Returns the status the job had, or false.
/// ARGV: prefix, id, now_ms, ttl_ms, max_age_ms, max_count, max_bytes.
pub static CANCEL: LazyLock<Script> = LazyLock::new(|| {
    Script::new(&format!(
        "{RETENTION}{}",
        r#"
local prefix, id = ARGV[1], ARGV[2]
local job = prefix .. ':job:' .. id
local status = redis.call('HGET', job, 'status')
if not status then return false end
if status == 'queued' then
  -- Its entry leaves the queue at once, and with it its place in the bound.
  local entry = redis.call('HGET', job, 'entry')
  if entry then done_with_entry(prefix, entry) end
  redis.call('HDEL', job, 'entry')
  redis.call('HSET', job, 'status', 'cancelled', 'finished_at', ARGV[3], 'cancel', '1')
  redis.call('PEXPIRE', job, ARGV[4])
  retire(prefix, id, 0, tonumber(ARGV[3]), tonumber(ARGV[5]), tonumber(ARGV[6]), tonumber(ARGV[7]))
elseif status == 'running' then
  redis.call('HSET', job, 'cancel', '1')
end
return status
"#
    ))
});

/// Forgets a job (a queued one leaves the queue; its worker, if running,
/// finds it gone at its next renewal and stops). Returns 1 if there was
/// one. ARGV: prefix, id.
pub static DELETE: LazyLock<Script> = LazyLock::new(|| {
    Script::new(&format!(
        "{RETENTION}{}",
        r#"
local prefix, id = ARGV[1], ARGV[2]
local job = prefix .. ':job:' .. id
local existed = redis.call('EXISTS', job)
if redis.call('HGET', job, 'status') == 'queued' then
  local entry = redis.call('HGET', job, 'entry')
  if entry then done_with_entry(prefix, entry) end
end
forget(prefix, id)
return existed
"#
    ))
});

/// Puts a job this worker holds back in the queue, as a new entry at the
/// end, for another worker (at shutdown, or when this one has no room);
/// `uncount` 1 takes back the attempt of a job that never started.
/// Returns 1 when released. ARGV: prefix, id, entry, consumer, uncount.
pub static RELEASE: LazyLock<Script> = LazyLock::new(|| {
    Script::new(&format!(
        "{RETENTION}{}",
        r#"
local prefix, id, entry = ARGV[1], ARGV[2], ARGV[3]
local job = prefix .. ':job:' .. id
if redis.call('HGET', job, 'owner') ~= ARGV[4] then return 0 end
redis.call('HSET', job, 'status', 'queued')
redis.call('HDEL', job, 'owner', 'started_at', 'progress')
if ARGV[5] == '1' then redis.call('HINCRBY', job, 'attempts', -1) end
done_with_entry(prefix, entry)
redis.call('HSET', job, 'entry', redis.call('XADD', prefix .. ':stream', '*', 'id', id))
return 1
"#
    ))
});
