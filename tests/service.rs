//! End-to-end tests of `flowmatch serve`: the real binary as a child process on an ephemeral port
//! with a temporary data directory, driven over raw HTTP/1.1. Every response is checked against
//! the schemas of `openapi.yaml` by a small validator of the JSON-Schema subset the spec uses.

use flowmatch::cancel::CancelToken;
use flowmatch::mesh::Mesh;
use flowmatch::mesh::generate::{bend_along_x, capsule, icosphere};
use flowmatch::mesh::io::{MeshFormat, write_mesh_bytes};
use flowmatch::service::blobs::s3test::S3Server;
use flowmatch::service::store::testdb::TestDb;
use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

// ---------------- server as a child process ----------------

/// Where a test's server keeps its state: a temporary data directory, and either the default
/// SQLite file in it or a scratch PostgreSQL database (`FLOWMATCH_TEST_DATABASE_URL`).
struct Env {
    dir: tempfile::TempDir,
    db: Option<TestDb>,
    /// `--blob-store URL` and the `AWS_*` variables of its server (S3), when not the data dir.
    blobs: Option<(String, Vec<(String, String)>)>,
}

impl Env {
    fn sqlite() -> Env {
        Env {
            dir: tempfile::tempdir().unwrap(),
            db: None,
            blobs: None,
        }
    }

    /// `None` (the test prints that it was skipped) without `FLOWMATCH_TEST_DATABASE_URL`.
    fn postgres(test: &str) -> Option<Env> {
        Some(Env {
            dir: tempfile::tempdir().unwrap(),
            db: Some(TestDb::create(test)?),
            blobs: None,
        })
    }

    /// PostgreSQL and the bucket of `s3` under `prefix` as the blob store.
    fn postgres_s3(test: &str, s3: &S3Server, prefix: &str) -> Option<Env> {
        let mut env = Env::postgres(test)?;
        env.blobs = Some((s3.url(prefix), s3.env()));
        Some(env)
    }

    /// The environment of a child process: the blob store's `AWS_*` variables.
    fn vars(&self) -> Vec<(String, String)> {
        self.blobs
            .as_ref()
            .map(|(_, v)| v.clone())
            .unwrap_or_default()
    }

    /// `--data-dir` and, on PostgreSQL, `--database-url`.
    fn args(&self) -> Vec<String> {
        let mut a = vec![
            "--data-dir".to_string(),
            self.dir.path().display().to_string(),
        ];
        if let Some(db) = &self.db {
            a.extend(["--database-url".to_string(), db.url.clone()]);
        }
        if let Some((url, _)) = &self.blobs {
            a.extend(["--blob-store".to_string(), url.clone()]);
        }
        a
    }
}

/// `both_stores!(f)`: tests `f::sqlite` and `f::postgres` running `f(&Env)` on each store.
macro_rules! both_stores {
    ($name:ident) => {
        mod $name {
            #[test]
            fn sqlite() {
                super::$name(&super::Env::sqlite());
            }
            #[test]
            fn postgres() {
                if let Some(env) = super::Env::postgres(stringify!($name)) {
                    super::$name(&env);
                }
            }
        }
    };
}

struct Server {
    child: Child,
    addr: String,
}

