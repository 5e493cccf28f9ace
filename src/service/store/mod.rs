//! The store: meshes, jobs and models in SQLite (the default, [`sqlite`]) or PostgreSQL ([`postgres`],
//! selected by a `postgres://` or `postgresql://` database URL). Both apply their own migrations
//! (`migrations/sqlite/`, `migrations/postgres/`) at start-up and give the API the same rows:
//! times are RFC 3339 UTC strings with milliseconds, durations seconds.
//!
//! The jobs table is the durable queue. [`Store`] dispatches the calls of the API to its
//! backend (the methods are documented on the backends, which keep the same names and
//! meanings); claiming and finishing jobs differ (one process on SQLite, leases on PostgreSQL)
//! and go through [`crate::service::queue::Queue`].

pub mod leases;
pub mod postgres;
pub mod sqlite;
pub mod testdb;

use crate::service::task::{CanceledBy, JobStatus};
use sqlx::FromRow;

/// Default Idempotency-Key lifetime: 24 hours.
pub const DEFAULT_KEY_TTL_S: u64 = 24 * 3600;

#[derive(Clone, Debug, FromRow)]
pub struct MeshRow {
    pub id: String,
    pub created_at: String,
    pub format: String,
    pub file_hash: String,
    pub file_size: i64,
    pub content_hash: String,
    pub vertices: i64,
    pub faces: i64,
    pub report: String,
    /// The API key id that uploaded it (`None` with `--auth off`).
    pub owner: Option<String>,
}

#[derive(Clone, Debug, FromRow)]
pub struct JobRow {
    pub seq: i64,
    pub id: String,
    pub status: JobStatus,
    pub source_id: String,
    pub target_id: String,
    pub request: String,
    pub request_hash: String,
    pub idempotency_key: Option<String>,
    pub enqueued_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
    pub attempts: i64,
    pub error_code: Option<String>,
    pub error_message: Option<String>,
    pub canceled_by: Option<CanceledBy>,
    pub result_hash: Option<String>,
    pub result_size: Option<i64>,
    pub duration_s: Option<f64>,
    /// PostgreSQL: the stage and fraction a worker's heartbeat last stored (always `None` on
    /// SQLite, whose single process keeps them in memory).
    pub stage: Option<String>,
    pub progress: Option<f64>,
    /// The model the job uses (`model` of its body).
    pub model_id: Option<String>,
    /// The API key id that posted it (`None` with `--auth off`).
    pub owner: Option<String>,
    /// `match` (two meshes, `request` a [`crate::service::request::JobRequest`]) or `learn` (a
    /// training job, `request` a [`crate::service::request::TrainRequest`]).
    pub kind: String,
}

/// A job to insert ([`Store::insert_job`]).
#[derive(Clone, Debug)]
pub struct NewJob<'a> {
    pub id: &'a str,
    pub source_id: &'a str,
    pub target_id: &'a str,
    /// The canonical body (JSON) and its hash.
    pub request: &'a str,
    pub request_hash: &'a str,
    pub idempotency_key: Option<&'a str>,
    pub model_id: Option<&'a str>,
    pub owner: Option<&'a str>,
    /// `match` or `learn` ([`JobRow::kind`]).
    pub kind: &'a str,
}

impl<'a> NewJob<'a> {
    /// A matching job without a model or owner.
    pub fn new(
        id: &'a str,
        source_id: &'a str,
        target_id: &'a str,
        request: &'a str,
        request_hash: &'a str,
        idempotency_key: Option<&'a str>,
    ) -> NewJob<'a> {
        NewJob {
            id,
            source_id,
            target_id,
            request,
            request_hash,
            idempotency_key,
            model_id: None,
            owner: None,
            kind: "match",
        }
    }
}

/// An uploaded model: the file is in the blob store under its hash, `summary` is the model's
/// description without D and Y_p (JSON, [`crate::service::http::models`]).
#[derive(Clone, Debug, FromRow)]
pub struct ModelRow {
    pub id: String,
    pub created_at: String,
    pub file_hash: String,
    pub file_size: i64,
    pub k: i64,
    pub p: i64,
    pub summary: String,
    /// The API key id that uploaded it (`None` with `--auth off`).
    pub owner: Option<String>,
}

/// An API key as listed (never its text; the store keeps its hash only).
#[derive(Clone, Debug, FromRow)]
pub struct ApiKeyRow {
    pub id: String,
    pub name: String,
    pub admin: bool,
    pub created_at: String,
    pub revoked_at: Option<String>,
}

/// Outcome of [`Store::delete_model`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Deleted {
    /// No such row.
    NotFound,
    /// An enqueued or processing job uses it: not deleted.
    InUse,
    /// Deleted; `Some(hash)` when no other row refers to its file any more.
    Done(Option<String>),
}

