//! The web viewer (issue 18) in a real browser: headless Chromium driven over WebDriver
//! (chromedriver) by the small client below, against the real `flowmatch serve` binary.
//! Skipped, with a printed message, when `chromium` or `chromedriver` is missing (`.ci/run`
//! installs both). Screenshots are saved in `$CARGO_TARGET_DIR/viewer-test/` (or
//! `target/viewer-test/`). Also runs the JS unit tests (`node --test web/test`), and a page
//! served from another origin that calls the API with `fetch()` and a key (CORS, issue 17).
//!
//! `FLOWMATCH_REQUIRE_BROWSER=1` (set by `.ci/run`) turns the skip into a failure.
//! `FLOWMATCH_VIEWER_TTI=1` adds the time-to-interactive run of a 12.5k / 12.5k result (a
//! slow job in a debug build, so off by default; `.ci/run` sets it).

use flowmatch::mesh::Mesh;
use flowmatch::mesh::generate::{bend_along_x, capsule};
use flowmatch::mesh::io::{MeshFormat, write_mesh_bytes};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

// ---------------- HTTP/1.1 over a TcpStream ----------------

/// One request with `Connection: close`; returns (status, body).
fn http(addr: &str, method: &str, path: &str, body: Option<&[u8]>, ctype: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap_or_else(|e| panic!("connect {addr}: {e}"));
    s.set_read_timeout(Some(Duration::from_secs(300))).unwrap();
    let body = body.unwrap_or(b"");
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).unwrap();
    s.write_all(body).unwrap();
    // Read the head, then Content-Length bytes (chromedriver keeps the connection open), a
    // chunked body, or up to the end.
    let mut r = BufReader::new(s);
    let mut head = String::new();
    loop {
        let mut line = String::new();
        if r.read_line(&mut line).unwrap() == 0 || line == "\r\n" {
            break;
        }
        head.push_str(&line);
    }
    let status: u16 = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .expect("a status");
    let lower = head.to_ascii_lowercase();
    let length = lower
        .lines()
        .find_map(|l| l.strip_prefix("content-length:"))
        .and_then(|v| v.trim().parse::<usize>().ok());
    let mut body = Vec::new();
    if let Some(n) = length {
        body.resize(n, 0);
        r.read_exact(&mut body).unwrap();
    } else if lower.contains("transfer-encoding: chunked") {
        loop {
            let mut line = String::new();
            r.read_line(&mut line).unwrap();
            let n = usize::from_str_radix(line.trim(), 16).unwrap_or(0);
            if n == 0 {
                break;
            }
            let mut chunk = vec![0; n + 2];
            r.read_exact(&mut chunk).unwrap();
            body.extend_from_slice(&chunk[..n]);
        }
    } else {
        r.read_to_end(&mut body).unwrap();
    }
    (status, body)
}

fn json_req(addr: &str, method: &str, path: &str, body: Option<&Value>) -> (u16, Value) {
    let bytes = body.map(|b| b.to_string().into_bytes());
    let (s, r) = http(addr, method, path, bytes.as_deref(), "application/json");
    (s, serde_json::from_slice(&r).unwrap_or(Value::Null))
}

// ---------------- WebDriver ----------------

struct Driver {
    child: Child,
    addr: String,
    session: String,
}