impl Server {
    fn start(env: &Env, extra: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_flowmatch"))
            .args(["serve", "--addr", "127.0.0.1:0"])
            .args(env.args())
            .args(extra)
            .envs(env.vars())
            .env("FLOWMATCH_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn flowmatch serve");
        let stdout = child.stdout.take().unwrap();
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).unwrap();
        let addr = line
            .trim()
            .strip_prefix("flowmatch listening on http://")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .to_string();
        Server { child, addr }
    }

    fn req(&self, method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Resp {
        request(&self.addr, method, path, headers, body)
    }

    fn get(&self, path: &str) -> Resp {
        self.req("GET", path, &[], b"")
    }

    fn post_json(&self, path: &str, body: &Value) -> Resp {
        self.req(
            "POST",
            path,
            &[("content-type", "application/json")],
            body.to_string().as_bytes(),
        )
    }

    fn upload(&self, mesh: &Mesh) -> Value {
        let r = self.req(
            "POST",
            "/v1/meshes",
            &[("content-type", "model/x-off")],
            &write_mesh_bytes(mesh, MeshFormat::Off),
        );
        assert_eq!(r.status, 201, "{}", r.text());
        r.json()
    }

    /// Poll a job until it reaches a terminal status.
    fn wait_job(&self, id: &str, timeout: Duration) -> Value {
        let t0 = Instant::now();
        loop {
            let j = self.get(&format!("/v1/jobs/{id}")).json();
            let st = j["status"].as_str().unwrap().to_string();
            if ["succeeded", "failed", "canceled"].contains(&st.as_str()) {
                return j;
            }
            assert!(
                t0.elapsed() < timeout,
                "job {id} still {st} after {timeout:?}: {j}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn wait_status(&self, id: &str, status: &str, timeout: Duration) -> Value {
        let t0 = Instant::now();
        loop {
            let j = self.get(&format!("/v1/jobs/{id}")).json();
            if j["status"] == status {
                return j;
            }
            assert!(t0.elapsed() < timeout, "job {id} never {status}: {j}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.kill();
    }
}

// ---------------- minimal HTTP/1.1 client ----------------

#[derive(Debug)]
struct Resp {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl Resp {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text()))
    }
}

fn request(addr: &str, method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Resp {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    let mut head = format!("{method} {path} HTTP/1.1\r\nhost: {addr}\r\nconnection: close\r\n");
    for (k, v) in headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    if !headers.iter().any(|(k, _)| {
        k.eq_ignore_ascii_case("content-length") || k.eq_ignore_ascii_case("transfer-encoding")
    }) {
        head.push_str(&format!("content-length: {}\r\n", body.len()));
    }
    head.push_str("\r\n");
    s.write_all(head.as_bytes()).unwrap();
    // The server may answer (413) before reading everything: ignore write errors.
    let _ = s.write_all(body);
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    parse_response(&raw)
}

fn parse_response(raw: &[u8]) -> Resp {
    let end = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("no header end in {:?}", String::from_utf8_lossy(raw)));
    let head = String::from_utf8_lossy(&raw[..end]).into_owned();
    let mut lines = head.split("\r\n");
    let status: u16 = lines
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let mut body = raw[end + 4..].to_vec();
    if headers
        .iter()
        .any(|(k, v)| k == "transfer-encoding" && v.contains("chunked"))
    {
        let mut out = Vec::new();
        let mut rest = &body[..];
        loop {
            let nl = rest.windows(2).position(|w| w == b"\r\n").unwrap();
            let size = usize::from_str_radix(
                String::from_utf8_lossy(&rest[..nl])
                    .split(';')
                    .next()
                    .unwrap()
                    .trim(),
                16,
            )
            .unwrap();
            rest = &rest[nl + 2..];
            if size == 0 {
                break;
            }
            out.extend_from_slice(&rest[..size]);
            rest = &rest[size + 2..];
        }
        body = out;
    }
    Resp {
        status,
        headers,
        body,
    }
}

// ---------------- OpenAPI checking ----------------

fn spec() -> Value {
    serde_yaml::from_str(include_str!("../openapi.yaml")).expect("openapi.yaml parses")
}

fn resolve<'a>(root: &'a Value, v: &'a Value) -> &'a Value {
    match v.get("$ref").and_then(|r| r.as_str()) {
        Some(r) => {
            let mut cur = root;
            for part in r.trim_start_matches("#/").split('/') {
                cur = &cur[part];
            }
            resolve(root, cur)
        }
        None => v,
    }
}

/// Validate `v` against `schema` (type, enum, properties, required, additionalProperties,
/// items, min/maxItems, minimum, maximum, anyOf, oneOf, $ref).
fn validate(root: &Value, schema: &Value, v: &Value, at: &str) -> Result<(), String> {
    let schema = resolve(root, schema);
    let type_ok = |t: &str| match t {
        "null" => v.is_null(),
        "boolean" => v.is_boolean(),
        "integer" => v.is_i64() || v.is_u64(),
        "number" => v.is_number(),
        "string" => v.is_string(),
        "array" => v.is_array(),
        "object" => v.is_object(),
        _ => false,
    };
    match schema.get("type") {
        Some(Value::String(t)) if !type_ok(t) => return Err(format!("{at}: {v} is not {t}")),
        Some(Value::Array(ts)) if !ts.iter().any(|t| type_ok(t.as_str().unwrap_or(""))) => {
            return Err(format!("{at}: {v} is none of {ts:?}"));
        }
        _ => {}
    }
    if let Some(Value::Array(e)) = schema.get("enum")
        && !e.contains(v)
    {
        return Err(format!("{at}: {v} not in {e:?}"));
    }
    if let (Some(min), Some(x)) = (schema.get("minimum").and_then(|m| m.as_f64()), v.as_f64())
        && x < min
    {
        return Err(format!("{at}: {x} < {min}"));
    }
    if let (Some(max), Some(x)) = (schema.get("maximum").and_then(|m| m.as_f64()), v.as_f64())
        && x > max
    {
        return Err(format!("{at}: {x} > {max}"));
    }
    if let Some(obj) = v.as_object() {
        let props = schema.get("properties").and_then(|p| p.as_object());
        if let Some(Value::Array(req)) = schema.get("required") {
            for r in req {
                let r = r.as_str().unwrap();
                if !obj.contains_key(r) {
                    return Err(format!("{at}: missing required {r}"));
                }
            }
        }
        for (k, x) in obj {
            match props.and_then(|p| p.get(k)) {
                Some(s) => validate(root, s, x, &format!("{at}.{k}"))?,
                None if schema.get("additionalProperties") == Some(&Value::Bool(false)) => {
                    return Err(format!("{at}: unexpected property {k}"));
                }
                None => {}
            }
        }
    }
    if let Some(arr) = v.as_array() {
        if let Some(n) = schema.get("minItems").and_then(|m| m.as_u64())
            && (arr.len() as u64) < n
        {
            return Err(format!("{at}: fewer than {n} items"));
        }
        if let Some(n) = schema.get("maxItems").and_then(|m| m.as_u64())
            && (arr.len() as u64) > n
        {
            return Err(format!("{at}: more than {n} items"));
        }
        if let Some(items) = schema.get("items") {
            for (i, x) in arr.iter().enumerate() {
                validate(root, items, x, &format!("{at}[{i}]"))?;
            }
        }
    }
    if let Some(Value::Array(any)) = schema.get("anyOf")
        && !any.iter().any(|s| validate(root, s, v, at).is_ok())
    {
        return Err(format!("{at}: matches no anyOf branch: {v}"));
    }
    if let Some(Value::Array(one)) = schema.get("oneOf") {
        let n = one
            .iter()
            .filter(|s| validate(root, s, v, at).is_ok())
            .count();
        if n != 1 {
            return Err(format!("{at}: matches {n} oneOf branches: {v}"));
        }
    }
    Ok(())
}

/// Check a response of `method pattern` against the spec: the status is documented, the content
/// type is one of the declared ones and a JSON body validates against its schema. Problems must
/// carry the HTTP status and the request id of the response.
fn conforms(spec: &Value, method: &str, pattern: &str, r: &Resp) {
    let op = &spec["paths"][pattern][method.to_ascii_lowercase()];
    assert!(op.is_object(), "{method} {pattern} not in the spec");
    let doc = resolve(spec, &op["responses"][r.status.to_string()]);
    assert!(
        doc.is_object(),
        "{method} {pattern}: status {} not documented ({})",
        r.status,
        r.text()
    );
    let Some(content) = doc.get("content").and_then(|c| c.as_object()) else {
        return;
    };
    let ct = r.header("content-type").unwrap_or("");
    let mime = ct.split(';').next().unwrap().trim();
    let media = content.get(mime).unwrap_or_else(|| {
        panic!(
            "{method} {pattern} {}: content type {ct} not declared",
            r.status
        )
    });
    if mime.ends_with("json") {
        let body = if r.header("content-encoding") == Some("gzip") {
            let mut d = flate2::read::GzDecoder::new(&r.body[..]);
            let mut out = Vec::new();
            d.read_to_end(&mut out).unwrap();
            out
        } else {
            r.body.clone()
        };
        let v: Value = serde_json::from_slice(&body).unwrap();
        if let Err(e) = validate(spec, &media["schema"], &v, "$") {
            panic!("{method} {pattern} {}: {e}", r.status);
        }
        if mime == "application/problem+json" {
            assert_eq!(v["status"], r.status);
            assert_eq!(v["request_id"].as_str(), r.header("x-request-id"));
        }
    }
}

fn problem(spec: &Value, method: &str, pattern: &str, r: &Resp, status: u16, code: &str) -> Value {
    assert_eq!(r.status, status, "{method} {pattern}: {}", r.text());
    assert_eq!(r.header("content-type"), Some("application/problem+json"));
    conforms(spec, method, pattern, r);
    let v = r.json();
    assert_eq!(v["code"], code, "{v}");
    v
}

fn off_bytes(m: &Mesh) -> Vec<u8> {
    write_mesh_bytes(m, MeshFormat::Off)
}

fn identity(n: usize) -> Vec<u32> {
    (0..n as u32).collect()
}

// ---------------- tests ----------------

#[test]
fn router_routes_equal_the_openapi_paths() {
    let spec = spec();
    let mut from_spec: Vec<(String, String)> = Vec::new();
    for (path, item) in spec["paths"].as_object().unwrap() {
        for m in ["get", "post", "put", "delete", "patch"] {
            if item.get(m).is_some() {
                from_spec.push((m.to_ascii_uppercase(), path.clone()));
            }
        }
    }
    let mut from_router: Vec<(String, String)> = flowmatch::service::http::route_list()
        .into_iter()
        .map(|(m, p)| (m.to_string(), p.to_string()))
        .collect();
    from_spec.sort();
    from_router.sort();
    assert_eq!(from_router, from_spec);
    // The spec's error codes are exactly the catalogue's: problems and job errors.
    let mut codes: Vec<String> =
        spec["components"]["schemas"]["Problem"]["properties"]["code"]["enum"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap().to_string())
            .collect();
    let mut catalogue: Vec<String> = flowmatch::service::errors::Code::PROBLEM
        .iter()
        .map(|c| c.as_str().to_string())
        .collect();
    codes.sort();
    catalogue.sort();
    assert_eq!(codes, catalogue);
    let mut job_codes: Vec<&str> = spec["components"]["schemas"]["Job"]["properties"]["error"]
        ["oneOf"][1]["properties"]["code"]["enum"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    let mut known: Vec<&str> = flowmatch::service::errors::Code::JOB
        .iter()
        .map(|c| c.as_str())
        .collect();
    job_codes.sort();
    known.sort();
    assert_eq!(job_codes, known);
}

both_stores!(bad_inputs_get_problem_json_and_the_queue_is_bounded);
/// Every bad input gets its 4xx problem+json; the server stays healthy. Jobs are queued but not
/// run (`--max-concurrent-jobs 0`), which also makes the queue bound and cancel deterministic.
fn bad_inputs_get_problem_json_and_the_queue_is_bounded(env: &Env) {
    let spec = spec();
    let s = Server::start(
        env,
        &[
            "--max-concurrent-jobs",
            "0",
            "--queue-bound",
            "3",
            "--max-upload-bytes",
            "200000",
        ],
    );
    let src = icosphere(2); // 162 vertices
    let up = s.req(
        "POST",
        "/v1/meshes",
        &[("content-type", "model/x-off")],
        &off_bytes(&src),
    );
    assert_eq!(up.status, 201);
    conforms(&spec, "POST", "/v1/meshes", &up);
    let a = up.json();
    assert_eq!(a["vertices"], 162);
    assert_eq!(a["faces"], 320);
    assert_eq!(a["genus"], 0);
    assert_eq!(a["components"], 1);
    assert_eq!(
        up.header("location").unwrap(),
        format!("/v1/meshes/{}", a["id"].as_str().unwrap())
    );
    // Sniffed format (no content type) and OBJ through the query parameter.
    let b = s.req("POST", "/v1/meshes", &[], &off_bytes(&src)).json();
    assert_eq!(b["format"], "off");
    assert_eq!(b["content_hash"], a["content_hash"]);
    let obj = s.req(
        "POST",
        "/v1/meshes?format=obj",
        &[("content-type", "application/octet-stream")],
        &write_mesh_bytes(&src, MeshFormat::Obj),
    );
    assert_eq!(obj.status, 201, "{}", obj.text());
    assert_eq!(
        obj.json()["content_hash"],
        a["content_hash"],
        "same cleaned mesh"
    );
    let (aid, bid) = (a["id"].as_str().unwrap(), b["id"].as_str().unwrap());

    // Uploads.
    let nonmanifold =
        b"OFF\n5 3 0\n0 0 0\n1 0 0\n0 1 0\n0 -1 0\n0 0 1\n3 0 1 2\n3 1 0 3\n3 0 1 4\n";
    let r = s.req(
        "POST",
        "/v1/meshes",
        &[("content-type", "model/x-off")],
        nonmanifold,
    );
    let p = problem(&spec, "POST", "/v1/meshes", &r, 422, "invalid_mesh");
    assert!(
        p["detail"].as_str().unwrap().contains("non-manifold"),
        "{p}"
    );
    let r = s.req(
        "POST",
        "/v1/meshes",
        &[("content-type", "image/png")],
        b"\x89PNG",
    );
    problem(
        &spec,
        "POST",
        "/v1/meshes",
        &r,
        415,
        "unsupported_media_type",
    );
    let r = s.req("POST", "/v1/meshes", &[], b"\x00\x01 not a mesh");
    problem(&spec, "POST", "/v1/meshes", &r, 422, "mesh_parse_error");
    let r = s.req("POST", "/v1/meshes?format=stl", &[], &off_bytes(&src));
    problem(&spec, "POST", "/v1/meshes", &r, 400, "invalid_query");
    let big = off_bytes(&icosphere(4)); // ~ 250 kB > 200 000
    assert!(big.len() > 200_000);
    let r = s.req(
        "POST",
        "/v1/meshes",
        &[("content-type", "model/x-off")],
        &big,
    );
    problem(&spec, "POST", "/v1/meshes", &r, 413, "payload_too_large");
    // Over the limit without a Content-Length: caught while streaming.
    let mut chunked = Vec::new();
    for c in big.chunks(65536) {
        chunked.extend_from_slice(format!("{:x}\r\n", c.len()).as_bytes());
        chunked.extend_from_slice(c);
        chunked.extend_from_slice(b"\r\n");
    }
    chunked.extend_from_slice(b"0\r\n\r\n");
    let r = s.req(
        "POST",
        "/v1/meshes",
        &[("transfer-encoding", "chunked")],
        &chunked,
    );
    problem(&spec, "POST", "/v1/meshes", &r, 413, "payload_too_large");
    let r = s.get("/v1/meshes/does-not-exist");
    problem(&spec, "GET", "/v1/meshes/{id}", &r, 404, "mesh_not_found");

    // Job bodies.
    let r = s.req(
        "POST",
        "/v1/jobs",
        &[("content-type", "application/json")],
        b"{\"source\": ",
    );
    problem(&spec, "POST", "/v1/jobs", &r, 400, "malformed_json");
    let r = s.req("POST", "/v1/jobs", &[("content-type", "text/plain")], b"{}");
    problem(&spec, "POST", "/v1/jobs", &r, 415, "unsupported_media_type");
    let r = s.post_json(
        "/v1/jobs",
        &json!({"source": aid, "target": bid, "colour": "red"}),
    );
    let p = problem(&spec, "POST", "/v1/jobs", &r, 422, "unknown_field");
    assert!(p["detail"].as_str().unwrap().contains("colour"));
    let r = s.post_json(
        "/v1/jobs",
        &json!({"source": aid, "target": bid, "options": {"kk": 3}}),
    );
    problem(&spec, "POST", "/v1/jobs", &r, 422, "unknown_field");
    let r = s.post_json("/v1/jobs", &json!({"source": aid, "target": "nope"}));
    problem(&spec, "POST", "/v1/jobs", &r, 422, "unknown_mesh");
    let opts = json!({"k": 20, "fields": 10});
    let r = s.post_json(
        "/v1/jobs",
        &json!({"source": aid, "target": bid, "initial_map": {"vertex": identity(100)}, "options": opts}),
    );
    let p = problem(&spec, "POST", "/v1/jobs", &r, 422, "invalid_initial_map");
    assert!(p["detail"].as_str().unwrap().contains("100 entries"));
    let mut oob = identity(162);
    oob[7] = 162;
    let r = s.post_json(
        "/v1/jobs",
        &json!({"source": aid, "target": bid, "initial_map": {"vertex": oob}, "options": opts}),
    );
    let p = problem(&spec, "POST", "/v1/jobs", &r, 422, "invalid_initial_map");
    assert!(p["detail"].as_str().unwrap().contains("[7] = 162"), "{p}");
    let r = s.post_json(
        "/v1/jobs",
        &json!({"source": aid, "target": bid, "functional_map": [[1.0]], "options": opts}),
    );
    problem(&spec, "POST", "/v1/jobs", &r, 422, "invalid_functional_map");
    let r = s.post_json(
        "/v1/jobs",
        &json!({"source": aid, "target": bid, "y_basis": [[1.0], [0.0]], "options": opts}),
    );
    let p = problem(&spec, "POST", "/v1/jobs", &r, 422, "invalid_y_basis");
    assert!(p["detail"].as_str().unwrap().contains("shape 2 x 1"), "{p}");
    let r = s.post_json(
        "/v1/jobs",
        &json!({"source": aid, "target": bid, "options": {"k": 1000}}),
    );
    problem(&spec, "POST", "/v1/jobs", &r, 422, "invalid_options");
    // Limits are checked before any work: fields = 1e11 (terabytes of field basis) is refused
    // at once and the server goes on.
    let t0 = Instant::now();
    let r = s.post_json(
        "/v1/jobs",
        &json!({"source": aid, "target": bid, "options": {"k": 4, "fields": 100_000_000_000u64}}),
    );
    let took = t0.elapsed();
    let p = problem(&spec, "POST", "/v1/jobs", &r, 422, "job_too_large");
    assert!(
        p["detail"].as_str().unwrap().contains("--max-fields"),
        "{p}"
    );
    eprintln!("fields = 1e11 refused in {took:?}");
    assert!(took < Duration::from_secs(1), "{took:?}");
    assert_eq!(s.get("/healthz").status, 200);
    let r = s.req(
        "POST",
        "/v1/jobs",
        &[
            ("content-type", "application/json"),
            ("idempotency-key", ""),
        ],
        json!({"source": aid, "target": bid}).to_string().as_bytes(),
    );
    problem(
        &spec,
        "POST",
        "/v1/jobs",
        &r,
        400,
        "invalid_idempotency_key",
    );

    // A valid job, idempotency, the queue bound.
    let body = json!({"source": aid, "target": bid, "initial_map": {"vertex": identity(162)}, "options": opts});
    let key = [
        ("content-type", "application/json"),
        ("idempotency-key", "walk-1"),
    ];
    let r1 = s.req("POST", "/v1/jobs", &key, body.to_string().as_bytes());
    assert_eq!(r1.status, 202, "{}", r1.text());
    conforms(&spec, "POST", "/v1/jobs", &r1);
    let j1 = r1.json();
    assert_eq!(j1["status"], "enqueued");
    assert_eq!(j1["queue_position"], 0);
    assert_eq!(
        r1.header("location").unwrap(),
        format!("/v1/jobs/{}", j1["id"].as_str().unwrap())
    );
    let r2 = s.req("POST", "/v1/jobs", &key, body.to_string().as_bytes());
    assert_eq!(r2.status, 202);
    assert_eq!(r2.json()["id"], j1["id"], "same key + same body = same job");
    let other = json!({"source": bid, "target": aid});
    let r = s.req("POST", "/v1/jobs", &key, other.to_string().as_bytes());
    problem(&spec, "POST", "/v1/jobs", &r, 422, "idempotency_key_reused");
    let j2 = s.post_json("/v1/jobs", &body).json();
    assert_eq!(j2["queue_position"], 1);
    let j3 = s.post_json("/v1/jobs", &body).json();
    let r = s.post_json("/v1/jobs", &body);
    problem(&spec, "POST", "/v1/jobs", &r, 503, "queue_full");
    assert_eq!(r.header("retry-after"), Some("5"));
    // The idempotent replay is still answered when the queue is full.
    assert_eq!(
        s.req("POST", "/v1/jobs", &key, body.to_string().as_bytes())
            .status,
        202
    );

    let id1 = j1["id"].as_str().unwrap();
    let r = s.get(&format!("/v1/jobs/{id1}"));
    conforms(&spec, "GET", "/v1/jobs/{id}", &r);
    let r = s.get(&format!("/v1/jobs/{id1}/result"));
    problem(
        &spec,
        "GET",
        "/v1/jobs/{id}/result",
        &r,
        409,
        "result_not_ready",
    );
    let r = s.req("DELETE", &format!("/v1/meshes/{aid}"), &[], b"");
    problem(&spec, "DELETE", "/v1/meshes/{id}", &r, 409, "mesh_in_use");
    let r = s.get("/v1/jobs/nope");
    problem(&spec, "GET", "/v1/jobs/{id}", &r, 404, "job_not_found");
    let r = s.get("/v1/jobs?status=sleeping");
    problem(&spec, "GET", "/v1/jobs", &r, 400, "invalid_query");
    let r = s.get("/v1/jobs?limit=0");
    problem(&spec, "GET", "/v1/jobs", &r, 400, "invalid_query");
    let r = s.get("/v1/meshes?limit=abc");
    problem(&spec, "GET", "/v1/meshes", &r, 400, "invalid_query");

    // Listing and pagination.
    let r = s.get("/v1/jobs?status=enqueued&limit=2");
    conforms(&spec, "GET", "/v1/jobs", &r);
    let l = r.json();
    assert_eq!(l["total"], 3);
    assert_eq!(l["items"].as_array().unwrap().len(), 2);
    assert_eq!(l["items"][0]["id"], j1["id"]);
    let l2 = s.get("/v1/jobs?status=enqueued&limit=2&offset=2").json();
    assert_eq!(l2["items"][0]["id"], j3["id"]);
    let r = s.get("/v1/meshes?limit=2");
    conforms(&spec, "GET", "/v1/meshes", &r);
    assert_eq!(r.json()["total"], 3);

    // Cancel: enqueued jobs are canceled at once; cancelling again is refused.
    for j in [&j1, &j2, &j3] {
        let id = j["id"].as_str().unwrap();
        let r = s.req("POST", &format!("/v1/jobs/{id}/cancel"), &[], b"");
        assert_eq!(r.status, 202);
        conforms(&spec, "POST", "/v1/jobs/{id}/cancel", &r);
        let v = r.json();
        assert_eq!(v["status"], "canceled");
        assert_eq!(v["error"]["code"], "canceled");
        assert_eq!(v["canceled_by"], "api");
    }
    let r = s.req("POST", &format!("/v1/jobs/{id1}/cancel"), &[], b"");
    problem(
        &spec,
        "POST",
        "/v1/jobs/{id}/cancel",
        &r,
        409,
        "job_finished",
    );
    // No unfinished job uses the meshes any more: they can be deleted; the file stays while
    // another mesh row refers to the same bytes.
    let r = s.req("DELETE", &format!("/v1/meshes/{aid}"), &[], b"");
    assert_eq!(r.status, 204);
    conforms(&spec, "DELETE", "/v1/meshes/{id}", &r);
    let f = s.get(&format!("/v1/meshes/{bid}/file"));
    assert_eq!(f.status, 200);
    conforms(&spec, "GET", "/v1/meshes/{id}/file", &f);
    assert_eq!(f.body, off_bytes(&src));
    let r = s.req("DELETE", &format!("/v1/meshes/{aid}"), &[], b"");
    problem(
        &spec,
        "DELETE",
        "/v1/meshes/{id}",
        &r,
        404,
        "mesh_not_found",
    );

    // Unknown routes and methods.
    let r = s.get("/v2/whatever");
    assert_eq!(r.status, 404);
    assert_eq!(r.json()["code"], "route_not_found");
    let r = s.req("PUT", "/v1/jobs", &[], b"");
    assert_eq!(r.status, 405);
    assert_eq!(r.json()["code"], "method_not_allowed");
    assert_eq!(r.header("allow"), Some("POST, GET, HEAD"));

    // Still healthy.
    for (p, pat) in [
        ("/healthz", "/healthz"),
        ("/readyz", "/readyz"),
        ("/metrics", "/metrics"),
        ("/openapi.yaml", "/openapi.yaml"),
    ] {
        let r = s.get(p);
        assert_eq!(r.status, 200, "{p}");
        conforms(&spec, "GET", pat, &r);
    }
    let m = s.get("/metrics").text();
    assert!(m.contains("flowmatch_jobs{status=\"canceled\"} 3"), "{m}");
    assert!(m.contains("flowmatch_queue_depth 0"));
    assert!(m.contains("flowmatch_jobs_rejected_total 1"));
    assert_eq!(s.upload(&icosphere(1))["vertices"], 42);
}

// ---------------- jobs through the real pipeline ----------------

/// Source: a capsule; target: the same capsule bent (same connectivity, near-isometric), so the
/// identity vertex map is the ground truth and a good initial map.
fn pair() -> (Mesh, Mesh) {
    let s = capsule(0.25, 0.75, 12, 6, 3);
    let t = bend_along_x(&s, 3.0);
    (s, t)
}

fn job_body(src: &str, tgt: &str, n: usize) -> Value {
    json!({
        "source": src,
        "target": tgt,
        "initial_map": {"vertex": identity(n)},
        "ground_truth": "identity",
        "options": {"k": 20, "fields": 10, "max_iters": 30}
    })
}

/// Mean distance between the mapped point of source vertex i and target vertex i, over
/// sqrt(target area).
fn mean_identity_error(result: &Value, target: &Mesh) -> f64 {
    let face = result["map"]["face"].as_array().unwrap();
    let bary = result["map"]["bary"].as_array().unwrap();
    assert_eq!(face.len(), target.n_vertices());
    assert_eq!(bary.len(), target.n_vertices());
    let area: f64 = target.face_areas().iter().sum();
    let mut sum = 0.0;
    for i in 0..face.len() {
        let f = face[i].as_u64().unwrap() as usize;
        assert!(f < target.n_faces());
        let b: Vec<f64> = bary[i]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-9 && b.iter().all(|x| *x >= -1e-9));
        let p = flowmatch::mesh::SurfacePoint {
            face: f as u32,
            bary: [b[0], b[1], b[2]],
        }
        .position(target);
        let q = target.vertices[i];
        sum += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
    }
    sum / face.len() as f64 / area.sqrt()
}

/// The functional map of the pair's ground truth (the identity vertex map), k x k in the bases
/// the server computes (same deterministic solver and options), plus a fixed pseudo-random
/// error of 0.05 per entry: so that `C_T0 - C` is not zero and the objective, the flow and the
/// `y_basis` invariances are exercised from a known C, independently of the descriptors (on this
/// small symmetric capsule a descriptor-based C is weakly determined and its quality is not what
/// this test is about).
fn perturbed_ground_truth_fmap(src: &Mesh, tgt: &Mesh, k: usize) -> Vec<Vec<f64>> {
    use flowmatch::spectral::{EigenOptions, compute_eigenbasis};
    let bn = compute_eigenbasis(src, k, &EigenOptions::default(), &CancelToken::never()).unwrap();
    let bm = compute_eigenbasis(tgt, k, &EigenOptions::default(), &CancelToken::never()).unwrap();
    let c = flowmatch::fmap::pointmap_to_fmap(&identity(src.n_vertices()), &bn, &bm, k, k).unwrap();
    let mut rng = flowmatch::linalg::Rng::lcg(7);
    (0..k)
        .map(|i| {
            (0..k)
                .map(|j| {
                    let u = rng.uniform();
                    c[(i, j)] + 0.05 * (2.0 * u - 1.0)
                })
                .collect()
        })
        .collect()
}

fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name).and_then(|r| r.trim().parse().ok()))
        .unwrap_or_else(|| panic!("metric {name} missing in\n{text}"))
}

