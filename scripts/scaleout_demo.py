#!/usr/bin/env python3
"""Issue 16's must-show runs: one API process (`serve --compute off`) and worker processes on one
PostgreSQL database, driven over HTTP. Prints every figure and exits non-zero if a check fails.

  1. claim latency: jobs posted one at a time to an idle cluster of 3 workers (NOTIFY wake-up);
  2. 200 small jobs on 3 workers, one of them killed with SIGKILL in the middle of a job: all
     succeed, none lost, each runs to completion exactly once (worker logs), the killed job is
     re-run after its lease expired (attempts 2) and its result is served;
  3. cancel: a job running in a worker process is canceled through the API;
  4. throughput of jobs that wait rather than compute (--debug-stage-delay-ms) on 1, 2, 4 workers.

Blob store: with `--blob-store s3` (the default when s3s-fs is found: FLOWMATCH_TEST_S3S_FS or
`s3s-fs` on PATH) the processes share an S3 bucket served by s3s-fs and each has its own data
directory, so nothing is shared on disk; the run then also checks that the bucket holds the two
meshes, one basis per mesh (computed once over all workers) and one result per succeeded job.
`--blob-store dir`: one data directory shared by all processes.

Usage: scripts/scaleout_demo.py [--bin target/debug/flowmatch] [--admin-url postgres://...]
                                [--blob-store s3|dir]
Needs python3, psql and a PostgreSQL server (default postgres://postgres@127.0.0.1:5432/test, whose
database is used to create and drop a scratch database `fm_demo_<random>`).
"""

import argparse
import json
import math
import os
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
import uuid

FAILED = []


def check(cond, what):
    print(("ok    " if cond else "FAIL  ") + what, flush=True)
    if not cond:
        FAILED.append(what)


# ---------------- meshes ----------------

def sphere_off(n, bump):
    """UV sphere with n rings (same connectivity for every bump), as OFF text."""
    v = [(0.0, 0.0, 1.0)]
    for i in range(1, n):
        t = math.pi * i / n
        for j in range(2 * n):
            p = math.pi * j / n
            r = 1 + bump * math.sin(3 * p) * math.sin(t)
            v.append((r * math.sin(t) * math.cos(p), r * math.sin(t) * math.sin(p), math.cos(t)))
    v.append((0.0, 0.0, -1.0))
    m, f = 2 * n, []
    for j in range(m):
        f.append((0, 1 + j, 1 + (j + 1) % m))
    for i in range(n - 2):
        for j in range(m):
            a, b = 1 + i * m + j, 1 + i * m + (j + 1) % m
            f += [(a, a + m, b), (b, a + m, b + m)]
    last = len(v) - 1
    for j in range(m):
        f.append((last, 1 + (n - 2) * m + (j + 1) % m, 1 + (n - 2) * m + j))
    out = [f"OFF\n{len(v)} {len(f)} 0\n"]
    out += [f"{x} {y} {z}\n" for x, y, z in v]
    out += [f"3 {a} {b} {c}\n" for a, b, c in f]
    return "".join(out).encode(), len(v)


# ---------------- HTTP ----------------

class Api:
    def __init__(self, addr):
        self.base = "http://" + addr

    def call(self, method, path, body=None, headers=None):
        data = body if isinstance(body, (bytes, type(None))) else json.dumps(body).encode()
        h = dict(headers or {})
        if body is not None and not isinstance(body, bytes):
            h["content-type"] = "application/json"
        req = urllib.request.Request(self.base + path, data=data, method=method, headers=h)
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.read()

    def json(self, method, path, body=None, headers=None):
        st, b = self.call(method, path, body, headers)
        return st, (json.loads(b) if b else None)

    def job(self, jid):
        return self.json("GET", f"/v1/jobs/{jid}")[1]

    def count(self, status):
        return self.json("GET", f"/v1/jobs?status={status}&limit=1")[1]["total"]

    def metrics(self):
        return self.call("GET", "/metrics")[1].decode()


