#!/usr/bin/env python3
"""The slow must-show checks of issue 17 against a real `flowmatch serve`, with figures.

Each check starts its own `flowmatch serve` on a temporary data directory with the options it
names, drives it over HTTP (curl and raw sockets), prints what it measured and whether the
check passed; the script exits 1 when any check failed.

  a. 20 concurrent ~100 MB uploads: peak RSS of the serve process (VmHWM of /proc/PID/status)
     under 1 GiB. Run twice: with the default caps (such a file is over --max-vertices and
     --max-faces, refused at its header) and with the caps raised so that every upload is
     received, parsed and stored (at the default --max-concurrent-parses 2).
  b. `k` near n on a 200k-vertex mesh and `fields = 1e11`: 422 job_too_large within 100 ms
     (curl's time_total of POST /v1/jobs), the process alive after; with the default caps and
     with --max-k / --max-fields raised so that the memory estimate (--max-job-bytes) refuses.
  c. A client sending one byte every 10 s is cut off at --upload-timeout-s (408
     request_timeout); the demo uses a 60 s deadline (the default is 900 s).
  d. --quota-bytes / --quota-meshes exceeded: 507 with its code.
  e. A second serve on the same data directory exits with a clear message.

Usage: scripts/hardening_demo.py [--bin target/release/flowmatch] [--only a,b,c,d,e] [--md PAGE]
       [--upload-mb 100] [--uploads 20] [--trickle-deadline-s 60] [--trickle-interval-s 10]
The binary defaults to $FLOWMATCH_BIN, else $CARGO_TARGET_DIR (or target)/release/flowmatch.
"""

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

GIB = 1 << 30
# `flowmatch serve --max-vertices` / `--max-faces` defaults.
DEFAULT_MAX_VERTICES, DEFAULT_MAX_FACES = 500_000, 1_500_000
FAILED = []


def check(name, ok, detail, say=print):
    say(f"  [{'PASS' if ok else 'FAIL'}] {name}: {detail}")
    if not ok:
        FAILED.append(name)


def load_average():
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