/// Outcome of [`Store::insert_job`].
pub enum Inserted {
    New(JobRow),
    /// A job with the same Idempotency-Key already exists.
    Existing(JobRow),
    /// The job's model does not exist (deleted since it was looked up): not inserted.
    ModelMissing,
    /// The job's source or target mesh does not exist (deleted since it was looked up; the
    /// foreign key `jobs.source_mesh` / `target_mesh` refused the insert): not inserted.
    MeshMissing,
}

/// What one owner stores and runs, checked against the quotas ([`Store::usage`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Usage {
    /// Bytes of the owner's mesh files, model files and (matching) results.
    pub bytes: i64,
    pub meshes: i64,
    /// Enqueued and processing jobs.
    pub jobs_in_flight: i64,
}

/// The content addresses rows refer to ([`Store::referenced_blobs`]): what the orphan sweep
/// keeps.
#[derive(Clone, Debug, Default)]
pub struct Referenced {
    /// `meshes.file_hash`.
    pub mesh_files: std::collections::HashSet<String>,
    /// `meshes.content_hash` (the eigenbases' key).
    pub mesh_contents: std::collections::HashSet<String>,
    /// `models.file_hash`.
    pub model_files: std::collections::HashSet<String>,
    /// `jobs.result_hash` of matching jobs (a training job's result is its model file).
    pub results: std::collections::HashSet<String>,
}

/// Is `e` a foreign key violation (SQLite 787, PostgreSQL 23503)?
pub(crate) fn is_fk_violation(e: &sqlx::Error) -> bool {
    matches!(e, sqlx::Error::Database(d) if d.is_foreign_key_violation())
}

/// Which database a URL names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

impl Backend {
    /// `postgres://` and `postgresql://` are PostgreSQL; everything else is given to SQLite
    /// (which refuses what it cannot open).
    pub fn of_url(url: &str) -> Backend {
        if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            Backend::Postgres
        } else {
            Backend::Sqlite
        }
    }
}

#[derive(Clone, Debug)]
pub enum Store {
    Sqlite(sqlite::SqliteStore),
    Postgres(postgres::PgStore),
}

/// `each!(self, s => expr)`: evaluate `expr` with `s` bound to the backend.
macro_rules! each {
    ($self:expr, $s:ident => $e:expr) => {
        match $self {
            Store::Sqlite($s) => $e,
            Store::Postgres($s) => $e,
        }
    };
}

type R<T> = Result<T, sqlx::Error>;

impl Store {
    /// Connect to the database of `url` ([`Backend::of_url`]) and apply its migrations.
    pub async fn open(url: &str) -> R<Store> {
        Ok(match Backend::of_url(url) {
            Backend::Sqlite => Store::Sqlite(sqlite::SqliteStore::open(url).await?),
            Backend::Postgres => Store::Postgres(postgres::PgStore::open(url).await?),
        })
    }

    pub fn backend(&self) -> Backend {
        match self {
            Store::Sqlite(_) => Backend::Sqlite,
            Store::Postgres(_) => Backend::Postgres,
        }
    }

    /// Remember Idempotency-Keys for `seconds` after their job was enqueued (0: forever).
    pub fn with_key_ttl(self, seconds: f64) -> Store {
        match self {
            Store::Sqlite(s) => Store::Sqlite(s.with_key_ttl(seconds)),
            Store::Postgres(s) => Store::Postgres(s.with_key_ttl(seconds)),
        }
    }

    /// Close the connection pool (waits for connections in use to be returned).
    pub async fn close(&self) {
        each!(self, s => s.pool.close().await)
    }

    pub async fn ping(&self) -> R<()> {
        each!(self, s => s.ping().await)
    }

    pub async fn insert_mesh(&self, m: &MeshRow) -> R<MeshRow> {
        each!(self, s => s.insert_mesh(m).await)
    }

    pub async fn get_mesh(&self, id: &str) -> R<Option<MeshRow>> {
        each!(self, s => s.get_mesh(id).await)
    }

    /// Lists take the caller's scope: `Some(owner)` lists that owner's rows, `None` all.
    pub async fn list_meshes(
        &self,
        owner: Option<&str>,
        limit: i64,
        offset: i64,
    ) -> R<(Vec<MeshRow>, i64)> {
        each!(self, s => s.list_meshes(owner, limit, offset).await)
    }

    /// See [`sqlite::SqliteStore::delete_mesh`].
    pub async fn delete_mesh(&self, id: &str) -> R<Result<Option<Option<String>>, ()>> {
        each!(self, s => s.delete_mesh(id).await)
    }

    pub async fn insert_job(&self, j: &NewJob<'_>) -> R<Inserted> {
        each!(self, s => s.insert_job(j).await)
    }