def ts(s):
    """RFC 3339 UTC with milliseconds -> seconds since the epoch."""
    t = time.strptime(s[:19], "%Y-%m-%dT%H:%M:%S")
    return time.mktime(t) - time.timezone + float("0" + s[19:-1])


# ---------------- processes ----------------

class Cluster:
    def __init__(self, bin_, url, data_dir, logdir, s3=None):
        self.bin, self.url, self.data_dir, self.logdir = bin_, url, data_dir, logdir
        self.procs = []
        self.env = dict(os.environ, FLOWMATCH_LOG="info,sqlx=warn")
        self.s3 = s3
        if s3:
            self.env.update(s3.env())

    def common(self, name="serve"):
        a = ["--database-url", self.url, "--log-format", "json"]
        if self.s3:
            # Its own data directory per process: the bucket is all they share.
            return a + ["--data-dir", os.path.join(self.data_dir, name),
                        "--blob-store", self.s3.url]
        return a + ["--data-dir", self.data_dir]

    def serve(self):
        log = open(os.path.join(self.logdir, "serve.log"), "w")
        p = subprocess.Popen([self.bin, "serve", "--compute", "off", "--addr", "127.0.0.1:0",
                              "--queue-bound", "10000"] + self.common(),
                             stdout=subprocess.PIPE, stderr=log, env=self.env, text=True)
        line = p.stdout.readline()
        m = re.match(r"flowmatch listening on http://(\S+)", line)
        if not m:
            sys.exit(f"serve did not start: {line!r}")
        self.procs.append(p)
        return Api(m.group(1))

    def worker(self, name, extra=()):
        log = os.path.join(self.logdir, f"worker-{name}.log")
        p = subprocess.Popen([self.bin, "worker"] + self.common(f"worker-{name}") + list(extra),
                             stdout=subprocess.PIPE, stderr=open(log, "w"), env=self.env,
                             text=True)
        line = p.stdout.readline()
        m = re.match(r"flowmatch worker (\S+) started", line)
        if not m:
            sys.exit(f"worker did not start: {line!r}")
        self.procs.append(p)
        p.worker_id, p.log = m.group(1), log
        return p

    def stop(self, p, sig=signal.SIGTERM, timeout=30):
        p.send_signal(sig)
        try:
            return p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            return p.wait()

    def close(self):
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait()


class S3:
    """s3s-fs on a free port, root directory `root`, bucket `flowmatch`, prefix `demo`."""

    def __init__(self, bin_, root, logdir):
        os.makedirs(os.path.join(root, "flowmatch"))
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.root, self.endpoint = root, f"http://127.0.0.1:{port}"
        self.url = "s3://flowmatch/demo"
        self.p = subprocess.Popen([bin_, "--host", "127.0.0.1", "--port", str(port),
                                   "--access-key", "demo", "--secret-key", "demo-secret", root],
                                  stdout=subprocess.DEVNULL,
                                  stderr=open(os.path.join(logdir, "s3s-fs.log"), "w"))
        wait_until(lambda: socket.socket().connect_ex(("127.0.0.1", port)) == 0, 20)

    def env(self):
        return {"AWS_ACCESS_KEY_ID": "demo", "AWS_SECRET_ACCESS_KEY": "demo-secret",
                "AWS_REGION": "us-east-1", "AWS_ENDPOINT_URL": self.endpoint}

    def count(self, d):
        p = os.path.join(self.root, "flowmatch", "demo", d)
        return len(os.listdir(p)) if os.path.isdir(p) else 0

    def close(self):
        self.p.kill()
        self.p.wait()


def psql(admin, sql, db_url=None):
    out = subprocess.run(["psql", db_url or admin, "-Atqc", sql], check=True,
                         capture_output=True, text=True)
    return out.stdout.strip()


def with_db(url, name):
    scheme, rest = url.split("://", 1)
    auth, _, path = rest.partition("/")
    q = path.partition("?")[2]
    return f"{scheme}://{auth}/{name}" + (f"?{q}" if q else "")


