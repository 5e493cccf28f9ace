//! The SQLite store (sqlx), the default: meshes and jobs in one file. Migrations in
//! `migrations/sqlite/` are applied at start-up.
//!
//! The jobs table is the durable queue: a job is claimed atomically with
//! `UPDATE ... WHERE seq = (SELECT ... LIMIT 1) RETURNING` (SQLite serialises writers), and jobs
//! left `processing` by a crash are put back to `enqueued` by
//! [`SqliteStore::requeue_processing`] at start-up.

use super::{
    ApiKeyRow, DEFAULT_KEY_TTL_S, Deleted, Inserted, JobRow, MeshRow, ModelRow, NewJob, Usage,
    is_fk_violation,
};
use crate::service::errors::Code;
use crate::service::task::{CanceledBy, JobStatus};
use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use std::str::FromStr;
use std::time::Duration;

/// SQL assembled only from the constants of this module (never from input): audited as safe.
macro_rules! sql {
    ($($t:tt)*) => {
        sqlx::AssertSqlSafe(format!($($t)*))
    };
}

/// RFC 3339 UTC timestamp with milliseconds, computed by SQLite.
const NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')";

#[derive(Clone, Debug)]
pub struct SqliteStore {
    pub pool: SqlitePool,
    /// Seconds an Idempotency-Key is remembered after its job was enqueued (0: forever).
    key_ttl_s: f64,
}

const JOB_COLS: &str = "seq, id, status, source_id, target_id, request, request_hash, \
    idempotency_key, enqueued_at, started_at, finished_at, attempts, error_code, error_message, \
    canceled_by, result_hash, result_size, \
    (julianday(finished_at) - julianday(started_at)) * 86400.0 AS duration_s, \
    NULL AS stage, NULL AS progress, model_id, owner, kind";

impl SqliteStore {
    /// Connect (creating the SQLite file if needed) and apply the migrations.
    pub async fn open(url: &str) -> Result<SqliteStore, sqlx::Error> {
        let opts = SqliteConnectOptions::from_str(url)?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(8)
            .connect_with(opts)
            .await?;
        sqlx::migrate!("./migrations/sqlite").run(&pool).await?;
        Ok(SqliteStore {
            pool,
            key_ttl_s: DEFAULT_KEY_TTL_S as f64,
        })
    }

    /// Remember Idempotency-Keys for `seconds` after their job was enqueued (0: forever).
    pub fn with_key_ttl(mut self, seconds: f64) -> SqliteStore {
        self.key_ttl_s = seconds;
        self
    }

    /// SQLite date modifier for the key cutoff (`now - ttl`), e.g. `-86400 seconds`.
    fn key_cutoff(&self) -> String {
        if self.key_ttl_s > 0.0 {
            format!("-{} seconds", self.key_ttl_s)
        } else {
            // Forever: a cutoff before any timestamp.
            "-1000000 days".to_string()
        }
    }

    pub async fn ping(&self) -> Result<(), sqlx::Error> {
        sqlx::query_scalar::<_, i64>("SELECT 1")
            .fetch_one(&self.pool)
            .await
            .map(|_| ())
    }

    // ---- meshes ----

    pub async fn insert_mesh(&self, m: &MeshRow) -> Result<MeshRow, sqlx::Error> {
        sqlx::query_as::<_, MeshRow>(sql!(
            "INSERT INTO meshes (id, created_at, format, file_hash, file_size, content_hash, \
             vertices, faces, report, owner) VALUES (?, {NOW}, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING *"
        ))
        .bind(&m.id)
        .bind(&m.format)
        .bind(&m.file_hash)
        .bind(m.file_size)
        .bind(&m.content_hash)
        .bind(m.vertices)
        .bind(m.faces)
        .bind(&m.report)
        .bind(&m.owner)
        .fetch_one(&self.pool)
        .await
    }

    pub async fn get_mesh(&self, id: &str) -> Result<Option<MeshRow>, sqlx::Error> {
        sqlx::query_as::<_, MeshRow>("SELECT * FROM meshes WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await
    }

    /// A page of meshes, oldest first, and the total count.
    pub async fn list_meshes(
        &self,
        owner: Option<&str>,
        limit: i64,
        offset: i64,
    ) -> Result<(Vec<MeshRow>, i64), sqlx::Error> {
        let rows = sqlx::query_as::<_, MeshRow>(
            "SELECT * FROM meshes WHERE (?1 IS NULL OR owner = ?1) \
             ORDER BY created_at, id LIMIT ?2 OFFSET ?3",
        )
        .bind(owner)
        .bind(limit)
        .bind(offset)
        .fetch_all(&self.pool)
        .await?;
        let total = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM meshes WHERE (?1 IS NULL OR owner = ?1)",
        )
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        Ok((rows, total))
    }

