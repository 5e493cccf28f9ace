//! A scratch S3 server for tests: `s3s-fs` (crates.io; `.ci/run` installs it) on a free port with
//! a temporary root directory and one bucket. The binary is `FLOWMATCH_TEST_S3S_FS` or `s3s-fs`
//! on `PATH`; without either [`S3Server::start`] returns `None` and prints that the test was
//! skipped. When `FLOWMATCH_TEST_S3S_FS` is set, a server that does not start is a failure.

use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The variable naming the server binary.
pub const ENV: &str = "FLOWMATCH_TEST_S3S_FS";

const ACCESS_KEY: &str = "flowmatch-test";
const SECRET_KEY: &str = "flowmatch-test-secret";

/// A running `s3s-fs`, killed when dropped.
pub struct S3Server {
    child: Child,
    /// The server's root directory (removed on drop): one subdirectory per bucket, objects as
    /// files in it.
    pub root: PathBuf,
    pub bucket: String,
    /// `http://127.0.0.1:PORT`.
    pub endpoint: String,
}

impl S3Server {
    /// Start a server with bucket `bucket`; `None` (printed) when no binary is found.
    pub fn start(test: &str, bucket: &str) -> Option<S3Server> {
        let bin = match std::env::var(ENV) {
            Ok(b) if !b.is_empty() => PathBuf::from(b),
            _ => match find_on_path("s3s-fs") {
                Some(b) => b,
                None => {
                    eprintln!(
                        "{test}: S3 part skipped (no s3s-fs: set {ENV} or put it on PATH; \
                         `cargo install s3s-fs --locked --features binary`)"
                    );
                    return None;
                }
            },
        };
        let root =
            std::env::temp_dir().join(format!("flowmatch-s3-{}", uuid::Uuid::new_v4().simple()));
        std::fs::create_dir_all(root.join(bucket)).expect("bucket directory");
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let child = Command::new(&bin)
            .args(["--host", "127.0.0.1", "--port", &port.to_string()])
            .args(["--access-key", ACCESS_KEY, "--secret-key", SECRET_KEY])
            .arg(&root)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", bin.display()));
        let server = S3Server {
            child,
            root,
            bucket: bucket.to_string(),
            endpoint: format!("http://127.0.0.1:{port}"),
        };
        let t0 = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "s3s-fs did not listen on port {port} within 20 s"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        Some(server)
    }

    /// The `AWS_*` settings of a client of this server.
    pub fn env(&self) -> Vec<(String, String)> {
        [
            ("AWS_ACCESS_KEY_ID", ACCESS_KEY),
            ("AWS_SECRET_ACCESS_KEY", SECRET_KEY),
            ("AWS_REGION", "us-east-1"),
            ("AWS_ENDPOINT_URL", self.endpoint.as_str()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
    }

    /// `s3://BUCKET/PREFIX` (or `s3://BUCKET` for an empty prefix).
    pub fn url(&self, prefix: &str) -> String {
        if prefix.is_empty() {
            format!("s3://{}", self.bucket)
        } else {
            format!("s3://{}/{prefix}", self.bucket)
        }
    }
}

impl Drop for S3Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

fn find_on_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}