    pub async fn insert_model(&self, m: &ModelRow) -> R<ModelRow> {
        each!(self, s => s.insert_model(m).await)
    }

    pub async fn get_model(&self, id: &str) -> R<Option<ModelRow>> {
        each!(self, s => s.get_model(id).await)
    }

    pub async fn list_models(
        &self,
        owner: Option<&str>,
        limit: i64,
        offset: i64,
    ) -> R<(Vec<ModelRow>, i64)> {
        each!(self, s => s.list_models(owner, limit, offset).await)
    }

    /// Store a key (its hash) for `keys create`.
    pub async fn insert_key(
        &self,
        id: &str,
        name: &str,
        key_hash: &str,
        admin: bool,
    ) -> R<ApiKeyRow> {
        each!(self, s => s.insert_key(id, name, key_hash, admin).await)
    }

    /// The key whose hash is `key_hash` (revoked or not).
    pub async fn key_by_hash(&self, key_hash: &str) -> R<Option<ApiKeyRow>> {
        each!(self, s => s.key_by_hash(key_hash).await)
    }

    /// Every key, oldest first.
    pub async fn list_keys(&self) -> R<Vec<ApiKeyRow>> {
        each!(self, s => s.list_keys().await)
    }

    /// Revoke an active key; `false` when there is none with this id.
    pub async fn revoke_key(&self, id: &str) -> R<bool> {
        each!(self, s => s.revoke_key(id).await)
    }

    /// See [`sqlite::SqliteStore::delete_model`].
    pub async fn delete_model(&self, id: &str) -> R<Deleted> {
        each!(self, s => s.delete_model(id).await)
    }

    pub async fn job_by_key(&self, key: &str) -> R<Option<JobRow>> {
        each!(self, s => s.job_by_key(key).await)
    }

    pub async fn get_job(&self, id: &str) -> R<Option<JobRow>> {
        each!(self, s => s.get_job(id).await)
    }

    pub async fn list_jobs(
        &self,
        owner: Option<&str>,
        status: Option<JobStatus>,
        limit: i64,
        offset: i64,
    ) -> R<(Vec<JobRow>, i64)> {
        each!(self, s => s.list_jobs(owner, status, limit, offset).await)
    }

    pub async fn queue_position(&self, seq: i64) -> R<i64> {
        each!(self, s => s.queue_position(seq).await)
    }

    pub async fn count_status(&self, status: JobStatus) -> R<i64> {
        each!(self, s => s.count_status(status).await)
    }

    pub async fn counts_by_status(&self) -> R<Vec<(JobStatus, i64)>> {
        each!(self, s => s.counts_by_status().await)
    }

    pub async fn cancel_enqueued(&self, id: &str) -> R<bool> {
        each!(self, s => s.cancel_enqueued(id).await)
    }

    /// Store a cancel request for a processing job (see [`sqlite::SqliteStore::request_cancel`]);
    /// `true` when the job is processing.
    pub async fn request_cancel(&self, id: &str) -> R<bool> {
        each!(self, s => s.request_cancel(id).await)
    }

    pub async fn cancel_requested(&self, id: &str) -> R<bool> {
        each!(self, s => s.cancel_requested(id).await)
    }

    /// What `owner` stores and runs (`None`: the rows made with `--auth off`, one owner).
    pub async fn usage(&self, owner: Option<&str>) -> R<Usage> {
        each!(self, s => s.usage(owner).await)
    }

    /// Retention: delete the jobs that finished more than `seconds` ago; returns the result
    /// hashes of the deleted matching jobs that no remaining job refers to.
    pub async fn prune_finished(&self, seconds: f64) -> R<(u64, Vec<String>)> {
        each!(self, s => s.prune_finished(seconds).await)
    }

    /// Every content address a row refers to (the same SQL on both backends).
    pub async fn referenced_blobs(&self) -> R<Referenced> {
        const MESH_FILES: &str = "SELECT DISTINCT file_hash FROM meshes";
        const CONTENTS: &str = "SELECT DISTINCT content_hash FROM meshes";
        const MODEL_FILES: &str = "SELECT DISTINCT file_hash FROM models";
        const RESULTS: &str = "SELECT DISTINCT result_hash FROM jobs \
            WHERE result_hash IS NOT NULL AND kind = 'match'";
        Ok(each!(self, s => {
            let all = |sql: &'static str| sqlx::query_scalar::<_, String>(sql).fetch_all(&s.pool);
            Referenced {
                mesh_files: all(MESH_FILES).await?.into_iter().collect(),
                mesh_contents: all(CONTENTS).await?.into_iter().collect(),
                model_files: all(MODEL_FILES).await?.into_iter().collect(),
                results: all(RESULTS).await?.into_iter().collect(),
            }
        }))
    }
}

#[cfg(test)]
mod tests;
