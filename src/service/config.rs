//! Service configuration: one struct per process kind, read from flags and `FLOWMATCH_*`
//! environment variables. Every field has a default so `flowmatch serve` works with no
//! configuration. [`WorkerConfig`] is what computes jobs: all of `flowmatch worker`'s settings,
//! and the part of `flowmatch serve`'s ([`Config::worker`]) its in-process executor uses.

use super::auth::{AuthMode, is_loopback};
use super::store::Backend;
use std::path::PathBuf;

/// Configuration of the computing side: `flowmatch worker`, and `flowmatch serve`'s executor.
#[derive(clap::Args, Debug, Clone)]
pub struct WorkerConfig {
    /// Data directory: the SQLite file (by default), uploads in progress, and, without
    /// `--blob-store`, the blob store itself.
    #[arg(long, env = "FLOWMATCH_DATA_DIR", default_value = "flowmatch-data")]
    pub data_dir: PathBuf,
    /// Blob store of meshes, results and eigenbases, shared by all processes of a deployment:
    /// `s3://BUCKET[/PREFIX]` (credentials, region and `AWS_ENDPOINT_URL` from the usual
    /// `AWS_*` variables) or `file:///DIR` (default: the data directory).
    #[arg(long, env = "FLOWMATCH_BLOB_STORE")]
    pub blob_store: Option<String>,
    /// Database URL: `sqlite://FILE` or `postgres://USER@HOST:PORT/DB` (default:
    /// `sqlite://<data-dir>/flowmatch.db`). Worker processes need PostgreSQL.
    #[arg(long, env = "FLOWMATCH_DATABASE_URL")]
    pub database_url: Option<String>,
    /// Total rayon threads for job computation (default: available cores).
    #[arg(long, env = "FLOWMATCH_WORKERS")]
    pub workers: Option<usize>,
    /// Jobs computed at the same time (each gets `workers / max_concurrent_jobs` threads);
    /// 0 accepts and queues jobs without running them.
    #[arg(long, env = "FLOWMATCH_MAX_CONCURRENT_JOBS", default_value_t = 1)]
    pub max_concurrent_jobs: usize,
    /// In-memory eigenbasis cache budget in bytes (LRU).
    #[arg(long, env = "FLOWMATCH_CACHE_BYTES", default_value_t = 1 << 30)]
    pub cache_bytes: u64,
    /// In-memory budget in bytes of the targets' field sets (vector-field basis + operators
    /// D_i, reused by later jobs on the same target; LRU; 0 keeps none).
    #[arg(long, env = "FLOWMATCH_FIELD_CACHE_BYTES", default_value_t = 1 << 29)]
    pub field_cache_bytes: u64,
    /// Most bytes of eigenbases persisted in the blob store (`bases/v2/`); beyond it the least
    /// recently used are removed (recomputed when needed again). Default 8 GiB; 0 = no limit.
    #[arg(long, env = "FLOWMATCH_BASIS_DISK_BUDGET_BYTES", default_value_t = 8 << 30)]
    pub basis_disk_budget_bytes: u64,
    /// On shutdown, seconds to let running jobs finish before they are re-enqueued.
    #[arg(long, env = "FLOWMATCH_SHUTDOWN_GRACE_S", default_value_t = 10)]
    pub shutdown_grace_s: u64,
    /// PostgreSQL only: seconds a claimed job's lease lasts without a heartbeat (renewed every
    /// second while it runs; default 10). A job whose lease expired (its process was killed) is
    /// put back in the queue by the next worker that looks.
    #[arg(long, env = "FLOWMATCH_LEASE_S")]
    pub lease_s: Option<f64>,
    /// A job that has been started this many times without finishing (PostgreSQL: its lease
    /// expired each time; SQLite: the process stopped during each, found at start-up) is failed
    /// with code `too_many_attempts` instead of re-enqueued (default 3).
    #[arg(long, env = "FLOWMATCH_MAX_ATTEMPTS")]
    pub max_attempts: Option<i64>,
    /// Seconds a job may run (each attempt, from its start); past it the job is stopped and
    /// `failed` with code `timeout`. Default: no deadline.
    #[arg(long, env = "FLOWMATCH_JOB_TIMEOUT_S")]
    pub job_timeout_s: Option<f64>,
    /// Log format: `text` or `json` (one JSON object per line, with the request id).
    #[arg(long, env = "FLOWMATCH_LOG_FORMAT", default_value = "text", value_parser = ["text", "json"])]
    pub log_format: String,
    /// Test aid: sleep this many milliseconds at every stage change of a job (0 = off). Used by
    /// the integration tests and scripts/ to keep a job `processing` long enough to cancel or
    /// kill it, and to measure the queue with jobs that wait rather than compute.
    #[arg(
        long,
        env = "FLOWMATCH_DEBUG_STAGE_DELAY_MS",
        default_value_t = 0,
        hide = true
    )]
    pub debug_stage_delay_ms: u64,
    /// Test aid: abort the process (as a crash would) when it starts the job with this id.
    #[arg(long, env = "FLOWMATCH_DEBUG_ABORT_JOB", hide = true)]
    pub debug_abort_job: Option<String>,
}