both_stores!(walkthrough_and_concurrent_jobs_share_bases);
/// The walk-through of docs/service.md, and two concurrent jobs on the same meshes computing each basis once.
fn walkthrough_and_concurrent_jobs_share_bases(env: &Env) {
    let spec = spec();
    let s = Server::start(env, &["--max-concurrent-jobs", "2", "--workers", "2"]);
    let (src, tgt) = pair();
    let a = s.upload(&src);
    let b = s.upload(&tgt);
    let (aid, bid) = (a["id"].as_str().unwrap(), b["id"].as_str().unwrap());
    let mut body = job_body(aid, bid, src.n_vertices());
    body["functional_map"] = json!(perturbed_ground_truth_fmap(&src, &tgt, 20));
    let ids: Vec<String> = std::thread::scope(|sc| {
        let hs: Vec<_> = (0..2)
            .map(|_| sc.spawn(|| s.post_json("/v1/jobs", &body)))
            .collect();
        hs.into_iter()
            .map(|h| {
                let r = h.join().unwrap();
                assert_eq!(r.status, 202, "{}", r.text());
                r.json()["id"].as_str().unwrap().to_string()
            })
            .collect()
    });
    let mut misses = 0;
    let (mut field_misses, mut maps) = (0, Vec::new());
    for id in &ids {
        let j = s.wait_job(id, Duration::from_secs(240));
        assert_eq!(j["status"], "succeeded", "{j}");
        assert_eq!(j["progress"], 1.0);
        assert!(j["duration_s"].as_f64().unwrap() >= 0.0);
        let r = s.get(&format!("/v1/jobs/{id}"));
        conforms(&spec, "GET", "/v1/jobs/{id}", &r);
        let res = s.get(&format!("/v1/jobs/{id}/result"));
        assert_eq!(res.status, 200);
        conforms(&spec, "GET", "/v1/jobs/{id}/result", &res);
        let v = res.json();
        let t = &v["timings_s"];
        let (h, m) = (
            t["basis_cache_hits"].as_u64().unwrap(),
            t["basis_cache_misses"].as_u64().unwrap(),
        );
        assert!(h + m >= 2, "both meshes' bases were asked for: {t}");
        misses += m;
        let (fh, fm) = (
            t["field_cache_hits"].as_u64().unwrap(),
            t["field_cache_misses"].as_u64().unwrap(),
        );
        assert_eq!(fh + fm, 1, "one field set per job: {t}");
        field_misses += fm;
        maps.push((v["map"].clone(), v["vector_field"].clone()));
        let err = mean_identity_error(&v, &tgt);
        assert!(
            err < 0.02,
            "mean error {err} from an exact initial map and a near-exact C"
        );
        // Strong ETag and 304.
        let etag = res.header("etag").unwrap().to_string();
        assert!(etag.starts_with('"') && !etag.starts_with("W/"));
        let nm = s.req(
            "GET",
            &format!("/v1/jobs/{id}/result"),
            &[("if-none-match", &etag)],
            b"",
        );
        assert_eq!(nm.status, 304);
        assert!(nm.body.is_empty());
        // gzip: another representation with its own ETag, the same JSON.
        let gz = s.req(
            "GET",
            &format!("/v1/jobs/{id}/result"),
            &[("accept-encoding", "gzip")],
            b"",
        );
        assert_eq!(gz.header("content-encoding"), Some("gzip"));
        assert_ne!(gz.header("etag").unwrap(), etag);
        conforms(&spec, "GET", "/v1/jobs/{id}/result", &gz);
        let mut plain = Vec::new();
        flate2::read::GzDecoder::new(&gz.body[..])
            .read_to_end(&mut plain)
            .unwrap();
        assert_eq!(plain, res.body);
        assert!(gz.body.len() < res.body.len());
    }
    // Two meshes, two jobs: each basis computed once, the other request a hit; the target's
    // field set computed once, and the job that reused it gives the same map and field.
    assert_eq!(misses, 2);
    assert_eq!(field_misses, 1);
    assert_eq!(maps[0], maps[1]);
    let m = s.get("/metrics").text();
    assert_eq!(metric(&m, "flowmatch_basis_cache_misses_total"), 2.0);
    assert_eq!(
        metric(&m, "flowmatch_basis_cache_hits_total{tier=\"memory\"}"),
        2.0
    );
    assert_eq!(metric(&m, "flowmatch_jobs{status=\"succeeded\"}"), 2.0);
    assert!(
        metric(
            &m,
            "flowmatch_stage_duration_seconds_count{stage=\"basis\"}"
        ) >= 2.0
    );

    // y_basis (Y of Eq. 8) in the body. An orthogonal Y leaves the singular values of
    // (C_T0 exp(A) - C) Y, hence the whole objective, unchanged; Y = e_1 (k x 1) measures one
    // column only: f = sqrt(|X e_1|^2 + eps) < sum_j sqrt(s_j^2 + eps) (s_1 >= |X e_1|, k >= 2).
    let base = s.get(&format!("/v1/jobs/{}/result", ids[0])).json();
    let k = 20;
    let (c, sn) = (0.6, 0.8);
    // A rotation of coordinates 0, 1 and a cyclic permutation of 2..k: orthogonal.
    let mut rot = vec![vec![0.0; k]; k];
    (rot[0][0], rot[0][1], rot[1][0], rot[1][1]) = (c, -sn, sn, c);
    for (i, row) in rot.iter_mut().enumerate().skip(2) {
        row[2 + (i - 2 + 3) % (k - 2)] = 1.0;
    }
    let e1: Vec<Vec<f64>> = (0..k)
        .map(|i| vec![if i == 0 { 1.0 } else { 0.0 }])
        .collect();
    let run_with = |y: &Vec<Vec<f64>>| {
        let mut b = body.clone();
        b["y_basis"] = json!(y);
        let r = s.post_json("/v1/jobs", &b);
        assert_eq!(r.status, 202, "{}", r.text());
        let id = r.json()["id"].as_str().unwrap().to_string();
        let j = s.wait_job(&id, Duration::from_secs(240));
        assert_eq!(j["status"], "succeeded", "{j}");
        s.get(&format!("/v1/jobs/{id}/result")).json()
    };
    let obj = |v: &Value, which: &str| v["objective"][which].as_f64().unwrap();
    let rotated = run_with(&rot);
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-300);
    assert!(
        rel(obj(&rotated, "initial"), obj(&base, "initial")) < 1e-9,
        "{} vs {}",
        obj(&rotated, "initial"),
        obj(&base, "initial")
    );
    assert!(rel(obj(&rotated, "final"), obj(&base, "final")) < 1e-6);
    assert!(mean_identity_error(&rotated, &tgt) < 0.02);
    let one = run_with(&e1);
    assert!(
        obj(&one, "initial") < obj(&base, "initial"),
        "Y = e_1: {} not below {}",
        obj(&one, "initial"),
        obj(&base, "initial")
    );
}