def log_counts(paths, message):
    """job id -> number of log lines with this message, over the worker logs."""
    n = {}
    for path in paths:
        with open(path) as f:
            for line in f:
                try:
                    e = json.loads(line)
                except ValueError:
                    continue
                if e.get("fields", {}).get("message") == message:
                    jid = e.get("span", {}).get("job_id") or e.get("fields", {}).get("job_id")
                    n[jid] = n.get(jid, 0) + 1
    return n


def wait_until(pred, timeout, step=0.05):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    target = os.environ.get("CARGO_TARGET_DIR", "target")
    ap.add_argument("--bin", default=os.environ.get("FLOWMATCH_BIN", f"{target}/debug/flowmatch"))
    ap.add_argument("--admin-url", default=os.environ.get(
        "FLOWMATCH_TEST_DATABASE_URL", "postgres://postgres@127.0.0.1:5432/test"))
    ap.add_argument("--jobs", type=int, default=200)
    ap.add_argument("--delay-ms", type=int, default=300,
                    help="--debug-stage-delay-ms of the throughput runs")
    ap.add_argument("--throughput-jobs", type=int, default=16)
    s3s = os.environ.get("FLOWMATCH_TEST_S3S_FS") or shutil.which("s3s-fs")
    ap.add_argument("--blob-store", choices=["s3", "dir"], default="s3" if s3s else "dir")
    a = ap.parse_args()
    if a.blob_store == "s3" and not s3s:
        sys.exit("--blob-store s3 needs s3s-fs (FLOWMATCH_TEST_S3S_FS or s3s-fs on PATH)")

    print(f"binary {a.bin}; load average {os.getloadavg()[0]:.2f} at start "
          f"({time.strftime('%H:%M UTC', time.gmtime())})")
    name = "fm_demo_" + uuid.uuid4().hex[:8]
    psql(a.admin_url, f'CREATE DATABASE "{name}"')
    url = with_db(a.admin_url, name)
    tmp = tempfile.mkdtemp(prefix="fm-demo-")
    s3 = S3(s3s, os.path.join(tmp, "s3"), tmp) if a.blob_store == "s3" else None
    print(f"blob store: {s3.url + ' on s3s-fs ' + s3s if s3 else 'one shared data directory'}")
    c = Cluster(a.bin, url, os.path.join(tmp, "data"), tmp, s3)
    try:
        run(a, c, url)
    finally:
        c.close()
        if s3:
            s3.close()
        psql(a.admin_url, f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
    print(f"load average {os.getloadavg()[0]:.2f} at the end; logs in {tmp}")
    if FAILED:
        print(f"{len(FAILED)} check(s) failed")
        sys.exit(1)


def run(a, c, url):
    api = c.serve()
    src, n = sphere_off(8, 0.0)
    tgt, _ = sphere_off(8, 0.1)
    ids = []
    for m in (src, tgt):
        st, v = api.json("POST", "/v1/meshes", m, {"content-type": "model/x-off"})
        assert st == 201, v
        ids.append(v["id"])
    body = {"source": ids[0], "target": ids[1], "initial_map": {"vertex": list(range(n))},
            "options": {"k": 10, "fields": 5, "max_iters": 10}}
    print(f"meshes: two UV spheres of {n} vertices; job: k 10, 5 fields, 10 iterations, "
          "identity initial map")

    def post(key=None):
        h = {"Idempotency-Key": key} if key else {}
        st, v = api.json("POST", "/v1/jobs", body, h)
        assert st == 202, v
        return v["id"]

    def done(jid):
        j = api.job(jid)
        return j if j["status"] in ("succeeded", "failed", "canceled") else None

    workers = [c.worker(str(i)) for i in range(3)]
    time.sleep(1.5)  # idle: LISTEN set up, first polls done

    # ---- 0. one basis computation for workers that need it at the same time ----
    # Three jobs on a fresh pair, posted at once to 3 idle workers: every worker needs the same
    # two bases; over the three results, the misses (solves) must total 2.
    pair = []
    for m in (sphere_off(8, 0.2)[0], sphere_off(8, 0.3)[0]):
        st, v = api.json("POST", "/v1/meshes", m, {"content-type": "model/x-off"})
        assert st == 201, v
        pair.append(v["id"])
    body2 = dict(body, source=pair[0], target=pair[1])
    trio = []
    for _ in range(3):
        st, v = api.json("POST", "/v1/jobs", body2)
        assert st == 202, v
        trio.append(v["id"])
    views3 = [wait_until(lambda: done(j), 120) for j in trio]
    res3 = [json.loads(api.call("GET", f"/v1/jobs/{j}/result")[1]) for j in trio]
    misses = sum(r["timings_s"]["basis_cache_misses"] for r in res3)
    hits = sum(r["timings_s"]["basis_cache_hits"] for r in res3)
    overlap = max(ts(v["started_at"]) for v in views3) < min(ts(v["finished_at"]) for v in views3)
    print(f"3 jobs on a fresh pair posted at once to 3 idle workers: bases computed {misses} "
          f"times, read {hits} times (from the blob store or memory); the jobs overlapped in "
          f"time: {overlap}")
    check(all(v["status"] == "succeeded" for v in views3), "the 3 jobs succeeded")
    check(misses == 2, "each of the 2 bases computed once over the workers")

    # ---- 1. claim latency on an idle cluster ----
    lat = []
    for _ in range(10):
        jid = post()
        j = wait_until(lambda: done(jid), 120)
        lat.append((ts(j["started_at"]) - ts(j["enqueued_at"])) * 1000)
        time.sleep(1.2)  # idle again: every worker back waiting on LISTEN
    print(f"claim latency (started_at - enqueued_at, 10 jobs each posted to an idle cluster of 3 "
          f"workers): median {statistics.median(lat):.0f} ms, max {max(lat):.0f} ms")
    check(max(lat) < 100, "every job of an idle cluster claimed within 100 ms")

    # ---- 2. 200 jobs on 3 workers, one of them killed mid-job ----
    # The third worker is replaced by "slow", which waits 500 ms per stage, so that it is in the
    # middle of a job when it is killed.
    code = c.stop(workers.pop())
    check(code == 0, "an idle worker exits 0 on SIGTERM")
    slow = c.worker("slow", ["--debug-stage-delay-ms", "500"])
    batch = [post(f"batch-{i}") for i in range(a.jobs)]
    victim = wait_until(lambda: psql(None, f"SELECT id FROM jobs WHERE status = 'processing' "
                                           f"AND worker = '{slow.worker_id}'", url), 120)
    stage = psql(None, f"SELECT stage FROM jobs WHERE id = '{victim}'", url)
    c.stop(slow, signal.SIGKILL)
    killed = time.monotonic()
    print(f"killed worker {slow.worker_id} (SIGKILL) while it ran job {victim} (stage {stage})")
    t0 = time.monotonic()
    wait_until(lambda: all(done(j) for j in batch[-5:]) and api.count("enqueued") == 0
               and api.count("processing") == 0, 600, 0.5)
    views = {j: api.job(j) for j in batch}
    v = views[victim]
    st, res = api.call("GET", f"/v1/jobs/{victim}/result")
    logs = [os.path.join(c.logdir, f) for f in os.listdir(c.logdir) if f.startswith("worker-")]
    started = log_counts(logs, "job started")
    succeeded = log_counts(logs, "job succeeded")
    ok = sum(1 for j in batch if views[j]["status"] == "succeeded")
    print(f"{a.jobs} jobs: {ok} succeeded, "
          f"{sum(1 for j in batch if views[j]['status'] != 'succeeded')} not; "
          f"all finished {time.monotonic() - t0:.1f} s after the kill")
    check(ok == a.jobs, f"all {a.jobs} jobs succeeded")
    posted = a.jobs + 10 + 3  # the batch, the latency jobs, the basis trio
    check(api.count("succeeded") == posted and api.json("GET", "/v1/jobs?limit=1")[1]["total"]
          == posted, "no job lost or duplicated (the store holds exactly the posted jobs)")
    check(all(succeeded.get(j) == 1 for j in batch),
          "each job ran to completion exactly once (one 'job succeeded' line per job over all "
          "worker logs)")
    reruns = sorted(j for j in batch if started.get(j, 0) != 1)
    check(reruns == [victim], f"only the killed job was started twice (started twice: {reruns})")
    check(v["attempts"] == 2, f"the killed job's view shows attempts {v['attempts']}")
    check(st == 200 and json.loads(res)["map"] is not None, "its result is served")
    rerun_at = ts(v["started_at"])
    kill_wall = time.time() - (time.monotonic() - killed)
    print(f"the killed job was claimed again {rerun_at - kill_wall:.1f} s after the kill "
          f"(lease 10 s, default --lease-s) and finished {ts(v['finished_at']) - kill_wall:.1f} s "
          f"after it")
    m = api.metrics()
    check("flowmatch_lease_expiries_total 1" in m, "/metrics: one lease expiry")
    if c.s3:
        print(f"bucket: {c.s3.count('meshes')} meshes, {c.s3.count('bases/v2')} bases, "
              f"{c.s3.count('results')} results")
        check(c.s3.count("meshes") == 4 and c.s3.count("bases/v2") == 4,
              "the bucket holds the 4 meshes and their 4 bases")
        check(c.s3.count("results") >= a.jobs + 13, "a result object per succeeded job")

    # ---- 3. cancel through the store ----
    for w in workers:
        code = c.stop(w)
        check(code == 0, f"worker {w.worker_id} exits 0 on SIGTERM when idle")
    w = c.worker("cancel", ["--debug-stage-delay-ms", "20000"])
    took = []
    for _ in range(5):
        jid = post()
        wait_until(lambda: api.job(jid)["status"] == "processing", 60)
        time.sleep(0.3)
        t1 = time.monotonic()
        st, _ = api.json("POST", f"/v1/jobs/{jid}/cancel")
        assert st == 202
        j = wait_until(lambda: (lambda j: j if j["status"] == "canceled" else None)(api.job(jid)),
                       30, 0.01)
        took.append(time.monotonic() - t1)
        assert j["canceled_by"] == "api"
    print(f"cancel of a job running in a worker process, POST to status canceled (5 jobs): "
          f"median {statistics.median(took) * 1000:.0f} ms, max {max(took) * 1000:.0f} ms")
    check(max(took) < 2.0, "every cancel reached its worker within 2 s")
    c.stop(w)

    # ---- 4. throughput of waiting jobs ----
    rates = {}
    for nw in (1, 2, 4):
        ws = [c.worker(f"tp{nw}-{i}", ["--debug-stage-delay-ms", str(a.delay_ms), "--workers",
                                       "1"]) for i in range(nw)]
        time.sleep(1.0)
        t1 = time.monotonic()
        jobs = [post() for _ in range(a.throughput_jobs)]
        wait_until(lambda: all(done(j) for j in jobs), 900, 0.1)
        dt = time.monotonic() - t1
        check(all(api.job(j)["status"] == "succeeded" for j in jobs), f"{nw} workers: all succeeded")
        rates[nw] = a.throughput_jobs / dt
        print(f"throughput, {nw} worker(s), {a.throughput_jobs} jobs waiting {a.delay_ms} ms at "
              f"each stage: {dt:.1f} s, {rates[nw]:.2f} jobs/s; load {os.getloadavg()[0]:.2f}")
        for x in ws:
            c.stop(x)
    print(f"speed-up 1 -> 2 workers {rates[2] / rates[1]:.2f}x, 1 -> 4 {rates[4] / rates[1]:.2f}x")
    check(rates[4] / rates[1] >= 3.5, "at least 3.5x from 1 to 4 workers")


if __name__ == "__main__":
    main()