/// `serve --compute`: run jobs in this process, or leave them to `flowmatch worker` processes.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compute {
    On,
    Off,
}

/// Configuration of `flowmatch serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct Config {
    /// Address to listen on (`127.0.0.1:0` picks a free port; the bound address is printed).
    #[arg(long, env = "FLOWMATCH_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: String,
    /// `off`: the API alone, jobs are computed by `flowmatch worker` processes on the same
    /// PostgreSQL database (refused with SQLite).
    #[arg(long, env = "FLOWMATCH_COMPUTE", value_enum, default_value_t = Compute::On)]
    pub compute: Compute,
    /// Maximum number of enqueued jobs; beyond it `POST /v1/jobs` answers 503 + Retry-After.
    #[arg(long, env = "FLOWMATCH_QUEUE_BOUND", default_value_t = 1000)]
    pub queue_bound: usize,
    /// Maximum size of a mesh upload in bytes (default 512 MiB).
    #[arg(long, env = "FLOWMATCH_MAX_UPLOAD_BYTES", default_value_t = 512 << 20)]
    pub max_upload_bytes: u64,
    /// Maximum size of a JSON request body in bytes (job creation).
    #[arg(long, env = "FLOWMATCH_MAX_JSON_BYTES", default_value_t = 64 << 20)]
    pub max_json_bytes: usize,
    /// Maximum number of vertices of an uploaded mesh, as read (the reader stops at the first
    /// vertex over it; OFF and PLY at a header announcing more).
    #[arg(long, env = "FLOWMATCH_MAX_VERTICES", default_value_t = 500_000)]
    pub max_vertices: usize,
    /// Maximum number of faces (triangles, after fan triangulation of polygons) of an uploaded
    /// mesh, enforced while it is read like `--max-vertices`.
    #[arg(long, env = "FLOWMATCH_MAX_FACES", default_value_t = 1_500_000)]
    pub max_faces: usize,
    /// Uploads parsed at the same time (each holds its file in memory while it is read and
    /// validated; more wait for a slot, their bodies already on disk). Default 2.
    #[arg(long, env = "FLOWMATCH_MAX_CONCURRENT_PARSES", default_value_t = 2)]
    pub max_concurrent_parses: usize,
    /// Seconds a client may take to send request headers, and between two body chunks.
    #[arg(long, env = "FLOWMATCH_READ_TIMEOUT_S", default_value_t = 30)]
    pub read_timeout_s: u64,
    /// Seconds a mesh upload may take in total (a client sending a byte now and then, never
    /// idle for `--read-timeout-s`, is cut off here with 408).
    #[arg(long, env = "FLOWMATCH_UPLOAD_TIMEOUT_S", default_value_t = 900)]
    pub upload_timeout_s: u64,
    /// Most client connections open at once; past it new connections wait in the listen
    /// backlog until one closes (idle ones close after `--read-timeout-s`).
    #[arg(long, env = "FLOWMATCH_MAX_CONNECTIONS", default_value_t = 1024)]
    pub max_connections: usize,
    /// Seconds a non-upload request may take in total.
    #[arg(long, env = "FLOWMATCH_REQUEST_TIMEOUT_S", default_value_t = 60)]
    pub request_timeout_s: u64,
    /// Seconds an `Idempotency-Key` is remembered after its job was enqueued (default 24 h;
    /// 0 = forever). After that the same key makes a new job.
    #[arg(long, env = "FLOWMATCH_IDEMPOTENCY_TTL_S", default_value_t = 86_400)]
    pub idempotency_ttl_s: u64,
    /// API keys on the `/v1/` routes: `required` (`Authorization: Bearer KEY`, keys from
    /// `flowmatch keys create`; every mesh, job and model belongs to its key) or `off`. Default:
    /// `off` when `--addr` is a loopback address (only this machine can connect), `required`
    /// on any other address.
    #[arg(long, env = "FLOWMATCH_AUTH", value_enum)]
    pub auth: Option<AuthMode>,
    /// Origins allowed to call the API from a browser (CORS), e.g.
    /// `--cors-origin https://app.example.org`; repeat or comma-separate for several, `*` for
    /// any. None: no CORS headers (same-origin pages only, like the embedded viewer).
    #[arg(long, env = "FLOWMATCH_CORS_ORIGIN", value_delimiter = ',')]
    pub cors_origin: Vec<String>,
    /// Test aid: sleep this many milliseconds in every upload's parse slot (0 = off), to
    /// observe `--max-concurrent-parses`.
    #[arg(
        long,
        env = "FLOWMATCH_DEBUG_PARSE_DELAY_MS",
        default_value_t = 0,
        hide = true
    )]
    pub debug_parse_delay_ms: u64,
    /// Per owner (API key; `--auth off` rows are one owner): most bytes stored (its mesh
    /// files, model files and results); an upload over it is 507 `quota_bytes_exceeded`.
    /// Default: none.
    #[arg(long, env = "FLOWMATCH_QUOTA_BYTES")]
    pub quota_bytes: Option<u64>,
    /// Per owner: most meshes; one more upload is 507 `quota_meshes_exceeded`. Default: none.
    #[arg(long, env = "FLOWMATCH_QUOTA_MESHES")]
    pub quota_meshes: Option<u64>,
    /// Per owner: most jobs enqueued or processing; one more is 429 `quota_jobs_exceeded`
    /// with Retry-After. Default: none.
    #[arg(long, env = "FLOWMATCH_QUOTA_JOBS")]
    pub quota_jobs: Option<u64>,
    /// Bytes to keep free on the data directory's file system: an upload or job that would
    /// leave less is 507 `insufficient_storage` (default 1 GiB; 0 = no check).
    #[arg(long, env = "FLOWMATCH_MIN_FREE_BYTES", default_value_t = 1 << 30)]
    pub min_free_bytes: u64,
    /// Delete jobs (and results only they refer to) this many days after they finished;
    /// meshes and models are kept. Fractions allowed. Default: keep everything.
    #[arg(long, env = "FLOWMATCH_RETAIN_DAYS")]
    pub retain_days: Option<f64>,
    #[command(flatten)]
    pub limits: JobLimits,
    #[command(flatten)]
    pub worker: WorkerConfig,
}

