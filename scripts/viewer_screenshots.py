#!/usr/bin/env python3
"""Screenshots of the web viewer on a SCAPE pair, for docs/viewer.md (issue 18).

    scripts/viewer_screenshots.py --bin target/release/flowmatch \
        --data ../shared/data/scape --pair mesh000 mesh037 --out docs/viewer

Starts `flowmatch serve` on a temporary data directory, uploads the pair (SCAPE meshes share
their connectivity, so the ground truth is the identity), runs one job with the default
options, opens `/viewer?job=ID` in headless Chromium over WebDriver (chromedriver; Python
standard library only) and saves: the checkerboard pulled back through the final map, the
geodesic error heat map, and the flipped / stretched faces of the NN baseline and of the final
map. Also loads the page `--loads` times and records the time to interactive. Writes
OUT/*.png and OUT/screenshots.json (the figures, the command, the load average).
The meshes are read from --data and never copied into the repository.
"""

import argparse
import base64
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request


def repo_relative(arg):
    """An absolute path argument rewritten relative to the repository (records name no machine folders)."""
    if os.path.isabs(arg):
        return os.path.relpath(arg, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return arg


def http(method, url, body=None, ctype="application/json"):
    data = None
    if body is not None:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method, headers={"Content-Type": ctype})
    try:
        with urllib.request.urlopen(req, timeout=600) as r:
            return r.status, json.loads(r.read() or b"null")
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"null")


class Driver:
    def __init__(self, chromedriver, chromium):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        s.close()
        self.proc = subprocess.Popen([chromedriver, f"--port={port}"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.base = f"http://127.0.0.1:{port}"
        for _ in range(300):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.1)
        caps = {"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": chromium,
            "args": ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                     "--window-size=1400,1150", "--use-angle=swiftshader",
                     "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]}}}}
        st, v = http("POST", f"{self.base}/session", caps)
        if st != 200:
            raise SystemExit(f"chromedriver: new session failed: {v}")
        self.session = v["value"]["sessionId"]

    def cmd(self, method, path, body=None):
        st, v = http(method, f"{self.base}/session/{self.session}{path}", body)
        if st != 200:
            raise SystemExit(f"webdriver {method} {path}: {v}")
        return v["value"]

    def js(self, script):
        return self.cmd("POST", "/execute/sync", {"script": script, "args": []})

    def wait(self, expr, timeout, what):
        t0 = time.time()
        while True:
            v = self.js(f"return {expr};")
            if v:
                return v
            if time.time() - t0 > timeout:
                raise SystemExit(f"timed out waiting for {what}: "
                                 f"{self.js('return JSON.stringify(window.__viewer);')}")
            time.sleep(0.2)

    def screenshot(self, path):
        png = base64.b64decode(self.cmd("GET", "/screenshot"))
        with open(path, "wb") as f:
            f.write(png)
        print("wrote", path)

    def close(self):
        try:
            self.cmd("DELETE", "")
        finally:
            self.proc.kill()
            self.proc.wait()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default="target/release/flowmatch")
    ap.add_argument("--data", default="../shared/data/scape")
    ap.add_argument("--pair", nargs=2, default=["mesh000", "mesh037"])
    ap.add_argument("--out", default="docs/viewer")
    ap.add_argument("--options", default="{}", help="job options (JSON)")
    ap.add_argument("--loads", type=int, default=5, help="page loads timed")
    a = ap.parse_args()
    chromedriver = shutil.which("chromedriver")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if not chromedriver or not chromium:
        raise SystemExit("needs chromium and chromedriver on PATH (apt-get install chromium chromium-driver)")
    os.makedirs(a.out, exist_ok=True)
    data_dir = tempfile.mkdtemp(prefix="viewer-shots-")
    server = subprocess.Popen([a.bin, "serve", "--addr", "127.0.0.1:0", "--data-dir", data_dir],
                              stdout=subprocess.PIPE, env={**os.environ, "FLOWMATCH_LOG": "warn"})
    driver = None
    try:
        line = server.stdout.readline().decode().strip()
        base = "http://" + line.removeprefix("flowmatch listening on http://")
        ids = []
        for name in a.pair:
            with open(os.path.join(a.data, "Meshes", f"{name}.off"), "rb") as f:
                st, m = http("POST", f"{base}/v1/meshes?format=off", f.read(), "application/octet-stream")
            if st != 201:
                raise SystemExit(f"upload {name}: {m}")
            ids.append(m["id"])
        body = {"source": ids[0], "target": ids[1], "ground_truth": "identity",
                "options": json.loads(a.options)}
        st, job = http("POST", f"{base}/v1/jobs", body)
        if st != 202:
            raise SystemExit(f"post job: {job}")
        t0 = time.time()
        while True:
            _, j = http("GET", f"{base}/v1/jobs/{job['id']}")
            if j["status"] in ("succeeded", "failed", "canceled"):
                break
            time.sleep(1)
        if j["status"] != "succeeded":
            raise SystemExit(f"job: {j}")
        job_s = round(time.time() - t0, 1)
        print(f"job {job['id']} succeeded in {job_s} s")
        driver = Driver(chromedriver, chromium)
        url = f"{base}/viewer?job={job['id']}"
        ready = "window.__viewer && window.__viewer.state === 'ready' && window.__viewer.tti_ms"
        times = []
        for _ in range(a.loads):
            driver.cmd("POST", "/url", {"url": url})
            times.append(driver.wait(ready, 120, "the viewer"))
        shots = {}
        for name, settings in [
            ("scape-checkerboard", {"map-kind": "final", "colour-kind": "checker"}),
            ("scape-error-heat-map", {"map-kind": "final", "colour-kind": "error"}),
            ("scape-flipped-nn", {"map-kind": "nn", "colour-kind": "checker"}),
            ("scape-flipped-final", {"map-kind": "final", "colour-kind": "field"}),
        ]:
            for k, v in settings.items():
                driver.js(f"window.__viewer.set({json.dumps(k)}, {json.dumps(v)}); return true;")
            driver.wait(f"window.__viewer.stats.map === {json.dumps(settings['map-kind'])}", 10, name)
            time.sleep(0.5)
            driver.screenshot(os.path.join(a.out, f"{name}.png"))
            shots[name] = driver.js("return window.__viewer.stats;")
        load = open("/proc/loadavg").read().split()[:3]
        out = {
            "command": "scripts/viewer_screenshots.py " + " ".join(repo_relative(a) for a in sys.argv[1:]),
            "pair": a.pair,
            "job_seconds": job_s,
            "time_to_interactive_ms": [round(t) for t in times],
            "load_average": load,
            "screenshots": shots,
        }
        with open(os.path.join(a.out, "screenshots.json"), "w") as f:
            json.dump(out, f, indent=1)
        print(json.dumps(out, indent=1))
    finally:
        if driver:
            driver.close()
        server.terminate()
        server.wait()
        shutil.rmtree(data_dir, ignore_errors=True)


if __name__ == "__main__":
    main()