    /// Delete a mesh unless an unfinished job uses it. `Ok(Err(()))` = in use;
    /// `Ok(Ok(Some(file_hash)))` = deleted and its file is no longer referenced.
    pub async fn delete_mesh(
        &self,
        id: &str,
    ) -> Result<Result<Option<Option<String>>, ()>, sqlx::Error> {
        let mut tx = self.pool.begin().await?;
        let in_use = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM jobs WHERE status IN (?2, ?3) \
             AND (source_id = ?1 OR target_id = ?1)",
        )
        .bind(id)
        .bind(JobStatus::Enqueued)
        .bind(JobStatus::Processing)
        .fetch_one(&mut *tx)
        .await?;
        if in_use > 0 {
            return Ok(Err(()));
        }
        // The foreign keys of unfinished jobs refuse the delete too (a job inserted after the
        // count above).
        let hash = match sqlx::query_scalar::<_, String>(
            "DELETE FROM meshes WHERE id = ? RETURNING file_hash",
        )
        .bind(id)
        .fetch_optional(&mut *tx)
        .await
        {
            Err(e) if is_fk_violation(&e) => return Ok(Err(())),
            r => r?,
        };
        let Some(hash) = hash else {
            return Ok(Ok(None));
        };
        let others =
            sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM meshes WHERE file_hash = ?")
                .bind(&hash)
                .fetch_one(&mut *tx)
                .await?;
        tx.commit().await?;
        Ok(Ok(Some(if others == 0 { Some(hash) } else { None })))
    }

    // ---- models ----

    pub async fn insert_model(&self, m: &ModelRow) -> Result<ModelRow, sqlx::Error> {
        sqlx::query_as::<_, ModelRow>(sql!(
            "INSERT INTO models (id, created_at, file_hash, file_size, k, p, summary, owner) \
             VALUES (?, {NOW}, ?, ?, ?, ?, ?, ?) RETURNING *"
        ))
        .bind(&m.id)
        .bind(&m.file_hash)
        .bind(m.file_size)
        .bind(m.k)
        .bind(m.p)
        .bind(&m.summary)
        .bind(&m.owner)
        .fetch_one(&self.pool)
        .await
    }

    pub async fn get_model(&self, id: &str) -> Result<Option<ModelRow>, sqlx::Error> {
        sqlx::query_as::<_, ModelRow>("SELECT * FROM models WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await
    }

    /// A page of models, oldest first, and the total count.
    pub async fn list_models(
        &self,
        owner: Option<&str>,
        limit: i64,
        offset: i64,
    ) -> Result<(Vec<ModelRow>, i64), sqlx::Error> {
        let rows = sqlx::query_as::<_, ModelRow>(
            "SELECT * FROM models WHERE (?1 IS NULL OR owner = ?1) \
             ORDER BY created_at, id LIMIT ?2 OFFSET ?3",
        )
        .bind(owner)
        .bind(limit)
        .bind(offset)
        .fetch_all(&self.pool)
        .await?;
        let total = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM models WHERE (?1 IS NULL OR owner = ?1)",
        )
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        Ok((rows, total))
    }

    /// Delete a model unless an enqueued or processing job names it ([`Deleted::InUse`]); a
    /// finished job keeps its id (its result stays readable).
    pub async fn delete_model(&self, id: &str) -> Result<Deleted, sqlx::Error> {
        let mut tx = self.pool.begin().await?;
        let in_use = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM jobs WHERE status IN (?2, ?3) AND model_id = ?1",
        )
        .bind(id)
        .bind(JobStatus::Enqueued)
        .bind(JobStatus::Processing)
        .fetch_one(&mut *tx)
        .await?;
        if in_use > 0 {
            return Ok(Deleted::InUse);
        }
        // The foreign key `jobs.job_model` of unfinished jobs refuses the delete too (a job
        // inserted after the count above).
        let hash = match sqlx::query_scalar::<_, String>(
            "DELETE FROM models WHERE id = ? RETURNING file_hash",
        )
        .bind(id)
        .fetch_optional(&mut *tx)
        .await
        {
            Err(e) if is_fk_violation(&e) => return Ok(Deleted::InUse),
            r => r?,
        };
        let Some(hash) = hash else {
            return Ok(Deleted::NotFound);
        };
        let others =
            sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM models WHERE file_hash = ?")
                .bind(&hash)
                .fetch_one(&mut *tx)
                .await?;
        tx.commit().await?;
        Ok(Deleted::Done((others == 0).then_some(hash)))
    }

    // ---- API keys ----

    pub async fn insert_key(
        &self,
        id: &str,
        name: &str,
        key_hash: &str,
        admin: bool,
    ) -> Result<ApiKeyRow, sqlx::Error> {
        sqlx::query_as::<_, ApiKeyRow>(sql!(
            "INSERT INTO api_keys (id, name, key_hash, admin, created_at) \
             VALUES (?, ?, ?, ?, {NOW}) RETURNING id, name, admin, created_at, revoked_at"
        ))
        .bind(id)
        .bind(name)
        .bind(key_hash)
        .bind(admin)
        .fetch_one(&self.pool)
        .await
    }

    pub async fn key_by_hash(&self, key_hash: &str) -> Result<Option<ApiKeyRow>, sqlx::Error> {
        sqlx::query_as::<_, ApiKeyRow>(
            "SELECT id, name, admin, created_at, revoked_at FROM api_keys WHERE key_hash = ?",
        )
        .bind(key_hash)
        .fetch_optional(&self.pool)
        .await
    }

    pub async fn list_keys(&self) -> Result<Vec<ApiKeyRow>, sqlx::Error> {
        sqlx::query_as::<_, ApiKeyRow>(
            "SELECT id, name, admin, created_at, revoked_at FROM api_keys ORDER BY created_at, id",
        )
        .fetch_all(&self.pool)
        .await
    }

    pub async fn revoke_key(&self, id: &str) -> Result<bool, sqlx::Error> {
        let r = sqlx::query(sql!(
            "UPDATE api_keys SET revoked_at = {NOW} WHERE id = ? AND revoked_at IS NULL"
        ))
        .bind(id)
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected() == 1)
    }

    // ---- jobs ----

    /// Insert an enqueued job, or return the job that already has this Idempotency-Key.
    pub async fn insert_job(&self, j: &NewJob<'_>) -> Result<Inserted, sqlx::Error> {
        if let Some(key) = j.idempotency_key {
            // An expired key is forgotten: the request makes a new job.
            sqlx::query(sql!(
                "UPDATE jobs SET idempotency_key = NULL WHERE idempotency_key = ? \
                 AND enqueued_at < strftime('%Y-%m-%dT%H:%M:%fZ', 'now', ?)"
            ))
            .bind(key)
            .bind(self.key_cutoff())
            .execute(&self.pool)
            .await?;
            if let Some(j) = self.job_by_key(key).await? {
                return Ok(Inserted::Existing(j));
            }
        }
        // One statement: a model deleted meanwhile is not referred to.
        let res = sqlx::query_as::<_, JobRow>(sql!(
            "INSERT INTO jobs (id, status, source_id, target_id, request, request_hash, \
             idempotency_key, model_id, owner, kind, enqueued_at, source_mesh, target_mesh, \
             job_model) \
             SELECT ?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, {NOW}, ?3, ?4, ?8 \
             WHERE ?8 IS NULL OR EXISTS (SELECT 1 FROM models WHERE id = ?8) \
             RETURNING {JOB_COLS}"
        ))
        .bind(j.id)
        .bind(JobStatus::Enqueued)
        .bind(j.source_id)
        .bind(j.target_id)
        .bind(j.request)
        .bind(j.request_hash)
        .bind(j.idempotency_key)
        .bind(j.model_id)
        .bind(j.owner)
        .bind(j.kind)
        .fetch_optional(&self.pool)
        .await;
        match res {
            Ok(Some(j)) => Ok(Inserted::New(j)),
            Ok(None) => Ok(Inserted::ModelMissing),
            // A mesh or the model was deleted meanwhile (`source_mesh`, `target_mesh`,
            // `job_model`): which one, the model's row tells.
            Err(e) if is_fk_violation(&e) => match j.model_id {
                Some(m) if self.get_model(m).await?.is_none() => Ok(Inserted::ModelMissing),
                _ => Ok(Inserted::MeshMissing),
            },
            // Two requests with the same key raced: the other one won.
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => match j.idempotency_key {
                Some(key) => match self.job_by_key(key).await? {
                    Some(j) => Ok(Inserted::Existing(j)),
                    None => Err(sqlx::Error::Database(e)),
                },
                None => Err(sqlx::Error::Database(e)),
            },
            Err(e) => Err(e),
        }
    }

    /// The job of an unexpired Idempotency-Key.
    pub async fn job_by_key(&self, key: &str) -> Result<Option<JobRow>, sqlx::Error> {
        sqlx::query_as::<_, JobRow>(sql!(
            "SELECT {JOB_COLS} FROM jobs WHERE idempotency_key = ? \
             AND enqueued_at >= strftime('%Y-%m-%dT%H:%M:%fZ', 'now', ?)"
        ))
        .bind(key)
        .bind(self.key_cutoff())
        .fetch_optional(&self.pool)
        .await
    }

    pub async fn get_job(&self, id: &str) -> Result<Option<JobRow>, sqlx::Error> {
        sqlx::query_as::<_, JobRow>(sql!("SELECT {JOB_COLS} FROM jobs WHERE id = ?"))
            .bind(id)
            .fetch_optional(&self.pool)
            .await
    }

    /// A page of jobs in queue order (optionally of one status) and the total count.
    pub async fn list_jobs(
        &self,
        owner: Option<&str>,
        status: Option<JobStatus>,
        limit: i64,
        offset: i64,
    ) -> Result<(Vec<JobRow>, i64), sqlx::Error> {
        let rows = sqlx::query_as::<_, JobRow>(sql!(
            "SELECT {JOB_COLS} FROM jobs WHERE (?1 IS NULL OR status = ?1) \
             AND (?4 IS NULL OR owner = ?4) ORDER BY seq LIMIT ?2 OFFSET ?3"
        ))
        .bind(status)
        .bind(limit)
        .bind(offset)
        .bind(owner)
        .fetch_all(&self.pool)
        .await?;
        let total = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM jobs WHERE (?1 IS NULL OR status = ?1) \
             AND (?2 IS NULL OR owner = ?2)",
        )
        .bind(status)
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        Ok((rows, total))
    }

    /// Number of enqueued jobs ahead of the job with queue number `seq`.
    pub async fn queue_position(&self, seq: i64) -> Result<i64, sqlx::Error> {
        sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM jobs WHERE status = ? AND seq < ?")
            .bind(JobStatus::Enqueued)
            .bind(seq)
            .fetch_one(&self.pool)
            .await
    }

    pub async fn count_status(&self, status: JobStatus) -> Result<i64, sqlx::Error> {
        sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM jobs WHERE status = ?")
            .bind(status)
            .fetch_one(&self.pool)
            .await
    }

    /// Seconds the oldest enqueued job has waited (0 when none waits).
    pub async fn oldest_enqueued_s(&self) -> Result<f64, sqlx::Error> {
        let s: Option<f64> = sqlx::query_scalar(
            "SELECT (julianday('now') - julianday(MIN(enqueued_at))) * 86400.0 FROM jobs \
             WHERE status = ?",
        )
        .bind(JobStatus::Enqueued)
        .fetch_one(&self.pool)
        .await?;
        Ok(s.unwrap_or(0.0).max(0.0))
    }

    /// `(status, count)` for every status present.
    pub async fn counts_by_status(&self) -> Result<Vec<(JobStatus, i64)>, sqlx::Error> {
        sqlx::query_as::<_, (JobStatus, i64)>("SELECT status, COUNT(*) FROM jobs GROUP BY status")
            .fetch_all(&self.pool)
            .await
    }

    /// Claim the oldest enqueued job atomically (it becomes `processing`).
    pub async fn claim_next(&self) -> Result<Option<JobRow>, sqlx::Error> {
        sqlx::query_as::<_, JobRow>(sql!(
            "UPDATE jobs SET status = ?1, started_at = {NOW}, attempts = attempts + 1 \
             WHERE seq = (SELECT seq FROM jobs WHERE status = ?2 ORDER BY seq LIMIT 1) \
             AND status = ?2 RETURNING {JOB_COLS}"
        ))
        .bind(JobStatus::Processing)
        .bind(JobStatus::Enqueued)
        .fetch_optional(&self.pool)
        .await
    }

    /// Mark a processing job succeeded with its (already written) result file.
    pub async fn finish_succeeded(
        &self,
        id: &str,
        result_hash: &str,
        result_size: i64,
    ) -> Result<(), sqlx::Error> {
        sqlx::query(sql!(
            "UPDATE jobs SET status = ?, finished_at = {NOW}, result_hash = ?, \
             result_size = ? WHERE id = ? AND status = ?"
        ))
        .bind(JobStatus::Succeeded)
        .bind(result_hash)
        .bind(result_size)
        .bind(id)
        .bind(JobStatus::Processing)
        .execute(&self.pool)
        .await
        .map(|_| ())
    }

    /// Mark a processing job `failed` or `canceled` (`status`) with an error of [`Code::JOB`].
    pub async fn finish_error(
        &self,
        id: &str,
        status: JobStatus,
        code: Code,
        message: &str,
        canceled_by: Option<CanceledBy>,
    ) -> Result<(), sqlx::Error> {
        sqlx::query(sql!(
            "UPDATE jobs SET status = ?, finished_at = {NOW}, error_code = ?, error_message = ?, \
             canceled_by = ? WHERE id = ? AND status = ?"
        ))
        .bind(status)
        .bind(code.as_str())
        .bind(message)
        .bind(canceled_by)
        .bind(id)
        .bind(JobStatus::Processing)
        .execute(&self.pool)
        .await
        .map(|_| ())
    }

    /// Cancel a job that is still enqueued; `true` when it was.
    pub async fn cancel_enqueued(&self, id: &str) -> Result<bool, sqlx::Error> {
        let r = sqlx::query(sql!(
            "UPDATE jobs SET status = ?, finished_at = {NOW}, error_code = ?, \
             error_message = 'canceled before it started', canceled_by = ? \
             WHERE id = ? AND status = ?"
        ))
        .bind(JobStatus::Canceled)
        .bind(Code::Canceled.as_str())
        .bind(CanceledBy::Api)
        .bind(id)
        .bind(JobStatus::Enqueued)
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected() == 1)
    }

    /// Put one processing job back in the queue (graceful shutdown).
    pub async fn requeue(&self, id: &str) -> Result<(), sqlx::Error> {
        sqlx::query("UPDATE jobs SET status = ?, started_at = NULL WHERE id = ? AND status = ?")
            .bind(JobStatus::Enqueued)
            .bind(id)
            .bind(JobStatus::Processing)
            .execute(&self.pool)
            .await
            .map(|_| ())
    }

    /// Start-up: every job left `processing` goes back to `enqueued`; or, when a cancel was
    /// requested while it ran ([`Self::request_cancel`]), to `canceled` (by the API); or, once
    /// it has been started `max_attempts` times (its process stopped during each: a job that
    /// crashes the process), to `failed` with code `too_many_attempts`. Returns (re-enqueued,
    /// failed, canceled).
    pub async fn requeue_processing(
        &self,
        max_attempts: i64,
    ) -> Result<(u64, u64, u64), sqlx::Error> {
        let rows: Vec<JobStatus> = sqlx::query_scalar(sql!(
            "UPDATE jobs SET \
             status = CASE WHEN cancel_requested_at IS NOT NULL THEN ?6 \
                 WHEN attempts >= ?1 THEN ?2 ELSE ?3 END, \
             started_at = CASE WHEN cancel_requested_at IS NOT NULL OR attempts >= ?1 \
                 THEN started_at ELSE NULL END, \
             finished_at = CASE WHEN cancel_requested_at IS NOT NULL OR attempts >= ?1 \
                 THEN {NOW} ELSE NULL END, \
             error_code = CASE WHEN cancel_requested_at IS NOT NULL THEN ?7 \
                 WHEN attempts >= ?1 THEN ?4 ELSE NULL END, \
             error_message = CASE WHEN cancel_requested_at IS NOT NULL \
                 THEN 'canceled: the cancel was requested while it ran, before the service stopped' \
                 WHEN attempts >= ?1 THEN 'the job was started ' || attempts || \
                 ' times and the service stopped during each; it is not retried' ELSE NULL END, \
             canceled_by = CASE WHEN cancel_requested_at IS NOT NULL THEN ?8 ELSE NULL END \
             WHERE status = ?5 RETURNING status"
        ))
        .bind(max_attempts)
        .bind(JobStatus::Failed)
        .bind(JobStatus::Enqueued)
        .bind(Code::TooManyAttempts.as_str())
        .bind(JobStatus::Processing)
        .bind(JobStatus::Canceled)
        .bind(Code::Canceled.as_str())
        .bind(CanceledBy::Api)
        .fetch_all(&self.pool)
        .await?;
        let count = |st| rows.iter().filter(|s| **s == st).count() as u64;
        let (failed, canceled) = (count(JobStatus::Failed), count(JobStatus::Canceled));
        Ok((rows.len() as u64 - failed - canceled, failed, canceled))
    }

    /// Ask for a processing job to stop; kept in the store, so that it is honoured after a
    /// restart ([`Self::requeue_processing`]) and by an executor that registers the job after
    /// the request ([`Self::cancel_requested`]). `true` when the job is processing.
    pub async fn request_cancel(&self, id: &str) -> Result<bool, sqlx::Error> {
        let r = sqlx::query(sql!(
            "UPDATE jobs SET cancel_requested_at = COALESCE(cancel_requested_at, {NOW}) \
             WHERE id = ? AND status = ?"
        ))
        .bind(id)
        .bind(JobStatus::Processing)
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected() == 1)
    }

    /// See [`super::Store::usage`].
    pub async fn usage(&self, owner: Option<&str>) -> Result<Usage, sqlx::Error> {
        let (mesh_bytes, meshes): (i64, i64) = sqlx::query_as(
            "SELECT COALESCE(SUM(file_size), 0), COUNT(*) FROM meshes WHERE owner IS ?",
        )
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        let model_bytes: i64 =
            sqlx::query_scalar("SELECT COALESCE(SUM(file_size), 0) FROM models WHERE owner IS ?")
                .bind(owner)
                .fetch_one(&self.pool)
                .await?;
        let (result_bytes, jobs_in_flight): (i64, i64) = sqlx::query_as(
            "SELECT COALESCE(SUM(CASE WHEN kind = 'match' THEN result_size END), 0), \
             COALESCE(SUM(CASE WHEN status IN (?2, ?3) THEN 1 ELSE 0 END), 0) \
             FROM jobs WHERE owner IS ?1",
        )
        .bind(owner)
        .bind(JobStatus::Enqueued)
        .bind(JobStatus::Processing)
        .fetch_one(&self.pool)
        .await?;
        Ok(Usage {
            bytes: mesh_bytes + model_bytes + result_bytes,
            meshes,
            jobs_in_flight,
        })
    }

    /// See [`super::Store::prune_finished`].
    pub async fn prune_finished(&self, seconds: f64) -> Result<(u64, Vec<String>), sqlx::Error> {
        let mut tx = self.pool.begin().await?;
        let gone: Vec<(String, Option<String>)> = sqlx::query_as(
            "DELETE FROM jobs WHERE status IN (?1, ?2, ?3) \
             AND finished_at < strftime('%Y-%m-%dT%H:%M:%fZ', 'now', ?4) \
             RETURNING kind, result_hash",
        )
        .bind(JobStatus::Succeeded)
        .bind(JobStatus::Failed)
        .bind(JobStatus::Canceled)
        .bind(format!("-{seconds} seconds"))
        .fetch_all(&mut *tx)
        .await?;
        let mut unreferenced = Vec::new();
        for (kind, hash) in &gone {
            let Some(h) = hash.as_ref().filter(|_| kind == "match") else {
                continue;
            };
            let others: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE result_hash = ?")
                .bind(h)
                .fetch_one(&mut *tx)
                .await?;
            if others == 0 && !unreferenced.contains(h) {
                unreferenced.push(h.clone());
            }
        }
        tx.commit().await?;
        Ok((gone.len() as u64, unreferenced))
    }

    /// Was a cancel requested for job `id`?
    pub async fn cancel_requested(&self, id: &str) -> Result<bool, sqlx::Error> {
        Ok(sqlx::query_scalar::<_, bool>(
            "SELECT cancel_requested_at IS NOT NULL FROM jobs WHERE id = ?",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?
        .unwrap_or(false))
    }
}