/// Limits of one job, checked at `POST /v1/jobs` before it is queued (422 `job_too_large`,
/// naming the limit): caps on options, and an estimate of the job's memory from the mesh sizes
/// ([`JobLimits::estimate_bytes`]).
#[derive(clap::Args, Debug, Clone)]
pub struct JobLimits {
    /// Largest `options.k` (basis size) a job may ask for.
    #[arg(long, env = "FLOWMATCH_MAX_K", default_value_t = 500)]
    pub max_k: usize,
    /// Largest `options.fields` (vector fields of the flow basis).
    #[arg(long, env = "FLOWMATCH_MAX_FIELDS", default_value_t = 1000)]
    pub max_fields: usize,
    /// Largest `options.max_iters` (optimiser iterations).
    #[arg(long, env = "FLOWMATCH_MAX_ITERS", default_value_t = 10_000)]
    pub max_iters: usize,
    /// Largest estimated memory of one job in bytes (default 8 GiB).
    #[arg(long, env = "FLOWMATCH_MAX_JOB_BYTES", default_value_t = 8 << 30)]
    pub max_job_bytes: u64,
}

impl Default for JobLimits {
    fn default() -> Self {
        JobLimits {
            max_k: 500,
            max_fields: 1000,
            max_iters: 10_000,
            max_job_bytes: 8 << 30,
        }
    }
}