both_stores!(cancel_a_running_job);
/// A processing job is canceled through the API (the stage delay keeps it processing).
fn cancel_a_running_job(env: &Env) {
    let s = Server::start(env, &["--debug-stage-delay-ms", "20000"]);
    let (src, tgt) = pair();
    let a = s.upload(&src);
    let b = s.upload(&tgt);
    let body = job_body(
        a["id"].as_str().unwrap(),
        b["id"].as_str().unwrap(),
        src.n_vertices(),
    );
    let id = s.post_json("/v1/jobs", &body).json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let j = s.wait_status(&id, "processing", Duration::from_secs(30));
    assert!(j["started_at"].is_string());
    let t0 = Instant::now();
    let r = s.req("POST", &format!("/v1/jobs/{id}/cancel"), &[], b"");
    assert_eq!(r.status, 202);
    let j = s.wait_job(&id, Duration::from_secs(30));
    assert!(
        t0.elapsed() < Duration::from_secs(15),
        "cancellation took {:?}",
        t0.elapsed()
    );
    assert_eq!(j["status"], "canceled", "{j}");
    assert_eq!(j["error"]["code"], "canceled");
    assert_eq!(j["canceled_by"], "api");
    let r = s.get(&format!("/v1/jobs/{id}/result"));
    assert_eq!(r.status, 409);
}

both_stores!(kill_and_restart_finishes_the_running_job);
/// Kill -9 the server while a job runs: after a restart the job is re-enqueued and finishes,
/// the earlier result is intact, and the persisted bases are not recomputed.
fn kill_and_restart_finishes_the_running_job(env: &Env) {
    let (src, tgt) = pair();
    let mut s = Server::start(env, &[]);
    let a = s.upload(&src);
    let b = s.upload(&tgt);
    let body = job_body(
        a["id"].as_str().unwrap(),
        b["id"].as_str().unwrap(),
        src.n_vertices(),
    );
    let first = s.post_json("/v1/jobs", &body).json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    assert_eq!(
        s.wait_job(&first, Duration::from_secs(240))["status"],
        "succeeded"
    );
    let r1 = s.get(&format!("/v1/jobs/{first}/result"));
    let etag1 = r1.header("etag").unwrap().to_string();
    s.kill();

    let mut s = Server::start(env, &["--debug-stage-delay-ms", "60000"]);
    let second = s.post_json("/v1/jobs", &body).json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    s.wait_status(&second, "processing", Duration::from_secs(30));
    s.kill(); // SIGKILL while processing

    let s = Server::start(env, &[]);
    let j = s.wait_job(&second, Duration::from_secs(240));
    assert_eq!(j["status"], "succeeded", "{j}");
    assert_eq!(j["attempts"], 2);
    let res = s.get(&format!("/v1/jobs/{second}/result")).json();
    assert_eq!(
        res["timings_s"]["basis_cache_misses"], 0,
        "bases come from the data directory"
    );
    let m = s.get("/metrics").text();
    assert_eq!(metric(&m, "flowmatch_basis_cache_misses_total"), 0.0);
    assert!(metric(&m, "flowmatch_basis_cache_hits_total{tier=\"disk\"}") >= 1.0);
    let r1b = s.get(&format!("/v1/jobs/{first}/result"));
    assert_eq!(r1b.status, 200);
    assert_eq!(r1b.header("etag").unwrap(), etag1);
    assert_eq!(r1b.body, r1.body, "the earlier result is intact");
}

// ---------------- worker processes (PostgreSQL) ----------------

/// A `flowmatch worker` child process.
struct Worker {
    child: Child,
    id: String,
}