class Serve:
    """`flowmatch serve --addr 127.0.0.1:0` on `data_dir` (a new temporary one by default)."""

    def __init__(self, binary, args=(), data_dir=None):
        self.tmp = None
        if data_dir is None:
            self.tmp = tempfile.TemporaryDirectory(prefix="fm-harden-")
            data_dir = self.tmp.name
        self.data_dir = data_dir
        self.proc = subprocess.Popen(
            [binary, "serve", "--addr", "127.0.0.1:0", "--data-dir", data_dir, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env={**os.environ, "FLOWMATCH_LOG": "warn"},
            text=True,
        )
        line = self.proc.stdout.readline().strip()
        prefix = "flowmatch listening on http://"
        if not line.startswith(prefix):
            err = self.proc.stderr.read()
            raise SystemExit(f"serve did not start: {line!r} {err}")
        self.addr = line[len(prefix):]
        self.url = f"http://{self.addr}"
        # Drain stderr so that the process never blocks on a full pipe.
        threading.Thread(target=self.proc.stderr.read, daemon=True).start()

    def status(self, field):
        """A field of /proc/PID/status in bytes (VmHWM, VmRSS)."""
        with open(f"/proc/{self.proc.pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
        raise KeyError(field)

    def alive(self):
        if self.proc.poll() is not None:
            return False
        code, _, _ = curl(["-o", "/dev/null", f"{self.url}/healthz"])
        return code == 200

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.tmp is not None:
            self.tmp.cleanup()


def curl(args, body_path=None):
    """curl -s ARGS; returns (status, time_total, body)."""
    with tempfile.NamedTemporaryFile() as out:
        cmd = ["curl", "-s", "-o", out.name, "-w", "%{http_code} %{time_total}", *args]
        if "-o" in args:
            cmd = ["curl", "-s", "-w", "%{http_code} %{time_total}", *args]
        if body_path is not None:
            cmd += ["--data-binary", f"@{body_path}"]
        r = subprocess.run(cmd, capture_output=True, text=True, check=False)
        code, total = r.stdout.split()
        return int(code), float(total), open(out.name, "rb").read()


def upload(url, path, ctype="model/x-off"):
    """POST /v1/meshes streaming the file (curl -T: not loaded into the client's memory)."""
    code, total, body = curl(
        ["-X", "POST", "-T", path, "-H", f"Content-Type: {ctype}", f"{url}/v1/meshes"]
    )
    return code, total, body


def write_grid_off(path, nx, ny):
    """A flat nx x ny vertex grid, two triangles per cell, written as OFF."""
    xs, ys = np.meshgrid(np.linspace(0.0, 1.0, nx), np.linspace(0.0, 1.0, ny))
    verts = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(nx * ny)])
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1))
    a = (j * nx + i).ravel()
    b, c, d = a + 1, a + nx, a + nx + 1
    faces = np.vstack([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    with open(path, "w") as f:
        f.write(f"OFF\n{len(verts)} {len(faces)} 0\n")
        np.savetxt(f, verts, fmt="%.9f")
        np.savetxt(f, np.column_stack([np.full(len(faces), 3), faces]), fmt="%d")
    return len(verts), len(faces), os.path.getsize(path)


def grid_for_bytes(target):
    """A grid side whose OFF file is about `target` bytes (~37 + 2 x 24 bytes per vertex)."""
    n = int((target / 85.0) ** 0.5)
    return n, n


# ---------------------------------------------------------------------------------------------


def demo_uploads(binary, work, mb, count):
    print(f"\na. {count} concurrent ~{mb} MB uploads: peak RSS of serve under 1 GiB", flush=True)
    path = os.path.join(work, "big.off")
    t0 = time.time()
    nv, nf, size = write_grid_off(path, *grid_for_bytes(mb * 1e6))
    print(f"  mesh: {nv} vertices, {nf} faces, {size / 1e6:.1f} MB OFF (written in {time.time() - t0:.1f} s)")
    runs = [
        ("default caps", []),
        ("caps raised", ["--max-vertices", str(nv + 1), "--max-faces", str(nf + 1)]),
    ]
    for label, opts in runs:
        s = Serve(binary, ["--min-free-bytes", "0", *opts])
        before = s.status("VmRSS")
        results = [None] * count
        peak_rss = [0]
        done = threading.Event()

        def sample():
            while not done.is_set():
                try:
                    peak_rss[0] = max(peak_rss[0], s.status("VmRSS"))
                except (OSError, KeyError):
                    return
                time.sleep(0.05)

        def one(i):
            results[i] = upload(s.url, path)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        t0 = time.time()
        threads = [threading.Thread(target=one, args=(i,)) for i in range(count)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.time() - t0
        done.set()
        hwm = s.status("VmHWM")
        codes = {}
        for code, _, body in results:
            key = str(code)
            if code != 201:
                try:
                    key += " " + json.loads(body)["code"]
                except (ValueError, KeyError):
                    pass
            codes[key] = codes.get(key, 0) + 1
        example = next((b for c, _, b in results if c != 201), b"")
        times = sorted(t for _, t, _ in results)
        print(
            f"  [{label}] options: {' '.join(opts) or '(defaults)'} --min-free-bytes 0; "
            f"answers: {codes}; wall {wall:.1f} s (fastest {times[0]:.2f} s, slowest {times[-1]:.2f} s); "
            f"RSS before {before / 2**20:.0f} MiB, sampled peak {peak_rss[0] / 2**20:.0f} MiB, "
            f"VmHWM {hwm / 2**20:.0f} MiB; load {load_average()}"
        )
        if example:
            print(f"  [{label}] a refusal: {example.decode(errors='replace')[:300]}")
        over_defaults = nv > DEFAULT_MAX_VERTICES or nf > DEFAULT_MAX_FACES
        expect = "422 mesh_too_large" if label == "default caps" and over_defaults else "201"
        check(
            f"a/{label}",
            codes == {expect: count} and hwm < GIB and s.alive(),
            f"{count} x {expect}, VmHWM {hwm / 2**20:.0f} MiB < 1024 MiB",
        )
        s.stop()
    os.remove(path)


def demo_job_limits(binary, work):
    print("\nb. k near n on a 200k-vertex mesh, fields = 1e11: 422 within 100 ms", flush=True)
    path = os.path.join(work, "200k.off")
    nv, nf, size = write_grid_off(path, 448, 448)
    print(f"  mesh: {nv} vertices, {nf} faces, {size / 1e6:.1f} MB")
    for label, opts in [
        ("default limits", []),
        ("caps raised, memory estimate", ["--max-k", str(10**6), "--max-fields", str(10**12)]),
    ]:
        s = Serve(binary, ["--min-free-bytes", "0", *opts])
        code, _, body = upload(s.url, path)
        if code != 201:
            check(f"b/{label}/upload", False, f"{code} {body[:300]!r}")
            s.stop()
            continue
        mesh = json.loads(body)
        n = mesh["vertices"]
        for what, options in [("k = n - 1", {"k": n - 1}), ("fields = 1e11", {"fields": 10**11})]:
            job = {
                "source": mesh["id"],
                "target": mesh["id"],
                "initial_map": {"vertex": list(range(n))},
                "options": options,
            }
            jpath = os.path.join(work, "job.json")
            with open(jpath, "w") as f:
                json.dump(job, f)
            code, total, body = curl(
                ["-X", "POST", "-H", "Content-Type: application/json", f"{s.url}/v1/jobs"],
                body_path=jpath,
            )
            try:
                p = json.loads(body)
            except ValueError:
                p = {}
            alive = s.alive()
            print(
                f"  [{label}] {what} (n = {n}): {code} {p.get('code')} in {total * 1000:.1f} ms "
                f"(curl time_total, body {os.path.getsize(jpath) / 1e6:.1f} MB); "
                f"detail: {p.get('detail')}; alive after: {alive}; load {load_average()}"
            )
            check(
                f"b/{label}/{what}",
                code == 422 and p.get("code") == "job_too_large" and total < 0.1 and alive,
                f"422 job_too_large in {total * 1000:.1f} ms < 100 ms, process alive",
            )
        hwm = s.status("VmHWM")
        print(f"  [{label}] serve VmHWM {hwm / 2**20:.0f} MiB")
        s.stop()
    os.remove(path)


def demo_trickle(binary, deadline, interval, say):
    say(f"\nc. one byte every {interval} s: cut off at --upload-timeout-s {deadline}")
    s = Serve(binary, ["--upload-timeout-s", str(deadline), "--read-timeout-s", "30"])
    c = socket.create_connection((s.addr.rsplit(":", 1)[0], int(s.addr.rsplit(":", 1)[1])))
    c.sendall(
        b"POST /v1/meshes HTTP/1.1\r\nHost: x\r\nContent-Type: model/x-off\r\n"
        b"Content-Length: 100000\r\nConnection: close\r\n\r\n"
    )
    t0 = time.time()
    sent = [0]
    answer = bytearray()
    closed = threading.Event()

    def trickle():
        payload = b"OFF\n" + b"0 " * 50000
        while not closed.is_set() and sent[0] < len(payload):
            try:
                c.send(payload[sent[0]:sent[0] + 1])
            except OSError:
                return
            sent[0] += 1
            closed.wait(interval)

    threading.Thread(target=trickle, daemon=True).start()
    c.settimeout(deadline * 3 + 30)
    try:
        while True:
            b = c.recv(65536)
            if not b:
                break
            answer.extend(b)
            if b"\r\n\r\n" in answer:
                head, _, rest = bytes(answer).partition(b"\r\n\r\n")
                length = [int(l.split(b":")[1]) for l in head.split(b"\r\n") if l.lower().startswith(b"content-length:")]
                if length and len(rest) >= length[0]:
                    break
    except socket.timeout:
        pass
    took = time.time() - t0
    closed.set()
    c.close()
    text = bytes(answer).decode(errors="replace")
    status = text.split("\r\n", 1)[0]
    body = text.partition("\r\n\r\n")[2]
    say(
        f"  answer after {took:.1f} s and {sent[0]} bytes of body: {status!r}; {body[:200]}; "
        f"load {load_average()}"
    )
    check(
        "c/trickle",
        status.startswith("HTTP/1.1 408")
        and "request_timeout" in body
        and deadline - 1 <= took <= deadline + interval + 2
        and s.alive(),
        f"408 request_timeout at {took:.1f} s (deadline {deadline} s)",
        say,
    )
    s.stop()


def demo_quota(binary, work):
    print("\nd. quota exceeded: 507 with its code", flush=True)
    paths = []
    for i, n in enumerate([10, 11, 12]):
        p = os.path.join(work, f"q{i}.off")
        paths.append((p, write_grid_off(p, n, n)[2]))
    s = Serve(binary, ["--quota-bytes", str(paths[0][1] + paths[1][1] + 10), "--quota-meshes", "5"])
    answers = []
    for p, _ in paths:
        code, _, body = upload(s.url, p)
        answers.append((code, json.loads(body)))
    for code, body in answers:
        print(f"  --quota-bytes: {code} {body.get('code', body.get('id'))} {body.get('detail', '')}")
    third = answers[2]
    check(
        "d/quota-bytes",
        [a[0] for a in answers] == [201, 201, 507] and third[1].get("code") == "quota_bytes_exceeded",
        f"third upload {third[0]} {third[1].get('code')}",
    )
    s.stop()
    s = Serve(binary, ["--quota-meshes", "1"])
    codes = [upload(s.url, p) for p, _ in paths[:2]]
    second = json.loads(codes[1][2])
    print(f"  --quota-meshes 1: {[c[0] for c in codes]}; {second.get('code')}: {second.get('detail')}")
    check(
        "d/quota-meshes",
        [c[0] for c in codes] == [201, 507] and second.get("code") == "quota_meshes_exceeded",
        f"second upload {codes[1][0]} {second.get('code')}",
    )
    s.stop()


def demo_second_serve(binary):
    print("\ne. a second serve on the same data directory", flush=True)
    first = Serve(binary)
    t0 = time.time()
    r = subprocess.run(
        [binary, "serve", "--addr", "127.0.0.1:0", "--data-dir", first.data_dir],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "FLOWMATCH_LOG": "warn"},
        check=False,
    )
    took = time.time() - t0
    msg = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else ""
    print(f"  exit status {r.returncode} after {took:.2f} s; stderr: {msg}")
    check(
        "e/second-serve",
        r.returncode != 0
        and "in use by another flowmatch serve" in msg
        and str(first.proc.pid) in msg
        and first.alive(),
        "refused, naming the holder's process id; the first one still answers",
    )
    first.stop()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    target = os.environ.get("CARGO_TARGET_DIR", "target")
    ap.add_argument("--bin", default=os.environ.get("FLOWMATCH_BIN", os.path.join(target, "release", "flowmatch")))
    ap.add_argument("--only", default="a,b,c,d,e")
    ap.add_argument("--upload-mb", type=float, default=100)
    ap.add_argument("--uploads", type=int, default=20)
    ap.add_argument("--trickle-deadline-s", type=int, default=60)
    ap.add_argument("--trickle-interval-s", type=float, default=10)
    ap.add_argument("--md", help="also write the output as a markdown page (e.g. docs/results/hardening_demo.md)")
    a = ap.parse_args()
    only = set(a.only.split(","))
    started, load_start = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), load_average()
    if a.md:
        sys.stdout = Tee(sys.stdout)
    print(f"binary {a.bin}; cores {os.cpu_count()}; load {load_average()}", flush=True)
    with tempfile.TemporaryDirectory(prefix="fm-harden-work-") as work:
        # The trickle check mostly waits: it runs beside the others.
        # (printed once it is done, after the others).
        trickle, lines = None, []
        if "c" in only:
            trickle = threading.Thread(
                target=demo_trickle,
                args=(a.bin, a.trickle_deadline_s, a.trickle_interval_s, lines.append),
            )
            trickle.start()
        if "e" in only:
            demo_second_serve(a.bin)
        if "d" in only:
            demo_quota(a.bin, work)
        if "b" in only:
            demo_job_limits(a.bin, work)
        if "a" in only:
            demo_uploads(a.bin, work, a.upload_mb, a.uploads)
        if trickle is not None:
            trickle.join()
            print("\n".join(lines))
    print(f"\n{'all checks passed' if not FAILED else 'FAILED: ' + ', '.join(FAILED)}; load {load_average()}")
    if a.md:
        # the binary's path is this machine's: the page names it as $FLOWMATCH_BIN
        write_page(a.md, sys.stdout.text().replace(a.bin, "$FLOWMATCH_BIN"), started, load_start)
    sys.exit(1 if FAILED else 0)


class Tee:
    """stdout that also keeps what was written (for --md)."""

    def __init__(self, out):
        self.out, self.parts, self.lock = out, [], threading.Lock()

    def write(self, s):
        with self.lock:
            self.parts.append(s)
        return self.out.write(s)

    def flush(self):
        self.out.flush()

    def text(self):
        with self.lock:
            return "".join(self.parts)


def write_page(path, text, started, load_start):
    """The run as a markdown page: command, time, load, the output verbatim."""
    cmd = "python3 scripts/hardening_demo.py " + " ".join(sys.argv[1:])
    page = (
        "# Issue 17 must-show run (scripts/hardening_demo.py)\n\n"
        f"Written by `{cmd.strip()}` (binary: `--bin`, else $FLOWMATCH_BIN, else the release build; "
        "its path is shown as $FLOWMATCH_BIN); "
        "do not edit by hand.\n"
        f"Run started {started} on {os.cpu_count()} cores, load average {load_start} at the start "
        "(each section prints its own). Output verbatim (temporary paths, process ids and request "
        "ids vary from run to run):\n\n```\n" + text.rstrip("\n") + "\n```\n"
    )
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        f.write(page)


if __name__ == "__main__":
    main()