impl WorkerConfig {
    /// Defaults, as `flowmatch worker` with no flags and no environment.
    pub fn with_data_dir(data_dir: PathBuf) -> WorkerConfig {
        WorkerConfig {
            data_dir,
            blob_store: None,
            database_url: None,
            workers: None,
            max_concurrent_jobs: 1,
            cache_bytes: 1 << 30,
            field_cache_bytes: 1 << 29,
            basis_disk_budget_bytes: 8 << 30,
            shutdown_grace_s: 10,
            lease_s: None,
            max_attempts: None,
            job_timeout_s: None,
            log_format: "text".into(),
            debug_stage_delay_ms: 0,
            debug_abort_job: None,
        }
    }

    pub fn database_url(&self) -> String {
        self.database_url
            .clone()
            .unwrap_or_else(|| format!("sqlite://{}", self.data_dir.join("flowmatch.db").display()))
    }

    /// `--lease-s` or its default, 10 s.
    pub fn lease_s(&self) -> f64 {
        self.lease_s.unwrap_or(10.0)
    }

    /// `--max-attempts` or its default, 3.
    pub fn max_attempts(&self) -> i64 {
        self.max_attempts.unwrap_or(3)
    }

    /// Settings that cannot work: a lease that is not a positive number of seconds, fewer than
    /// one attempt, or lease settings given to a SQLite store (which has no leases).
    pub fn check(&self) -> Result<(), String> {
        let lease = self.lease_s();
        if !(lease.is_finite() && lease > 0.0) {
            return Err(format!(
                "--lease-s = {lease}: must be a positive number of seconds"
            ));
        }
        if self.max_attempts() < 1 {
            return Err(format!(
                "--max-attempts = {}: must be at least 1",
                self.max_attempts()
            ));
        }
        if let Some(t) = self.job_timeout_s
            && !(t.is_finite() && t > 0.0)
        {
            return Err(format!(
                "--job-timeout-s = {t}: must be a positive number of seconds"
            ));
        }
        let sqlite = Backend::of_url(&self.database_url()) == Backend::Sqlite;
        if sqlite && self.lease_s.is_some() {
            return Err(
                "--lease-s applies to a PostgreSQL store only (SQLite has one process and no leases)"
                    .into(),
            );
        }
        Ok(())
    }

    pub fn workers(&self) -> usize {
        self.workers.unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
    }

    /// Rayon threads given to each concurrently running job.
    pub fn threads_per_job(&self) -> usize {
        (self.workers() / self.max_concurrent_jobs.max(1)).max(1)
    }
}

impl Config {
    /// `--retain-days` in seconds.
    pub fn retain_s(&self) -> Option<f64> {
        self.retain_days.map(|d| d * 86_400.0)
    }

    /// Settings of `serve` that cannot work (`--retain-days` not a positive number).
    pub fn check(&self) -> Result<(), String> {
        if let Some(d) = self.retain_days
            && !(d.is_finite() && d > 0.0)
        {
            return Err(format!(
                "--retain-days = {d}: must be a positive number of days"
            ));
        }
        Ok(())
    }

    /// `--auth`, or its default for `--addr` (`off` on loopback, `required` elsewhere).
    pub fn auth_mode(&self) -> AuthMode {
        self.auth.unwrap_or(if is_loopback(&self.addr) {
            AuthMode::Off
        } else {
            AuthMode::Required
        })
    }

    /// Defaults, as `flowmatch serve` with no flags and no environment (but a free port).
    pub fn with_data_dir(data_dir: PathBuf) -> Config {
        Config {
            addr: "127.0.0.1:0".into(),
            compute: Compute::On,
            queue_bound: 1000,
            max_upload_bytes: 512 << 20,
            max_json_bytes: 64 << 20,
            max_vertices: 500_000,
            max_faces: 1_500_000,
            max_concurrent_parses: 2,
            read_timeout_s: 30,
            max_connections: 1024,
            upload_timeout_s: 900,
            request_timeout_s: 60,
            idempotency_ttl_s: 86_400,
            auth: None,
            cors_origin: Vec::new(),
            debug_parse_delay_ms: 0,
            quota_bytes: None,
            quota_meshes: None,
            quota_jobs: None,
            min_free_bytes: 1 << 30,
            retain_days: None,
            limits: JobLimits::default(),
            worker: WorkerConfig::with_data_dir(data_dir),
        }
    }
}