impl Worker {
    fn start(env: &Env, extra: &[&str]) -> Worker {
        let mut child = Command::new(env!("CARGO_BIN_EXE_flowmatch"))
            .arg("worker")
            .args(env.args())
            .args(extra)
            .envs(env.vars())
            .env("FLOWMATCH_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn flowmatch worker");
        let stdout = child.stdout.take().unwrap();
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).unwrap();
        let id = line
            .trim()
            .strip_prefix("flowmatch worker ")
            .and_then(|r| r.strip_suffix(" started"))
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .to_string();
        Worker { child, id }
    }

    /// SIGTERM, then wait for the exit (at most `timeout`).
    fn terminate(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        let st = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        assert!(st.success());
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            assert!(
                t0.elapsed() < timeout,
                "worker still running {timeout:?} after SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// An API-only server, the two meshes and a job body on them.
fn api_only(env: &Env) -> (Server, Value) {
    let s = Server::start(env, &["--compute", "off"]);
    let (src, tgt) = pair();
    let a = s.upload(&src);
    let b = s.upload(&tgt);
    let body = job_body(
        a["id"].as_str().unwrap(),
        b["id"].as_str().unwrap(),
        src.n_vertices(),
    );
    (s, body)
}

fn post_job(s: &Server, body: &Value) -> String {
    let r = s.post_json("/v1/jobs", body);
    assert_eq!(r.status, 202, "{}", r.text());
    r.json()["id"].as_str().unwrap().to_string()
}

/// Without PostgreSQL, `serve --compute off` and `worker` refuse to start (exit status 2).
#[test]
fn compute_off_and_worker_need_postgres() {
    let dir = tempfile::tempdir().unwrap();
    for args in [
        vec!["serve", "--compute", "off", "--addr", "127.0.0.1:0"],
        vec!["worker"],
        vec!["serve", "--lease-s", "5", "--addr", "127.0.0.1:0"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_flowmatch"))
            .args(&args)
            .arg("--data-dir")
            .arg(dir.path())
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("postgres://") || err.contains("PostgreSQL store only"),
            "{args:?}: {err}"
        );
    }
}

/// A job running in a worker process: the API (`--compute off`) serves its stage from the
/// store, `/metrics` counts it under the worker, a cancel reaches it within 2 s, and SIGTERM
/// stops the idle worker.
#[test]
fn worker_reports_progress_and_obeys_cancel_through_the_store() {
    let Some(env) = Env::postgres("worker_progress_cancel") else {
        return;
    };
    let (s, body) = api_only(&env);
    let mut w = Worker::start(&env, &["--debug-stage-delay-ms", "20000"]);
    let id = post_job(&s, &body);
    let j = s.wait_status(&id, "processing", Duration::from_secs(30));
    assert_eq!(j["attempts"], 1);
    // The stage comes from the worker's heartbeat (at most a second old).
    let t0 = Instant::now();
    let stage = loop {
        let j = s.get(&format!("/v1/jobs/{id}")).json();
        if let Some(st) = j["stage"].as_str() {
            break st.to_string();
        }
        assert!(t0.elapsed() < Duration::from_secs(5), "no stage: {j}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(stage, "basis");
    let m = s.get("/metrics").text();
    assert_eq!(
        metric(
            &m,
            &format!("flowmatch_worker_jobs_running{{worker=\"{}\"}}", w.id)
        ),
        1.0
    );
    assert_eq!(
        metric(&m, "flowmatch_jobs_running"),
        0.0,
        "not in the API process"
    );
    let t0 = Instant::now();
    let r = s.req("POST", &format!("/v1/jobs/{id}/cancel"), &[], b"");
    assert_eq!(r.status, 202, "{}", r.text());
    let j = s.wait_status(&id, "canceled", Duration::from_secs(10));
    let took = t0.elapsed();
    assert!(took < Duration::from_secs(2), "cancel took {took:?}");
    assert_eq!(j["canceled_by"], "api");
    assert_eq!(j["error"]["code"], "canceled");
    let st = w.terminate(Duration::from_secs(10));
    assert!(st.success(), "{st:?}");
}

/// `kill -9` of a worker in the middle of a job: its lease (2 s here) expires, another worker
/// takes the job back and runs it to success (attempts 2); a SIGTERM hands a running job back
/// (`--shutdown-grace-s 0`); after `--max-attempts` starts whose workers died, the job fails
/// with `too_many_attempts`.
#[test]
fn killed_worker_job_is_rerun_and_attempts_are_bounded() {
    let Some(env) = Env::postgres("worker_kill_rerun") else {
        return;
    };
    let (s, body) = api_only(&env);
    let slow = [
        "--debug-stage-delay-ms",
        "60000",
        "--lease-s",
        "2",
        "--shutdown-grace-s",
        "0",
    ];
    let mut a = Worker::start(&env, &slow);
    let id = post_job(&s, &body);
    s.wait_status(&id, "processing", Duration::from_secs(30));
    let _ = a.child.kill(); // SIGKILL
    let _ = a.child.wait();
    let killed = Instant::now();
    let b = Worker::start(&env, &["--lease-s", "2"]);
    let j = s.wait_job(&id, Duration::from_secs(240));
    assert_eq!(j["status"], "succeeded", "{j}");
    assert_eq!(j["attempts"], 2);
    eprintln!(
        "re-run after kill -9: succeeded {:?} after the kill",
        killed.elapsed()
    );
    let r = s.get(&format!("/v1/jobs/{id}/result"));
    assert_eq!(r.status, 200);
    assert!(mean_identity_error(&r.json(), &pair().1).is_finite());
    let m = s.get("/metrics").text();
    assert_eq!(metric(&m, "flowmatch_lease_expiries_total"), 1.0);
    drop(b);

    // SIGTERM with no grace: the running job goes back to the queue, the worker exits.
    let mut c = Worker::start(&env, &slow);
    let id2 = post_job(&s, &body);
    s.wait_status(&id2, "processing", Duration::from_secs(30));
    assert!(c.terminate(Duration::from_secs(15)).success());
    let j = s.get(&format!("/v1/jobs/{id2}")).json();
    assert_eq!(
        (&j["status"], &j["attempts"]),
        (&json!("enqueued"), &json!(1)),
        "{j}"
    );
    // Two more starts whose workers are killed: with --max-attempts 2 the job fails.
    let bounded = [slow.as_slice(), &["--max-attempts", "2"]].concat();
    let mut d = Worker::start(&env, &bounded);
    let j = s.wait_status(&id2, "processing", Duration::from_secs(30));
    assert_eq!(j["attempts"], 2);
    let _ = d.child.kill();
    let _ = d.child.wait();
    let _e = Worker::start(&env, &bounded);
    let j = s.wait_job(&id2, Duration::from_secs(30));
    assert_eq!(j["status"], "failed", "{j}");
    assert_eq!(j["error"]["code"], "too_many_attempts");
}

/// API (`--compute off`) and two workers on PostgreSQL with an S3 blob store (s3s-fs): meshes,
/// results and eigenbases are objects in the bucket (none in the data directory); three
/// concurrent jobs on one pair compute each of its two bases once over both workers; the API
/// serves the mesh file and the result from the bucket; `/readyz` fails, naming the blob store,
/// when the S3 server is gone.
#[test]
fn api_and_workers_share_an_s3_blob_store() {
    let Some(s3) = S3Server::start("api_and_workers_share_an_s3_blob_store", "fm-e2e") else {
        return;
    };
    let Some(env) = Env::postgres_s3("workers_s3", &s3, "deploy") else {
        return;
    };
    let (s, body) = api_only(&env);
    assert_eq!(s.get("/readyz").status, 200);
    let _w1 = Worker::start(&env, &["--workers", "1"]);
    let _w2 = Worker::start(&env, &["--workers", "1"]);
    let ids: Vec<String> = (0..3).map(|_| post_job(&s, &body)).collect();
    let mut misses = 0;
    let mut results = Vec::new();
    for id in &ids {
        let j = s.wait_job(id, Duration::from_secs(240));
        assert_eq!(j["status"], "succeeded", "{j}");
        let r = s.get(&format!("/v1/jobs/{id}/result"));
        assert_eq!(r.status, 200);
        let v = r.json();
        misses += v["timings_s"]["basis_cache_misses"].as_u64().unwrap();
        results.push(v);
    }
    assert_eq!(misses, 2, "each basis computed once over both workers");
    let (src, _) = pair();
    for r in &results {
        assert_eq!(r["map"], results[0]["map"], "the same map on either worker");
        assert_eq!(r["map"]["face"].as_array().unwrap().len(), src.n_vertices());
    }
    // Objects in the bucket under the prefix; nothing in the data directory.
    let root = s3.root.join("fm-e2e").join("deploy");
    let count = |d: &str| std::fs::read_dir(root.join(d)).map_or(0, |r| r.count());
    assert_eq!(count("meshes"), 2);
    assert_eq!(count("results"), 3);
    assert_eq!(count("bases/v2"), 2);
    for d in ["meshes", "results", "bases/v2"] {
        let n = std::fs::read_dir(env.dir.path().join(d)).map_or(0, |r| r.count());
        assert_eq!(n, 0, "{d} of the data directory");
    }
    // The mesh file comes back from the bucket byte for byte.
    let mesh = s.get(&format!(
        "/v1/meshes/{}/file",
        body["source"].as_str().unwrap()
    ));
    assert_eq!(mesh.status, 200);
    assert_eq!(mesh.body, off_bytes(&src));
    drop(s3);
    let r = s.get("/readyz");
    assert_eq!(r.status, 503, "{}", r.text());
    assert!(r.text().contains("blob store"), "{}", r.text());
}

/// A job that aborts the process every time it runs (`--debug-abort-job`, SQLite): it is
/// re-enqueued at the first two restarts and claimed first again; after its third start the
/// next start-up fails it with `too_many_attempts` (attempts 3) and the job queued behind it
/// runs.
#[test]
fn a_job_that_crashes_the_process_fails_after_three_attempts() {
    let env = Env::sqlite();
    let (poison, next) = {
        let s = Server::start(&env, &["--max-concurrent-jobs", "0"]);
        let (src, tgt) = pair();
        let a = s.upload(&src);
        let b = s.upload(&tgt);
        let body = job_body(
            a["id"].as_str().unwrap(),
            b["id"].as_str().unwrap(),
            src.n_vertices(),
        );
        (post_job(&s, &body), post_job(&s, &body))
    };
    for attempt in 1..=3 {
        let mut s = Server::start(&env, &["--debug-abort-job", &poison]);
        let t0 = Instant::now();
        let st = loop {
            if let Some(st) = s.child.try_wait().unwrap() {
                break st;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "attempt {attempt}: no abort"
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(!st.success(), "attempt {attempt}: {st:?}");
    }
    let s = Server::start(&env, &["--debug-abort-job", &poison]);
    let j = s.wait_job(&poison, Duration::from_secs(10));
    assert_eq!(j["status"], "failed", "{j}");
    assert_eq!(j["error"]["code"], "too_many_attempts", "{j}");
    assert_eq!(j["attempts"], 3);
    let n = s.wait_job(&next, Duration::from_secs(240));
    assert_eq!(n["status"], "succeeded", "{n}");
    assert_eq!(n["attempts"], 1);
}

/// A valid model file for jobs at basis size `k` (the library's model type and codec): the
/// default descriptors with uniform weights D (the supervised fit is then the plain Eq. (1) fit)
/// and Y_p the first `p` coordinate functions.
fn model_file(k: usize, p: usize) -> Vec<u8> {
    use flowmatch::descriptors::DescriptorOptions;
    use flowmatch::learn::model::{Model, ModelErrors, WeightsPer};
    let descriptors = DescriptorOptions::default();
    let q = descriptors.count();
    Model {
        descriptors,
        k,
        alpha: flowmatch::learn::LearnOptions::default().alpha,
        weights_per: WeightsPer::Column,
        weights: vec![1.0; q],
        p,
        y_basis: (0..k * p)
            .map(|i| if i / p == i % p { 1.0 } else { 0.0 })
            .collect(),
        y_eigenvalues: vec![0.0; p],
        training: vec!["capsule".into(), "bent capsule".into()],
        validation: vec![],
        errors: ModelErrors {
            training_pairs: 2,
            training_uniform: 1.0,
            training: 1.0,
            validation_pairs: 0,
            validation_uniform: None,
            validation: None,
        },
        iterations: 0,
        stop: flowmatch::flow::lbfgs::StopReason::GradientTolerance,
    }
    .to_bytes()
}

both_stores!(models_upload_list_get_delete_and_jobs_use_them);
/// `/v1/models`: upload (a corrupted or foreign file is 422 `invalid_model`), list, get; a job
/// naming a model runs with it (the supervised C) and reports it; a model of another k is 422
/// `model_mismatch` at POST; a model named by an unfinished job cannot be deleted.
fn models_upload_list_get_delete_and_jobs_use_them(env: &Env) {
    let spec = spec();
    // The stage delay keeps the job unfinished while the delete is tried.
    let s = Server::start(env, &["--debug-stage-delay-ms", "300"]);
    let octet = [("content-type", "application/octet-stream")];
    let file = model_file(20, 10);
    let up = s.req("POST", "/v1/models", &octet, &file);
    assert_eq!(up.status, 201, "{}", up.text());
    conforms(&spec, "POST", "/v1/models", &up);
    let m = up.json();
    let mid = m["id"].as_str().unwrap().to_string();
    assert_eq!(
        up.header("location"),
        Some(format!("/v1/models/{mid}").as_str())
    );
    assert_eq!((m["k"].as_u64(), m["p"].as_u64()), (Some(20), Some(10)));
    assert_eq!(m["file_size"].as_u64(), Some(file.len() as u64));
    assert!(
        m.get("y_basis").is_none(),
        "the view leaves Y_p to the file"
    );
    let got = s.get(&format!("/v1/models/{mid}"));
    conforms(&spec, "GET", "/v1/models/{id}", &got);
    assert_eq!(got.json(), m);
    let list = s.get("/v1/models");
    conforms(&spec, "GET", "/v1/models", &list);
    assert_eq!(list.json()["total"], 1);
    assert_eq!(list.json()["items"][0]["id"], mid.as_str());

    // Corrupted (one changed digit in the body), truncated, foreign, wrong media type.
    let mut bad = file.clone();
    let at = bad.iter().rposition(|b| b.is_ascii_digit()).unwrap();
    bad[at] = if bad[at] == b'1' { b'2' } else { b'1' };
    for (bytes, needle) in [
        (&bad[..], "checksum mismatch"),
        (&file[..file.len() - 2], "checksum mismatch"),
        (&off_bytes(&icosphere(0))[..], "not a flowmatch model file"),
    ] {
        let r = s.req("POST", "/v1/models", &octet, bytes);
        let v = problem(&spec, "POST", "/v1/models", &r, 422, "invalid_model");
        assert!(v["detail"].as_str().unwrap().contains(needle), "{v}");
    }
    let r = s.req(
        "POST",
        "/v1/models",
        &[("content-type", "text/plain")],
        &file,
    );
    problem(
        &spec,
        "POST",
        "/v1/models",
        &r,
        415,
        "unsupported_media_type",
    );
    assert_eq!(s.get("/v1/models").json()["total"], 1);

    let (src, tgt) = pair();
    let a = s.upload(&src);
    let b = s.upload(&tgt);
    let (aid, bid) = (a["id"].as_str().unwrap(), b["id"].as_str().unwrap());
    let mut body = job_body(aid, bid, src.n_vertices());
    body["model"] = json!(mid);
    // Another k: refused before anything is queued, naming both values.
    let mut other_k = body.clone();
    other_k["options"]["k"] = json!(30);
    let r = s.post_json("/v1/jobs", &other_k);
    let v = problem(&spec, "POST", "/v1/jobs", &r, 422, "model_mismatch");
    let detail = v["detail"].as_str().unwrap();
    assert!(
        detail.contains("k = 20") && detail.contains("options.k = 30"),
        "{v}"
    );
    let mut unknown = body.clone();
    unknown["model"] = json!("no-such-model");
    let r = s.post_json("/v1/jobs", &unknown);
    problem(&spec, "POST", "/v1/jobs", &r, 422, "unknown_model");
    assert_eq!(s.get("/v1/jobs").json()["total"], 0);

    let r = s.post_json("/v1/jobs", &body);
    assert_eq!(r.status, 202, "{}", r.text());
    conforms(&spec, "POST", "/v1/jobs", &r);
    assert_eq!(r.json()["model"], mid.as_str());
    let id = r.json()["id"].as_str().unwrap().to_string();
    let d = s.req("DELETE", &format!("/v1/models/{mid}"), &[], b"");
    problem(&spec, "DELETE", "/v1/models/{id}", &d, 409, "model_in_use");
    let j = s.wait_job(&id, Duration::from_secs(240));
    assert_eq!(j["status"], "succeeded", "{j}");
    assert_eq!(j["model"], mid.as_str());
    let res = s.get(&format!("/v1/jobs/{id}/result")).json();
    assert_eq!(
        res["functional_map"]["chosen"], "supervised",
        "{}",
        res["functional_map"]
    );
    assert_eq!(
        res["map"]["face"].as_array().unwrap().len(),
        src.n_vertices()
    );

    // Finished: the model can go; the job keeps naming it.
    let d = s.req("DELETE", &format!("/v1/models/{mid}"), &[], b"");
    assert_eq!(d.status, 204, "{}", d.text());
    let g = s.get(&format!("/v1/models/{mid}"));
    problem(&spec, "GET", "/v1/models/{id}", &g, 404, "model_not_found");
    let d = s.req("DELETE", &format!("/v1/models/{mid}"), &[], b"");
    problem(
        &spec,
        "DELETE",
        "/v1/models/{id}",
        &d,
        404,
        "model_not_found",
    );
    assert_eq!(s.get("/v1/models").json()["total"], 0);
    assert_eq!(
        s.get(&format!("/v1/jobs/{id}")).json()["model"],
        mid.as_str()
    );
    let r = s.post_json("/v1/jobs", &body);
    problem(&spec, "POST", "/v1/jobs", &r, 422, "unknown_model");
}

/// `flowmatch keys ARGS` on the env's database; (stdout, stderr), asserting success.
fn keys_cmd(env: &Env, args: &[&str]) -> (String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_flowmatch"))
        .arg("keys")
        .args(args)
        .args(env.args().iter().take(4))
        .env("FLOWMATCH_LOG", "warn")
        .output()
        .expect("run flowmatch keys");
    let (o, e) = (
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    );
    assert!(out.status.success(), "keys {args:?}: {e}");
    (o, e)
}

both_stores!(api_keys_scope_meshes_jobs_and_models_to_their_owner);
/// `--auth required`: no key or a bad or revoked one is 401; another owner's mesh, job or model
/// is 404 (and unknown to a job body); lists show one's own rows; an admin key sees all;
/// Idempotency-Keys are per owner. Jobs are queued, not run (`--max-concurrent-jobs 0`).
fn api_keys_scope_meshes_jobs_and_models_to_their_owner(env: &Env) {
    let spec = spec();
    let key = |name: &str, admin: bool| {
        let mut a = vec!["create", "--name", name];
        if admin {
            a.push("--admin");
        }
        let (out, err) = keys_cmd(env, &a);
        let k = out.trim().to_string();
        assert!(k.starts_with("fmk_") && k.len() == 68, "{out:?}");
        // stderr: "created user key ID (name); ..."
        let id = err.split_whitespace().nth(3).unwrap().to_string();
        (k, id)
    };
    let (alice, _) = key("alice", false);
    let (bob, bob_id) = key("bob", false);
    let (root, _) = key("root", true);
    let s = Server::start(env, &["--auth", "required", "--max-concurrent-jobs", "0"]);
    let h = |k: &str| format!("Bearer {k}");
    let (ha, hb, hr) = (h(&alice), h(&bob), h(&root));
    let get = |path: &str, auth: &str| s.req("GET", path, &[("authorization", auth)], b"");

    // No key, a malformed header, an unknown key: 401 problem+json with WWW-Authenticate.
    let r = s.get("/v1/meshes");
    problem(&spec, "GET", "/v1/meshes", &r, 401, "unauthorized");
    assert!(r.header("www-authenticate").unwrap().starts_with("Bearer"));
    for bad in ["Basic abc", "Bearer fmk_0000"] {
        let r = get("/v1/jobs", bad);
        problem(&spec, "GET", "/v1/jobs", &r, 401, "unauthorized");
    }
    assert_eq!(
        s.get("/healthz").status,
        200,
        "operational routes stay open"
    );

    let up = |auth: &str, m: &Mesh| {
        let r = s.req(
            "POST",
            "/v1/meshes",
            &[("content-type", "model/x-off"), ("authorization", auth)],
            &off_bytes(m),
        );
        assert_eq!(r.status, 201, "{}", r.text());
        r.json()["id"].as_str().unwrap().to_string()
    };
    let (src, tgt) = pair();
    let a1 = up(&ha, &src);
    let a2 = up(&ha, &tgt);
    let b1 = up(&hb, &src);
    // Another owner's mesh is not found, by every route.
    for (m, p) in [
        ("GET", format!("/v1/meshes/{a1}")),
        ("GET", format!("/v1/meshes/{a1}/file")),
        ("DELETE", format!("/v1/meshes/{a1}")),
    ] {
        let r = s.req(m, &p, &[("authorization", &hb)], b"");
        let pattern = if p.ends_with("/file") {
            "/v1/meshes/{id}/file"
        } else {
            "/v1/meshes/{id}"
        };
        problem(&spec, m, pattern, &r, 404, "mesh_not_found");
    }
    let list = |path: &str, auth: &str| {
        let r = get(path, auth);
        assert_eq!(r.status, 200, "{}", r.text());
        let v = r.json();
        let ids: Vec<String> = v["items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x["id"].as_str().unwrap().to_string())
            .collect();
        assert_eq!(v["total"], ids.len());
        ids
    };
    assert_eq!(list("/v1/meshes", &ha), [a1.clone(), a2.clone()]);
    assert_eq!(list("/v1/meshes", &hb), [b1.as_str()]);
    assert_eq!(list("/v1/meshes", &hr).len(), 3);
    assert_eq!(get(&format!("/v1/meshes/{a1}"), &hr).status, 200);

    // Jobs: a job on another owner's mesh is refused as naming an unknown mesh.
    let post = |auth: &str, body: &Value, idem: Option<&str>| {
        let mut hs = vec![
            ("content-type", "application/json"),
            ("authorization", auth),
        ];
        if let Some(k) = idem {
            hs.push(("idempotency-key", k));
        }
        s.req("POST", "/v1/jobs", &hs, body.to_string().as_bytes())
    };
    let n = src.n_vertices();
    let r = post(&hb, &job_body(&a1, &b1, n), None);
    problem(&spec, "POST", "/v1/jobs", &r, 422, "unknown_mesh");
    let r = post(&ha, &job_body(&a1, &a2, n), Some("same"));
    assert_eq!(r.status, 202, "{}", r.text());
    let ja = r.json()["id"].as_str().unwrap().to_string();
    // The same Idempotency-Key from another owner makes that owner's own job.
    let r = post(&hb, &job_body(&b1, &b1, n), Some("same"));
    assert_eq!(r.status, 202, "{}", r.text());
    assert!(r.header("idempotent-replayed").is_none());
    let jb = r.json()["id"].as_str().unwrap().to_string();
    assert_ne!(ja, jb);
    let r = post(&ha, &job_body(&a1, &a2, n), Some("same"));
    assert_eq!(r.json()["id"], ja.as_str(), "alice's replay is hers");
    for (m, p, pattern) in [
        ("GET", format!("/v1/jobs/{ja}"), "/v1/jobs/{id}"),
        (
            "GET",
            format!("/v1/jobs/{ja}/result"),
            "/v1/jobs/{id}/result",
        ),
        (
            "POST",
            format!("/v1/jobs/{ja}/cancel"),
            "/v1/jobs/{id}/cancel",
        ),
    ] {
        let r = s.req(m, &p, &[("authorization", &hb)], b"");
        problem(&spec, m, pattern, &r, 404, "job_not_found");
    }
    assert_eq!(
        get(&format!("/v1/jobs/{ja}"), &ha).json()["status"],
        "enqueued"
    );
    assert_eq!(list("/v1/jobs", &ha), [ja.as_str()]);
    assert_eq!(list("/v1/jobs?status=enqueued", &hb), [jb.as_str()]);
    assert_eq!(list("/v1/jobs", &hr), [ja.clone(), jb.clone()]);

    // Models likewise.
    let r = s.req(
        "POST",
        "/v1/models",
        &[
            ("content-type", "application/octet-stream"),
            ("authorization", &ha),
        ],
        &model_file(20, 10),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    let ma = r.json()["id"].as_str().unwrap().to_string();
    let r = get(&format!("/v1/models/{ma}"), &hb);
    problem(&spec, "GET", "/v1/models/{id}", &r, 404, "model_not_found");
    let r = s.req(
        "DELETE",
        &format!("/v1/models/{ma}"),
        &[("authorization", &hb)],
        b"",
    );
    problem(
        &spec,
        "DELETE",
        "/v1/models/{id}",
        &r,
        404,
        "model_not_found",
    );
    assert!(list("/v1/models", &hb).is_empty());
    assert_eq!(list("/v1/models", &ha), [ma.as_str()]);
    let mut body = job_body(&b1, &b1, n);
    body["model"] = json!(ma);
    let r = post(&hb, &body, None);
    problem(&spec, "POST", "/v1/jobs", &r, 422, "unknown_model");

    // A revoked key is refused from then on; its rows stay (the admin still sees them).
    let (listed, _) = keys_cmd(env, &["list"]);
    assert_eq!(listed.lines().count(), 3, "{listed}");
    keys_cmd(env, &["revoke", &bob_id]);
    let r = get("/v1/meshes", &hb);
    problem(&spec, "GET", "/v1/meshes", &r, 401, "unauthorized");
    let (listed, _) = keys_cmd(env, &["list"]);
    assert!(
        listed
            .lines()
            .any(|l| l.starts_with(&bob_id) && l.contains("revoked")),
        "{listed}"
    );
    assert_eq!(get(&format!("/v1/jobs/{jb}"), &hr).status, 200);
}

/// CORS (`--cors-origin`): a browser's preflight from a listed origin passes without a key (even
/// with `--auth required`), allowing Authorization and Idempotency-Key; answers expose Location,
/// ETag, Retry-After and X-Request-Id; another origin gets no CORS headers; without
/// `--cors-origin` there are none; an origin with a path is refused at start-up.
#[test]
fn cors_preflight_passes_and_headers_are_exposed() {
    let env = Env::sqlite();
    let (key, _) = keys_cmd(&env, &["create", "--name", "web"]);
    let key = key.trim().to_string();
    let origin = "https://app.example.org";
    let s = Server::start(
        &env,
        &[
            "--auth",
            "required",
            "--cors-origin",
            &format!("{origin},http://localhost:3000"),
        ],
    );
    let pre = s.req(
        "OPTIONS",
        "/v1/jobs",
        &[
            ("origin", origin),
            ("access-control-request-method", "POST"),
            (
                "access-control-request-headers",
                "authorization, content-type, idempotency-key",
            ),
        ],
        b"",
    );
    assert_eq!(pre.status, 200, "{}", pre.text());
    assert_eq!(pre.header("access-control-allow-origin"), Some(origin));
    let methods = pre
        .header("access-control-allow-methods")
        .unwrap()
        .to_ascii_lowercase();
    assert!(
        methods.contains("post") && methods.contains("delete"),
        "{methods}"
    );
    let allowed = pre
        .header("access-control-allow-headers")
        .unwrap()
        .to_ascii_lowercase();
    for h in ["authorization", "content-type", "idempotency-key"] {
        assert!(allowed.contains(h), "{h} not in {allowed}");
    }
    // A real request from the page: the key, and the headers the page may read.
    let bearer = format!("Bearer {key}");
    let up = s.req(
        "POST",
        "/v1/meshes",
        &[
            ("origin", origin),
            ("authorization", &bearer),
            ("content-type", "model/x-off"),
        ],
        &off_bytes(&icosphere(1)),
    );
    assert_eq!(up.status, 201, "{}", up.text());
    assert_eq!(up.header("access-control-allow-origin"), Some(origin));
    let exposed = up
        .header("access-control-expose-headers")
        .unwrap()
        .to_ascii_lowercase();
    for h in ["location", "etag", "retry-after", "x-request-id"] {
        assert!(exposed.contains(h), "{h} not in {exposed}");
    }
    // Another origin: no CORS headers (the browser blocks the page).
    let other = s.req(
        "OPTIONS",
        "/v1/jobs",
        &[
            ("origin", "https://evil.example"),
            ("access-control-request-method", "POST"),
        ],
        b"",
    );
    assert!(other.header("access-control-allow-origin").is_none());
    drop(s);
    let plain = Server::start(&Env::sqlite(), &[]);
    let r = plain.req(
        "OPTIONS",
        "/v1/jobs",
        &[
            ("origin", origin),
            ("access-control-request-method", "POST"),
        ],
        b"",
    );
    assert!(r.header("access-control-allow-origin").is_none());
    assert_eq!(r.status, 405);
    let out = Command::new(env!("CARGO_BIN_EXE_flowmatch"))
        .args([
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--cors-origin",
            "https://a.example/app",
        ])
        .args(Env::sqlite().args())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--cors-origin"));
}

both_stores!(a_training_job_learns_a_model_that_jobs_can_use);
/// `POST /v1/models` with a JSON body: a training job on the queue (kind `learn`) over two
/// uploaded poses with the identity map; once it has succeeded its model is
/// `/v1/models/{job id}`, learned at the asked k and p from those meshes, and a matching job
/// can use it. Bad training bodies are refused before anything is queued.
fn a_training_job_learns_a_model_that_jobs_can_use(env: &Env) {
    let spec = spec();
    let s = Server::start(env, &[]);
    let (src, tgt) = pair();
    let a = s.upload(&src)["id"].as_str().unwrap().to_string();
    let b = s.upload(&tgt)["id"].as_str().unwrap().to_string();
    let other = s.upload(&icosphere(2))["id"].as_str().unwrap().to_string();
    let train = |body: &Value| {
        s.req(
            "POST",
            "/v1/models",
            &[("content-type", "application/json")],
            body.to_string().as_bytes(),
        )
    };
    for (body, status, code) in [
        (
            json!({"meshes": [a], "ground_truth": "identity"}),
            422,
            "invalid_request",
        ),
        (
            json!({"meshes": [a, other], "ground_truth": "identity", "k": 12, "p": 6}),
            422,
            "invalid_ground_truth",
        ),
        (
            json!({"meshes": [a, b], "ground_truth": {"template": [[0, 1], [0]]}, "k": 12}),
            422,
            "invalid_ground_truth",
        ),
        (
            json!({"meshes": [a, b], "ground_truth": "identity", "k": 100000}),
            422,
            "invalid_options",
        ),
        (
            json!({"meshes": [a, b], "ground_truth": "identity", "k": 12, "p": 13}),
            422,
            "invalid_options",
        ),
        (
            json!({"meshes": [a, "nope"], "ground_truth": "identity"}),
            422,
            "unknown_mesh",
        ),
        (
            json!({"meshes": [a, b], "ground_truth": "identity", "colour": 1}),
            422,
            "unknown_field",
        ),
    ] {
        let r = train(&body);
        problem(&spec, "POST", "/v1/models", &r, status, code);
    }
    assert_eq!(s.get("/v1/jobs").json()["total"], 0);
    let body = json!({
        "meshes": [a, b],
        "ground_truth": "identity",
        "k": 20,
        "p": 10,
        "learn": {"max_iters": 15}
    });
    let r = train(&body);
    assert_eq!(r.status, 202, "{}", r.text());
    conforms(&spec, "POST", "/v1/models", &r);
    let id = r.json()["id"].as_str().unwrap().to_string();
    assert_eq!(r.json()["kind"], "learn");
    assert_eq!(
        r.header("location"),
        Some(format!("/v1/jobs/{id}").as_str())
    );
    let j = s.wait_job(&id, Duration::from_secs(240));
    assert_eq!(j["status"], "succeeded", "{j}");
    conforms(
        &spec,
        "GET",
        "/v1/jobs/{id}",
        &s.get(&format!("/v1/jobs/{id}")),
    );
    assert_eq!(j["model"], id.as_str());
    assert_eq!(j["result"], format!("/v1/models/{id}"));
    let r = s.get(&format!("/v1/jobs/{id}/result"));
    problem(
        &spec,
        "GET",
        "/v1/jobs/{id}/result",
        &r,
        409,
        "result_unavailable",
    );
    let m = s.get(&format!("/v1/models/{id}"));
    conforms(&spec, "GET", "/v1/models/{id}", &m);
    let m = m.json();
    assert_eq!((m["k"].as_u64(), m["p"].as_u64()), (Some(20), Some(10)));
    assert_eq!(m["training"], json!([a, b]));
    assert_eq!(m["errors"]["training_pairs"], 2);
    let (u, l) = (
        m["errors"]["training_uniform"].as_f64().unwrap(),
        m["errors"]["training"].as_f64().unwrap(),
    );
    assert!(l <= u * (1.0 + 1e-9), "learned {l} vs uniform {u}");
    // The learned model serves a matching job.
    let mut job = job_body(&a, &b, src.n_vertices());
    job["model"] = json!(id);
    let r = s.post_json("/v1/jobs", &job);
    assert_eq!(r.status, 202, "{}", r.text());
    let jid = r.json()["id"].as_str().unwrap().to_string();
    let j = s.wait_job(&jid, Duration::from_secs(240));
    assert_eq!(j["status"], "succeeded", "{j}");
    assert_eq!(j["kind"], "match");
    let res = s.get(&format!("/v1/jobs/{jid}/result")).json();
    assert_eq!(res["functional_map"]["chosen"], "supervised");
}

both_stores!(a_job_past_its_deadline_fails_with_timeout);
/// `--job-timeout-s`: a job still running at its deadline (the stage delay keeps it running) is
/// stopped and `failed` with code `timeout`; the next job runs.
fn a_job_past_its_deadline_fails_with_timeout(env: &Env) {
    let spec = spec();
    let s = Server::start(
        env,
        &["--job-timeout-s", "1.5", "--debug-stage-delay-ms", "20000"],
    );
    let (src, tgt) = pair();
    let a = s.upload(&src);
    let b = s.upload(&tgt);
    let body = job_body(
        a["id"].as_str().unwrap(),
        b["id"].as_str().unwrap(),
        src.n_vertices(),
    );
    let t0 = Instant::now();
    let id = post_job(&s, &body);
    let j = s.wait_job(&id, Duration::from_secs(60));
    let waited = t0.elapsed();
    assert_eq!(j["status"], "failed", "{j}");
    assert_eq!(j["error"]["code"], "timeout", "{j}");
    assert!(
        j["error"]["message"]
            .as_str()
            .unwrap()
            .contains("--job-timeout-s")
    );
    assert!(j["canceled_by"].is_null());
    assert!(waited >= Duration::from_millis(1400), "{waited:?}");
    assert!(waited < Duration::from_secs(15), "{waited:?}");
    conforms(
        &spec,
        "GET",
        "/v1/jobs/{id}",
        &s.get(&format!("/v1/jobs/{id}")),
    );
    let next = post_job(&s, &body);
    s.wait_status(&next, "processing", Duration::from_secs(30));
}

/// A second `flowmatch serve` on the data directory of a running one (SQLite) refuses to start,
/// naming the holder; once the first has stopped (even killed) the directory is free again.
#[test]
fn a_second_serve_on_the_same_data_directory_exits_naming_the_holder() {
    let env = Env::sqlite();
    let mut first = Server::start(&env, &[]);
    let t0 = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_flowmatch"))
        .args(["serve", "--addr", "127.0.0.1:0"])
        .args(env.args())
        .output()
        .unwrap();
    assert!(t0.elapsed() < Duration::from_secs(20));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let pid = first.child.id().to_string();
    assert!(
        err.contains("is in use by another flowmatch serve") && err.contains(&pid),
        "{err}"
    );
    assert_eq!(
        first.get("/healthz").status,
        200,
        "the first one is unharmed"
    );
    first.kill();
    let again = Server::start(&env, &[]);
    assert_eq!(again.get("/healthz").status, 200);
}

/// `--max-connections 1`: while one connection is open, a second is not served (it waits in the
/// backlog); it is served once the first closes.
#[test]
fn connections_beyond_the_cap_wait_until_one_closes() {
    let env = Env::sqlite();
    let s = Server::start(&env, &["--max-connections", "1"]);
    let idle = TcpStream::connect(&s.addr).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let mut second = TcpStream::connect(&s.addr).unwrap();
    second
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .unwrap();
    second
        .set_read_timeout(Some(Duration::from_millis(800)))
        .unwrap();
    let mut buf = [0u8; 64];
    let waited = second.read(&mut buf);
    assert!(
        matches!(&waited, Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut)),
        "served while the cap was reached: {waited:?}"
    );
    drop(idle);
    second
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut out = Vec::new();
    second.read_to_end(&mut out).unwrap();
    let text = String::from_utf8_lossy(&out);
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
}

/// `--upload-timeout-s`: a client trickling an upload (a few bytes every 0.3 s: never idle for
/// `--read-timeout-s`) is cut off at the total deadline with 408 `request_timeout`.
#[test]
fn a_trickling_upload_is_cut_off_at_its_deadline() {
    let env = Env::sqlite();
    let s = Server::start(&env, &["--upload-timeout-s", "2", "--read-timeout-s", "30"]);
    let mut c = TcpStream::connect(&s.addr).unwrap();
    c.write_all(
        b"POST /v1/meshes HTTP/1.1\r\nHost: x\r\nContent-Type: model/x-off\r\n\
          Content-Length: 100000\r\nConnection: close\r\n\r\nOFF\n",
    )
    .unwrap();
    let mut writer = c.try_clone().unwrap();
    let t0 = Instant::now();
    let trickle = std::thread::spawn(move || {
        for _ in 0..60 {
            std::thread::sleep(Duration::from_millis(300));
            if writer.write_all(b"0 ").is_err() {
                break;
            }
        }
    });
    c.set_read_timeout(Some(Duration::from_secs(15))).unwrap();
    let mut out = Vec::new();
    let _ = c.read_to_end(&mut out);
    let took = t0.elapsed();
    let text = String::from_utf8_lossy(&out);
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(
        text.contains("request_timeout") && text.contains("--upload-timeout-s"),
        "{text}"
    );
    assert!(
        took >= Duration::from_millis(1800) && took < Duration::from_secs(10),
        "{took:?}"
    );
    drop(c);
    trickle.join().unwrap();
    assert_eq!(s.get("/healthz").status, 200);
}

/// `--max-faces` / `--max-vertices` are enforced while the upload is parsed (422
/// `mesh_too_large` naming the count, the limit and its flag), and `--max-concurrent-parses 1`
/// makes a second upload wait for the first one's parse slot (`--debug-parse-delay-ms` holds
/// each slot 1.5 s): the second is answered after both parses, the gauge
/// `flowmatch_upload_parses_waiting` shows it waiting meanwhile.
#[test]
fn uploads_are_capped_while_parsed_and_wait_for_a_parse_slot() {
    let spec = spec();
    let env = Env::sqlite();
    let s = Server::start(
        &env,
        &[
            "--max-faces",
            "79",
            "--max-concurrent-parses",
            "1",
            "--debug-parse-delay-ms",
            "1500",
        ],
    );
    let off = write_mesh_bytes(&icosphere(1), MeshFormat::Off);
    let r = s.req(
        "POST",
        "/v1/meshes",
        &[("content-type", "model/x-off")],
        &off,
    );
    let p = problem(&spec, "POST", "/v1/meshes", &r, 422, "mesh_too_large");
    assert_eq!(
        p["detail"],
        "upload: line 2: the header announces 80 faces; the limit is 79 faces (--max-faces)"
    );
    let small = write_mesh_bytes(&icosphere(0), MeshFormat::Off);
    let t0 = Instant::now();
    let uploads: Vec<_> = (0..2)
        .map(|_| {
            let (addr, body) = (s.addr.clone(), small.clone());
            std::thread::spawn(move || {
                let r = request(
                    &addr,
                    "POST",
                    "/v1/meshes",
                    &[("content-type", "model/x-off")],
                    &body,
                );
                (r.status, t0.elapsed())
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(700));
    let waiting = metric(&s.get("/metrics").text(), "flowmatch_upload_parses_waiting");
    assert_eq!(
        waiting, 1.0,
        "one upload parses, the other waits for the slot"
    );
    let mut took: Vec<Duration> = uploads
        .into_iter()
        .map(|u| {
            let (status, t) = u.join().unwrap();
            assert_eq!(status, 201);
            t
        })
        .collect();
    took.sort();
    assert!(took[0] >= Duration::from_millis(1400), "{took:?}");
    assert!(
        took[1] >= Duration::from_millis(2900),
        "the second parse ran after the first: {took:?}"
    );
    assert_eq!(
        metric(&s.get("/metrics").text(), "flowmatch_upload_parses_waiting"),
        0.0
    );
}

/// The body of a job on two 12-vertex icospheres (never run: the servers of the quota test
/// have no job slots).
fn small_job(a: &str, b: &str) -> Value {
    json!({"source": a, "target": b, "initial_map": {"vertex": identity(12)},
           "options": {"k": 6, "fields": 4}})
}

both_stores!(quotas_and_free_space_are_checked_before_work);
/// `--quota-bytes`, `--quota-meshes` (507) and `--quota-jobs` (429 + Retry-After; a replay of
/// a known Idempotency-Key still answered) per owner, and `--min-free-bytes` (507
/// `insufficient_storage` for uploads and jobs), each answered as problem+json naming the quota.
fn quotas_and_free_space_are_checked_before_work(env: &Env) {
    let spec = spec();
    let off = write_mesh_bytes(&icosphere(0), MeshFormat::Off);
    let len = off.len();
    let upload = |s: &Server| {
        s.req(
            "POST",
            "/v1/meshes",
            &[("content-type", "model/x-off")],
            &off,
        )
    };
    let quota = (2 * len + len / 2).to_string();
    let mut s = Server::start(
        env,
        &[
            "--quota-bytes",
            &quota,
            "--quota-jobs",
            "1",
            "--max-concurrent-jobs",
            "0",
        ],
    );
    let a = upload(&s).json()["id"].as_str().unwrap().to_string();
    let b = upload(&s).json()["id"].as_str().unwrap().to_string();
    let r = upload(&s);
    let p = problem(&spec, "POST", "/v1/meshes", &r, 507, "quota_bytes_exceeded");
    assert_eq!(
        p["detail"],
        format!(
            "this owner stores {} bytes; {len} more would exceed the quota of {quota} bytes \
             (--quota-bytes)",
            2 * len
        )
    );
    let body = small_job(&a, &b).to_string();
    let post = |key: &str| {
        s.req(
            "POST",
            "/v1/jobs",
            &[
                ("content-type", "application/json"),
                ("idempotency-key", key),
            ],
            body.as_bytes(),
        )
    };
    let first = post("q1");
    assert_eq!(first.status, 202, "{}", first.text());
    let r = post("q2");
    let p = problem(&spec, "POST", "/v1/jobs", &r, 429, "quota_jobs_exceeded");
    assert!(
        p["detail"].as_str().unwrap().contains("--quota-jobs"),
        "{p}"
    );
    assert_eq!(r.header("retry-after"), Some("5"));
    assert_eq!(post("q1").status, 202, "a replay is not a new job");
    let id = first.json()["id"].as_str().unwrap().to_string();
    assert_eq!(
        s.req("POST", &format!("/v1/jobs/{id}/cancel"), &[], b"")
            .status,
        202
    );
    assert_eq!(
        post("q2").status,
        202,
        "the canceled job is no longer in flight"
    );
    s.kill();
    let mut s = Server::start(env, &["--quota-meshes", "2"]);
    let r = upload(&s);
    let p = problem(
        &spec,
        "POST",
        "/v1/meshes",
        &r,
        507,
        "quota_meshes_exceeded",
    );
    assert_eq!(
        p["detail"],
        "this owner has 2 meshes, the quota is 2 (--quota-meshes); delete one first"
    );
    s.kill();
    let s = Server::start(env, &["--min-free-bytes", "18446744073709551615"]);
    let r = upload(&s);
    let p = problem(&spec, "POST", "/v1/meshes", &r, 507, "insufficient_storage");
    assert!(
        p["detail"].as_str().unwrap().contains("--min-free-bytes"),
        "{p}"
    );
    let r = s.post_json("/v1/jobs", &small_job(&a, &b));
    problem(&spec, "POST", "/v1/jobs", &r, 507, "insufficient_storage");
    let m = s.get("/metrics").text();
    assert!(metric(&m, "flowmatch_data_dir_free_bytes") > 0.0);
}

/// The final quota check and the insert of the row it admits are one step per owner: six
/// uploads at once against the one mesh left by `--quota-meshes 2`, each held 0.8 s in its parse
/// slot (all six pass the early check before any of them has a row), give one 201 and five 507
/// `quota_meshes_exceeded`; eight jobs posted at once against `--quota-jobs 1` give one 202.
#[test]
fn concurrent_requests_of_one_owner_cannot_overshoot_a_quota() {
    let spec = spec();
    let env = Env::sqlite();
    let s = Server::start(
        &env,
        &[
            "--quota-meshes",
            "2",
            "--quota-jobs",
            "1",
            "--max-concurrent-parses",
            "8",
            "--debug-parse-delay-ms",
            "800",
            "--max-concurrent-jobs",
            "0",
        ],
    );
    let first = s.upload(&icosphere(0))["id"].as_str().unwrap().to_string();
    let off = write_mesh_bytes(&icosphere(0), MeshFormat::Off);
    let racers: Vec<_> = (0..6)
        .map(|_| {
            let (addr, body) = (s.addr.clone(), off.clone());
            std::thread::spawn(move || {
                request(
                    &addr,
                    "POST",
                    "/v1/meshes",
                    &[("content-type", "model/x-off")],
                    &body,
                )
            })
        })
        .collect();
    let answers: Vec<Resp> = racers.into_iter().map(|t| t.join().unwrap()).collect();
    let created: Vec<&Resp> = answers.iter().filter(|r| r.status == 201).collect();
    assert_eq!(
        created.len(),
        1,
        "{:?}",
        answers.iter().map(|r| r.status).collect::<Vec<_>>()
    );
    for r in answers.iter().filter(|r| r.status != 201) {
        problem(&spec, "POST", "/v1/meshes", r, 507, "quota_meshes_exceeded");
    }
    assert_eq!(s.get("/v1/meshes").json()["total"], 2);
    let second = created[0].json()["id"].as_str().unwrap().to_string();
    let body = small_job(&first, &second).to_string();
    let posts: Vec<_> = (0..8)
        .map(|_| {
            let (addr, body) = (s.addr.clone(), body.clone());
            std::thread::spawn(move || {
                request(
                    &addr,
                    "POST",
                    "/v1/jobs",
                    &[("content-type", "application/json")],
                    body.as_bytes(),
                )
            })
        })
        .collect();
    let answers: Vec<Resp> = posts.into_iter().map(|t| t.join().unwrap()).collect();
    let statuses: Vec<u16> = answers.iter().map(|r| r.status).collect();
    assert_eq!(
        statuses.iter().filter(|&&c| c == 202).count(),
        1,
        "{statuses:?}"
    );
    for r in answers.iter().filter(|r| r.status != 202) {
        problem(&spec, "POST", "/v1/jobs", r, 429, "quota_jobs_exceeded");
    }
    assert_eq!(s.get("/v1/jobs").json()["total"], 1);
}

both_stores!(retention_prunes_finished_jobs_and_their_results_and_keeps_meshes);
/// `--retain-days 0.00005` (4.3 s): a succeeded job and its result file are deleted a few
/// seconds after it finished (the housekeeping runs every second at this retention), its
/// meshes and their files are kept.
fn retention_prunes_finished_jobs_and_their_results_and_keeps_meshes(env: &Env) {
    let (src, tgt) = pair();
    let s = Server::start(env, &["--retain-days", "0.00005"]);
    let a = s.upload(&src);
    let b = s.upload(&tgt);
    let (aid, bid) = (a["id"].as_str().unwrap(), b["id"].as_str().unwrap());
    let id = post_job(&s, &job_body(aid, bid, src.n_vertices()));
    let job = s.wait_job(&id, Duration::from_secs(120));
    assert_eq!(job["status"], "succeeded", "{job}");
    // The job duration histogram has it.
    let text = s.get("/metrics").text();
    let d = "flowmatch_job_duration_seconds";
    let count = format!("{d}_count{{kind=\"match\",status=\"succeeded\"}}");
    assert_eq!(metric(&text, &count), 1.0);
    assert!(
        metric(
            &text,
            &format!("{d}_sum{{kind=\"match\",status=\"succeeded\"}}")
        ) > 0.0
    );
    let r = s.get(&format!("/v1/jobs/{id}/result"));
    assert_eq!(r.status, 200);
    let hash = r.header("etag").unwrap().trim_matches('"').to_string();
    let result_file = env.dir.path().join("results").join(format!("{hash}.json"));
    assert!(result_file.exists(), "{}", result_file.display());
    let t0 = Instant::now();
    while s.get(&format!("/v1/jobs/{id}")).status != 404 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "job {id} not pruned"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let t1 = Instant::now();
    while result_file.exists() {
        assert!(t1.elapsed() < Duration::from_secs(5), "result not pruned");
        std::thread::sleep(Duration::from_millis(100));
    }
    for m in [&a, &b] {
        let id = m["id"].as_str().unwrap();
        assert_eq!(s.get(&format!("/v1/meshes/{id}")).status, 200);
        assert_eq!(s.get(&format!("/v1/meshes/{id}/file")).status, 200);
    }
}

/// The start-up sweep removes objects of the blob store that no row refers to once they are
/// an hour old (an orphan mesh file, result and eigenbasis), and keeps younger orphans,
/// referenced files and the eigenbases of a stored mesh's content.
#[test]
fn the_start_up_sweep_removes_old_orphans_only() {
    let env = Env::sqlite();
    let mut s = Server::start(&env, &[]);
    let m = s.upload(&icosphere(1));
    s.kill();
    let root = env.dir.path();
    let old = |rel: &str| {
        let p = root.join(rel);
        std::fs::write(&p, b"orphan").unwrap();
        std::fs::File::options()
            .write(true)
            .open(&p)
            .unwrap()
            .set_modified(std::time::SystemTime::now() - Duration::from_secs(7200))
            .unwrap();
        p
    };
    let content = m["content_hash"].as_str().unwrap();
    let orphans = [
        old("meshes/0123abcd"),
        old("results/4567cdef.json"),
        old("bases/v2/89abef01-k20-cotan.bin"),
    ];
    let kept = [
        old(&format!("bases/v2/{content}-k20-cotan.bin")),
        root.join("meshes").join(m["file_hash"].as_str().unwrap()),
    ];
    let young = root.join("meshes/fedcba98");
    std::fs::write(&young, b"young orphan").unwrap();
    let s = Server::start(&env, &[]);
    let t0 = Instant::now();
    while orphans.iter().any(|p| p.exists()) {
        assert!(t0.elapsed() < Duration::from_secs(10), "orphans not swept");
        std::thread::sleep(Duration::from_millis(100));
    }
    for p in kept.iter().chain([&young]) {
        assert!(p.exists(), "{} was removed", p.display());
    }
    let text = s.get("/metrics").text();
    assert_eq!(metric(&text, "flowmatch_orphans_removed_total"), 3.0);
}

/// `/metrics`: the request latency histogram per method and route pattern (`unmatched` for no
/// route), and the age of the oldest enqueued job (0 when none waits).
#[test]
fn metrics_have_latency_per_route_and_the_oldest_enqueued_age() {
    let env = Env::sqlite();
    let s = Server::start(&env, &["--max-concurrent-jobs", "0"]);
    let text = s.get("/metrics").text();
    assert_eq!(
        metric(&text, "flowmatch_queue_oldest_enqueued_seconds"),
        0.0
    );
    let a = s.upload(&icosphere(0))["id"].as_str().unwrap().to_string();
    let b = s.upload(&icosphere(0))["id"].as_str().unwrap().to_string();
    for _ in 0..3 {
        assert_eq!(s.get(&format!("/v1/meshes/{a}")).status, 200);
    }
    assert_eq!(s.get("/no/such/route").status, 404);
    assert_eq!(s.post_json("/v1/jobs", &small_job(&a, &b)).status, 202);
    std::thread::sleep(Duration::from_millis(1100));
    let text = s.get("/metrics").text();
    let h = "flowmatch_http_request_duration_seconds";
    assert_eq!(
        metric(
            &text,
            &format!("{h}_count{{method=\"GET\",route=\"/v1/meshes/{{id}}\"}}")
        ),
        3.0
    );
    assert_eq!(
        metric(
            &text,
            &format!("{h}_count{{method=\"GET\",route=\"unmatched\"}}")
        ),
        1.0
    );
    assert_eq!(
        metric(
            &text,
            &format!("{h}_bucket{{method=\"POST\",route=\"/v1/meshes\",le=\"+Inf\"}}")
        ),
        2.0
    );
    // Cumulative buckets: each bound counts at most the next one's observations.
    let buckets: Vec<f64> = text
        .lines()
        .filter(|l| {
            l.starts_with(&format!(
                "{h}_bucket{{method=\"GET\",route=\"/v1/meshes/{{id}}\""
            ))
        })
        .map(|l| l.rsplit(' ').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(buckets.len(), 15, "14 bounds and +Inf");
    assert!(buckets.windows(2).all(|w| w[0] <= w[1]), "{buckets:?}");
    assert_eq!(buckets.last(), Some(&3.0));
    let age = metric(&text, "flowmatch_queue_oldest_enqueued_seconds");
    assert!((1.0..30.0).contains(&age), "{age}");
}