impl Driver {
    /// chromedriver on a free port and a headless Chromium session (software WebGL).
    fn start(chromedriver: &Path, chromium: &Path) -> Driver {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let child = Command::new(chromedriver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn chromedriver");
        let addr = format!("127.0.0.1:{port}");
        let t0 = Instant::now();
        while TcpStream::connect(&addr).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "chromedriver did not start"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": chromium.display().to_string(),
                "args": ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                         "--window-size=1400,1100", "--use-angle=swiftshader",
                         "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
            }
        }}});
        let (s, v) = json_req(&addr, "POST", "/session", Some(&caps));
        assert_eq!(s, 200, "new session: {v}");
        let session = v["value"]["sessionId"]
            .as_str()
            .expect("session id")
            .to_string();
        Driver {
            child,
            addr,
            session,
        }
    }

    fn cmd(&self, method: &str, path: &str, body: Option<&Value>) -> Value {
        let p = format!("/session/{}{path}", self.session);
        let (s, v) = json_req(&self.addr, method, &p, body);
        assert_eq!(s, 200, "{method} {path}: {v}");
        v["value"].clone()
    }

    fn goto(&self, url: &str) {
        self.cmd("POST", "/url", Some(&json!({"url": url})));
    }

    fn js(&self, script: &str) -> Value {
        self.cmd(
            "POST",
            "/execute/sync",
            Some(&json!({"script": script, "args": []})),
        )
    }

    fn element(&self, css: &str) -> String {
        let v = self.cmd(
            "POST",
            "/element",
            Some(&json!({"using": "css selector", "value": css})),
        );
        v.as_object()
            .and_then(|o| o.values().next())
            .and_then(|x| x.as_str())
            .expect("element id")
            .to_string()
    }

    fn send_file(&self, css: &str, path: &Path) {
        let e = self.element(css);
        self.cmd(
            "POST",
            &format!("/element/{e}/value"),
            Some(&json!({"text": path.display().to_string()})),
        );
    }

    /// Poll `expr` (a JS expression) until truthy; panics with `what` and the viewer state.
    fn wait(&self, expr: &str, timeout: Duration, what: &str) -> Value {
        let t0 = Instant::now();
        loop {
            let v = self.js(&format!("return {expr};"));
            if v.as_bool() != Some(false) && !v.is_null() {
                return v;
            }
            if t0.elapsed() > timeout {
                let state = self.js("return JSON.stringify({s: window.__viewer && window.__viewer.state, e: window.__viewer && window.__viewer.error, status: document.getElementById('job-status') && document.getElementById('job-status').textContent, err: document.getElementById('run-error') && document.getElementById('run-error').textContent});");
                panic!("timed out waiting for {what}: {state}");
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn screenshot(&self, path: &Path) {
        let v = self.cmd("GET", "/screenshot", None);
        let png = base64_decode(v.as_str().expect("base64 PNG"));
        assert_eq!(&png[1..4], b"PNG");
        std::fs::write(path, png).unwrap();
        println!("screenshot {}", path.display());
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = json_req(
            &self.addr,
            "DELETE",
            &format!("/session/{}", self.session),
            None,
        );
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => 0,
    };
    let b: Vec<u8> = s
        .bytes()
        .filter(|c| !c.is_ascii_whitespace() && *c != b'=')
        .collect();
    let mut out = Vec::with_capacity(b.len() * 3 / 4);
    for chunk in b.chunks(4) {
        let mut n = 0u32;
        for (i, &c) in chunk.iter().enumerate() {
            n |= (val(c) as u32) << (18 - 6 * i);
        }
        let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
        out.extend_from_slice(&bytes[..chunk.len() - 1]);
    }
    out
}

// ---------------- server ----------------

struct Server {
    child: Child,
    addr: String,
    _dir: tempfile::TempDir,
}

impl Server {
    fn start() -> Server {
        Server::start_in(tempfile::tempdir().unwrap(), &[])
    }

    /// `flowmatch serve` on the data directory `dir` with the options `extra`.
    fn start_in(dir: tempfile::TempDir, extra: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_flowmatch"))
            .args(["serve", "--addr", "127.0.0.1:0", "--data-dir"])
            .arg(dir.path())
            .args(extra)
            .env("FLOWMATCH_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn flowmatch serve");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let addr = line
            .trim()
            .strip_prefix("flowmatch listening on http://")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .to_string();
        Server {
            child,
            addr,
            _dir: dir,
        }
    }

    fn upload(&self, m: &Mesh) -> String {
        let (s, b) = http(
            &self.addr,
            "POST",
            "/v1/meshes",
            Some(&write_mesh_bytes(m, MeshFormat::Off)),
            "model/x-off",
        );
        assert_eq!(s, 201);
        let v: Value = serde_json::from_slice(&b).unwrap();
        v["id"].as_str().unwrap().to_string()
    }

    fn run_job(&self, body: &Value, timeout: Duration) -> String {
        let (s, v) = json_req(&self.addr, "POST", "/v1/jobs", Some(body));
        assert_eq!(s, 202, "{v}");
        let id = v["id"].as_str().unwrap().to_string();
        let t0 = Instant::now();
        loop {
            let (_, j) = json_req(&self.addr, "GET", &format!("/v1/jobs/{id}"), None);
            match j["status"].as_str() {
                Some("succeeded") => return id,
                Some("failed" | "canceled") => panic!("job {id}: {j}"),
                _ => {}
            }
            assert!(t0.elapsed() < timeout, "job {id} still {j}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

// ---------------- set-up ----------------

fn find(names: &[&str]) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    names.iter().find_map(|n| {
        std::env::split_paths(&path)
            .map(|d| d.join(n))
            .find(|p| p.is_file())
    })
}

/// chromedriver and Chromium, or None after printing why the test is skipped.
fn browser() -> Option<(PathBuf, PathBuf)> {
    let driver = find(&["chromedriver"]);
    let chromium = find(&["chromium", "chromium-browser", "google-chrome"]);
    match (driver, chromium) {
        (Some(d), Some(c)) => Some((d, c)),
        (d, c) => {
            let msg = format!(
                "the viewer's browser test needs chromedriver ({}) and chromium ({}) on PATH \
                 (Debian: apt-get install chromium chromium-driver; .ci/run installs them)",
                if d.is_some() { "found" } else { "missing" },
                if c.is_some() { "found" } else { "missing" },
            );
            // CI sets FLOWMATCH_REQUIRE_BROWSER so that a missing browser fails, not skips.
            assert!(
                std::env::var_os("FLOWMATCH_REQUIRE_BROWSER").is_none(),
                "{msg}"
            );
            println!("SKIPPED: {msg}");
            None
        }
    }
}

fn artefacts() -> PathBuf {
    let base = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target"));
    let d = base.join("viewer-test");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A capsule and the same capsule bent (same connectivity: the identity is the ground truth).
fn pair(n_around: usize, n_cyl: usize, n_cap: usize) -> (Mesh, Mesh) {
    let s = capsule(0.25, 0.75, n_around, n_cyl, n_cap);
    let t = bend_along_x(&s, 3.0);
    (s, t)
}

/// The capsule's mirror y -> -y as a vertex map (ring k -> ring -k): orientation-reversing,
/// so every face of its image is flipped.
fn mirror_map(n_vertices: usize, n_around: usize) -> Vec<u32> {
    (0..n_vertices)
        .map(|v| {
            if v == 0 || v == n_vertices - 1 {
                v as u32
            } else {
                let (r, k) = ((v - 1) / n_around, (v - 1) % n_around);
                (1 + r * n_around + (n_around - k) % n_around) as u32
            }
        })
        .collect()
}

fn stats(d: &Driver, canvas: &str) -> Value {
    d.js(&format!("return window.__viewer.canvasStats('{canvas}');"))
}

// ---------------- tests ----------------

#[test]
fn js_unit_tests() {
    let Some(node) = find(&["node", "nodejs"]) else {
        println!("SKIPPED: the viewer's JS unit tests need node on PATH (Debian: nodejs)");
        return;
    };
    let out = Command::new(node)
        .args(["--test", "web/test/"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run node --test");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "node --test failed:\n{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("# fail 0"), "{text}");
}

#[test]
fn viewer_runs_a_job_and_shows_it_in_a_browser() {
    let Some((chromedriver, chromium)) = browser() else {
        return;
    };
    let server = Server::start();
    let base = format!("http://{}", server.addr);
    let dir = tempfile::tempdir().unwrap();
    let (n_around, n_cyl, n_cap) = (12, 6, 3);
    let (s, t) = pair(n_around, n_cyl, n_cap);
    let (sp, tp) = (dir.path().join("source.off"), dir.path().join("target.obj"));
    std::fs::write(&sp, write_mesh_bytes(&s, MeshFormat::Off)).unwrap();
    std::fs::write(&tp, write_mesh_bytes(&t, MeshFormat::Obj)).unwrap();
    // T0 = identity (Blended Intrinsic Maps needs 3 AGD extrema; a capsule has 2), as a
    // whitespace-separated list of 0-based target vertex ids.
    let init = dir.path().join("t0.txt");
    let ids: Vec<String> = (0..s.n_vertices()).map(|v| v.to_string()).collect();
    std::fs::write(&init, ids.join("\n")).unwrap();
    let out = artefacts();
    let d = Driver::start(&chromedriver, &chromium);

    // 1. The run page: upload both meshes through the page, set options, post, wait.
    d.goto(&format!("{base}/"));
    d.wait(
        "window.__viewer && window.__viewer.state === 'listed'",
        Duration::from_secs(30),
        "the job list",
    );
    d.send_file("#file-source", &sp);
    d.send_file("#file-target", &tp);
    d.send_file("#file-init", &init);
    d.wait(
        "!document.getElementById('post').disabled",
        Duration::from_secs(30),
        "both uploads",
    );
    let report = d.js("return document.getElementById('report-source').textContent;");
    let report = report.as_str().unwrap_or("");
    assert!(
        report.contains(&format!("{} vertices", s.n_vertices())),
        "{report}"
    );
    d.js("document.getElementById('opt-k').value = '20'; document.getElementById('opt-fields').value = '10'; document.getElementById('opt-max-iters').value = '30'; document.getElementById('gt-kind').value = 'identity'; return true;");
    d.js("document.getElementById('post').click(); return true;");
    d.wait(
        "window.__viewer.state === 'ready'",
        Duration::from_secs(300),
        "the job and its views",
    );
    let url = d.js("return location.href;");
    assert!(url.as_str().unwrap_or("").contains("/viewer?job="), "{url}");

    // 2. The views are drawn, and the transferred colours vary over the source.
    let src = stats(&d, "view-source");
    let tgt = stats(&d, "view-target");
    println!("checkerboard: source {src}, target {tgt}");
    for st in [&src, &tgt] {
        let (w, h) = (
            st["width"].as_u64().unwrap(),
            st["height"].as_u64().unwrap(),
        );
        assert!(
            st["drawn"].as_u64().unwrap() * 20 > w * h,
            "mostly blank canvas: {st}"
        );
    }
    assert!(src["distinct"].as_u64().unwrap() >= 8, "{src}");
    d.js("window.__viewer.set('colour-kind', 'field'); return true;");
    d.wait(
        "window.__viewer.stats.colour === 'field'",
        Duration::from_secs(5),
        "the colour field",
    );
    std::thread::sleep(Duration::from_millis(300));
    let field = stats(&d, "view-source");
    println!("colour field: source {field}");
    assert!(field["distinct"].as_u64().unwrap() >= 50, "{field}");
    d.screenshot(&out.join("run-colour-field.png"));
    d.js("window.__viewer.set('colour-kind', 'error'); return true;");
    std::thread::sleep(Duration::from_millis(300));
    let heat = stats(&d, "view-source");
    assert!(heat["distinct"].as_u64().unwrap() >= 8, "{heat}");
    d.screenshot(&out.join("run-error-heat-map.png"));
    // The good map of this near-isometric pair has no flipped faces.
    let good = d.js("return window.__viewer.stats;");
    assert_eq!(good["flipped"], 0, "{good}");

    // 3. A deliberately flipped initial map: every face of T0 flipped and highlighted; opened
    //    by its deep link.
    let (sid, tid) = (server.upload(&s), server.upload(&t));
    let body = json!({"source": sid, "target": tid,
        "initial_map": {"vertex": mirror_map(s.n_vertices(), n_around)},
        "options": {"k": 20, "fields": 10, "max_iters": 5}});
    let job = server.run_job(&body, Duration::from_secs(300));
    d.goto(&format!("{base}/viewer?job={job}"));
    d.wait(
        "window.__viewer && window.__viewer.state === 'ready'",
        Duration::from_secs(60),
        "the deep link",
    );
    d.js("window.__viewer.set('map-kind', 'initial'); return true;");
    d.wait(
        "window.__viewer.stats.map === 'initial'",
        Duration::from_secs(5),
        "the initial map",
    );
    std::thread::sleep(Duration::from_millis(300));
    let st = d.js("return window.__viewer.stats;");
    println!("flipped initial map: {st}");
    assert_eq!(st["flipped"], st["faces"], "{st}");
    assert_eq!(st["faces"].as_u64().unwrap() as usize, s.n_faces());
    let px = stats(&d, "view-source");
    assert!(
        px["magenta"].as_u64().unwrap() * 4 > px["drawn"].as_u64().unwrap(),
        "flips not highlighted: {px}"
    );
    d.screenshot(&out.join("flipped-initial-map.png"));
    // Highlighting off: no magenta left.
    d.js("window.__viewer.set('highlight', false); return true;");
    std::thread::sleep(Duration::from_millis(300));
    let off = stats(&d, "view-source");
    assert!(
        off["magenta"].as_u64().unwrap() * 100 < off["drawn"].as_u64().unwrap(),
        "{off}"
    );

    // 4. The job list links to the jobs.
    d.goto(&format!("{base}/?page=jobs"));
    d.wait(
        "window.__viewer && window.__viewer.state === 'listed'",
        Duration::from_secs(30),
        "the job list",
    );
    let html = d.js("return document.getElementById('jobs-list').innerHTML;");
    let html = html.as_str().unwrap_or("");
    assert!(
        html.contains(&format!("viewer?job={job}")) && html.contains("succeeded"),
        "{html}"
    );

    // 5. Time to interactive of a 12.5k / 12.5k result (opt-in: a slow job in a debug build).
    if std::env::var_os("FLOWMATCH_VIEWER_TTI").is_some() {
        let (n_around, n_cyl, n_cap) = (100, 86, 20);
        let (s, t) = pair(n_around, n_cyl, n_cap);
        assert_eq!(s.n_vertices(), 12502);
        let (sid, tid) = (server.upload(&s), server.upload(&t));
        let identity: Vec<u32> = (0..s.n_vertices() as u32).collect();
        let body = json!({"source": sid, "target": tid, "initial_map": {"vertex": identity},
            "ground_truth": "identity",
            "options": {"k": 20, "fields": 10, "max_iters": 10, "refine": {"enabled": false}}});
        let job = server.run_job(&body, Duration::from_secs(900));
        let mut times = Vec::new();
        for _ in 0..3 {
            d.goto(&format!("{base}/viewer?job={job}"));
            let tti = d.wait(
                "window.__viewer && window.__viewer.state === 'ready' && window.__viewer.tti_ms",
                Duration::from_secs(60),
                "the 12.5k result",
            );
            times.push(tti.as_f64().unwrap());
        }
        let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
        println!(
            "time to interactive, 12502 / 12502 vertices: {:?} ms (load {})",
            times,
            load.split_whitespace()
                .take(3)
                .collect::<Vec<_>>()
                .join(" ")
        );
        d.screenshot(&out.join("tti-12k.png"));
        let best = times.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(best < 2000.0, "time to interactive {best} ms >= 2 s");
    }
}

/// A static page on another origin (a second port of 127.0.0.1): every request is answered
/// with `html`. Returns the page's origin; the listener thread ends with the test process.
fn serve_page(html: &'static str) -> String {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let origin = format!("http://{}", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        for mut c in listener.incoming().flatten() {
            // Read the request head (a GET has no body), then answer and close.
            let mut head = Vec::new();
            let mut buf = [0u8; 1024];
            while !head.windows(4).any(|w| w == b"\r\n\r\n") {
                match c.read(&mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => head.extend_from_slice(&buf[..n]),
                }
            }
            let _ = write!(
                c,
                "HTTP/1.1 200 OK\r\nContent-Type: text/html; charset=utf-8\r\n\
                 Content-Length: {}\r\nConnection: close\r\n\r\n{html}",
                html.len()
            );
        }
    });
    origin
}

/// Issue 17: a page served from another origin than the API (`--cors-origin` names it; auth
/// required) uploads two meshes, posts a job, polls it and reads its result with `fetch()`
/// and an `Authorization` header. The header (and `model/x-off`, `Idempotency-Key`) makes
/// every such request preflighted, so the browser itself checks the CORS answers: the job's
/// success shows they passed, a request with a header the API does not allow is blocked by
/// the browser, and the page reads the exposed `Location`, `ETag` and `X-Request-Id`.
#[test]
fn a_page_on_another_origin_uploads_posts_a_job_and_reads_its_result() {
    let Some((chromedriver, chromium)) = browser() else {
        return;
    };
    let page = serve_page(
        "<!doctype html><html><head><title>another origin</title></head>\
         <body><p>cross-origin client</p></body></html>",
    );
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_flowmatch"))
        .args(["keys", "create", "--name", "browser", "--data-dir"])
        .arg(dir.path())
        .env("FLOWMATCH_LOG", "warn")
        .output()
        .expect("run flowmatch keys create");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let key = String::from_utf8_lossy(&out.stdout).trim().to_string();
    assert!(key.starts_with("fmk_"), "{key}");
    let server = Server::start_in(dir, &["--auth", "required", "--cors-origin", &page]);
    let api = format!("http://{}", server.addr);
    assert_ne!(api, page);
    let (s, t) = pair(12, 6, 3);
    let off = |m: &Mesh| String::from_utf8(write_mesh_bytes(m, MeshFormat::Off)).unwrap();
    let map: Vec<usize> = (0..s.n_vertices()).collect();
    let d = Driver::start(&chromedriver, &chromium);
    d.goto(&format!("{page}/client.html"));
    let script = format!(
        r#"
const api = {api}, key = {key}, src = {src}, tgt = {tgt}, map = {map};
const auth = {{Authorization: 'Bearer ' + key}};
window.__cross = {{state: 'running'}};
(async () => {{
  const upload = async (text) => {{
    const r = await fetch(api + '/v1/meshes', {{method: 'POST', body: text,
      headers: {{...auth, 'Content-Type': 'model/x-off'}}}});
    if (r.status !== 201) throw new Error('upload: ' + r.status + ' ' + await r.text());
    return {{id: (await r.json()).id, location: r.headers.get('Location'),
             request_id: r.headers.get('X-Request-Id')}};
  }};
  const a = await upload(src), b = await upload(tgt);
  const posted = await fetch(api + '/v1/jobs', {{method: 'POST',
    headers: {{...auth, 'Content-Type': 'application/json', 'Idempotency-Key': 'cross-origin-1'}},
    body: JSON.stringify({{source: a.id, target: b.id, initial_map: {{vertex: map}},
                           options: {{k: 20, fields: 10, max_iters: 30}}}})}});
  if (posted.status !== 202) throw new Error('job: ' + posted.status + ' ' + await posted.text());
  const id = (await posted.json()).id;
  let job;
  for (;;) {{
    job = await (await fetch(api + '/v1/jobs/' + id, {{headers: auth}})).json();
    if (['succeeded', 'failed', 'canceled'].includes(job.status)) break;
    await new Promise((r) => setTimeout(r, 200));
  }}
  const res = await fetch(api + '/v1/jobs/' + id + '/result', {{headers: auth}});
  const result = await res.json();
  const anonymous = (await fetch(api + '/v1/jobs/' + id)).status;
  let blocked;
  try {{
    await fetch(api + '/v1/meshes', {{headers: {{...auth, 'X-Not-Allowed': '1'}}}});
    blocked = 'answered';
  }} catch (e) {{
    blocked = e.name;
  }}
  window.__cross = {{state: 'done', origin: location.origin, a, b, job,
    result_status: res.status, etag: res.headers.get('ETag'),
    map_vertices: result.map ? result.map.vertex.length : null, anonymous, blocked}};
}})().catch((e) => {{ window.__cross = {{state: 'error', error: String(e)}}; }});
return true;
"#,
        api = json!(api),
        key = json!(key),
        src = json!(off(&s)),
        tgt = json!(off(&t)),
        map = json!(map),
    );
    d.js(&script);
    let t0 = Instant::now();
    let v = loop {
        let v = d.js("return window.__cross;");
        if v["state"] != "running" {
            break v;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "the page's job did not finish: {v}"
        );
        std::thread::sleep(Duration::from_millis(300));
    };
    println!("cross-origin page: {v}");
    assert_eq!(v["state"], "done", "{v}");
    assert_eq!(v["origin"], page.as_str());
    for m in [&v["a"], &v["b"]] {
        let id = m["id"].as_str().unwrap();
        assert_eq!(m["location"], format!("/v1/meshes/{id}"), "{v}");
        assert!(
            m["request_id"].as_str().is_some_and(|r| !r.is_empty()),
            "{v}"
        );
    }
    assert_eq!(v["job"]["status"], "succeeded", "{v}");
    assert_eq!(v["result_status"], 200);
    assert!(v["etag"].as_str().is_some_and(|e| !e.is_empty()), "{v}");
    assert_eq!(v["map_vertices"], s.n_vertices());
    // Without the key: 401, readable by the page (the CORS headers are on errors too).
    assert_eq!(v["anonymous"], 401);
    // A header outside Access-Control-Allow-Headers: the preflight fails, fetch rejects.
    assert_eq!(v["blocked"], "TypeError");
}
