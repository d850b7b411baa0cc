#!/usr/bin/env python3
"""Asynchronous jobs end to end: jobs/s and submit-to-done latency, for the
embedded store (one replica) and the Redis store (one and two replicas on one
redis-server). Small jobs (bench/small-job.json), CONCURRENCY clients, each
submitting a job and polling it every 5 ms until it is done, round-robin over
the replicas (a job is polled on another replica than the one it was
submitted to whenever there are two).

Everything runs on 127.0.0.1; every phase is bounded (JOBS jobs, a deadline).
Usage: bench/async_jobs.py  (after `cargo build --release --locked`)
Environment: JOBS (default 400), CONCURRENCY (16), WORKERS per replica (1).
"""

import http.client
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "motion-design")
JOB = open(os.path.join(ROOT, "bench", "small-job.json"), "rb").read()
JOBS = int(os.environ.get("JOBS", "400"))
CONCURRENCY = int(os.environ.get("CONCURRENCY", "16"))
WORKERS = os.environ.get("WORKERS", "1")
DEADLINE_S = 120


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port):
    for _ in range(500):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.1).close()
            return
        except OSError:
            time.sleep(0.01)
    raise SystemExit(f"nothing listens on {port}")


def start_replica(env):
    port = free_port()
    full = {k: v for k, v in os.environ.items() if not k.startswith("MOTION_DESIGN_")}
    full.update(env)
    full.update({
        "MOTION_DESIGN_LISTEN": f"127.0.0.1:{port}",
        "MOTION_DESIGN_WORKERS": WORKERS,
        "MOTION_DESIGN_QUEUE_CAPACITY": "1024",
        "RUST_LOG": "warn",
    })
    process = subprocess.Popen([BIN, "serve"], env=full, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_port(port)
    return process, port


def client(ports, index, latencies, errors, counter, lock):
    connections = {port: http.client.HTTPConnection("127.0.0.1", port, timeout=10) for port in ports}
    deadline = time.monotonic() + DEADLINE_S
    turn = index
    while time.monotonic() < deadline:
        with lock:
            if counter[0] >= JOBS:
                return
            counter[0] += 1
        submit_port, poll_port = ports[turn % len(ports)], ports[(turn + 1) % len(ports)]
        turn += 1
        started = time.monotonic()
        c = connections[submit_port]
        c.request("POST", "/v1/jobs", JOB, {"content-type": "application/json"})
        answer = c.getresponse()
        body = answer.read()
        if answer.status != 202:
            errors.append(answer.status)
            continue
        job_id = json.loads(body)["id"]
        c = connections[poll_port]
        while time.monotonic() < deadline:
            c.request("GET", f"/v1/jobs/{job_id}")
            answer = c.getresponse()
            body = answer.read()
            if answer.status == 200 and json.loads(body)["status"] in ("succeeded", "failed", "cancelled"):
                latencies.append(time.monotonic() - started)
                break
            time.sleep(0.005)


def run(label, ports):
    latencies, errors, counter, lock = [], [], [0], threading.Lock()
    threads = [threading.Thread(target=client, args=(ports, i, latencies, errors, counter, lock)) for i in range(CONCURRENCY)]
    started = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    took = time.monotonic() - started
    latencies.sort()
    if not latencies:
        print(f"{label:28} no job finished; errors {errors[:5]}")
        return
    pct = lambda q: 1e3 * latencies[min(len(latencies) - 1, int(q * len(latencies)))]
    print(f"{label:28} {len(latencies) / took:8.1f} jobs/s   p50 {pct(0.5):7.1f} ms   p99 {pct(0.99):7.1f} ms   "
          f"({len(latencies)} jobs, {len(errors)} refused)")


def main():
    if not os.access(BIN, os.X_OK):
        raise SystemExit("build first: cargo build --release --locked")
    processes = []
    scratch = tempfile.mkdtemp(prefix="motion-design-bench-")
    try:
        print(f"{JOBS} small jobs, {CONCURRENCY} clients, {WORKERS} worker(s) a replica")
        process, port = start_replica({})
        processes.append(process)
        run("embedded, 1 replica", [port])
        process.send_signal(signal.SIGTERM)
        process.wait()

        redis_port = free_port()
        redis = subprocess.Popen(["redis-server", "--port", str(redis_port), "--bind", "127.0.0.1", "--save", "",
                                  "--appendonly", "no", "--dir", scratch], stdout=subprocess.DEVNULL)
        processes.append(redis)
        wait_port(redis_port)
        env = {"MOTION_DESIGN_REDIS_URL": f"redis://127.0.0.1:{redis_port}/0"}
        for count in (1, 2):
            env["MOTION_DESIGN_REDIS_PREFIX"] = f"bench{count}"
            replicas = [start_replica(env) for _ in range(count)]
            processes.extend(p for p, _ in replicas)
            run(f"redis, {count} replica(s)", [port for _, port in replicas])
            for p, _ in replicas:
                p.send_signal(signal.SIGTERM)
                p.wait()
    finally:
        for p in processes:
            if p.poll() is None:
                p.kill()
        shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
