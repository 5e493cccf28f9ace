//! The PostgreSQL store (sqlx), selected by a `postgres://` database URL: the same meshes and jobs
//! as [`super::sqlite`], shared by every process of a deployment. Migrations in
//! `migrations/postgres/` are applied at start-up (sqlx takes an advisory lock, so processes
//! starting together apply them once).
//!
//! The jobs table is the queue, shared by any number of processes; its worker side (claims with
//! `FOR UPDATE SKIP LOCKED` and a lease, heartbeats, expired leases) is in [`super::leases`].
//! Times are `timestamptz` and leave the database as RFC 3339 UTC strings with milliseconds
//! (`fm_ts`).

use super::{
    ApiKeyRow, DEFAULT_KEY_TTL_S, Deleted, Inserted, JobRow, MeshRow, ModelRow, NewJob, Usage,
    is_fk_violation,
};
use crate::service::errors::Code;
use crate::service::task::{CanceledBy, JobStatus};
use sqlx::PgPool;
use sqlx::postgres::{PgConnectOptions, PgPoolOptions};
use std::str::FromStr;
use std::time::Duration;

/// SQL assembled only from the constants of this module (never from input): audited as safe.
macro_rules! sql {
    ($($t:tt)*) => {
        sqlx::AssertSqlSafe(format!($($t)*))
    };
}

#[derive(Clone, Debug)]
pub struct PgStore {
    pub pool: PgPool,
    /// Seconds an Idempotency-Key is remembered after its job was enqueued (0: forever).
    key_ttl_s: f64,
}

const MESH_COLS: &str = "id, fm_ts(created_at) AS created_at, format, file_hash, file_size, \
    content_hash, vertices, faces, report, owner";

pub(super) const JOB_COLS: &str = "seq, id, status, source_id, target_id, request, request_hash, \
    idempotency_key, fm_ts(enqueued_at) AS enqueued_at, fm_ts(started_at) AS started_at, \
    fm_ts(finished_at) AS finished_at, attempts, error_code, error_message, canceled_by, \
    result_hash, result_size, EXTRACT(EPOCH FROM finished_at - started_at)::float8 AS duration_s, \
    stage, progress, model_id, owner, kind";

const MODEL_COLS: &str =
    "id, fm_ts(created_at) AS created_at, file_hash, file_size, k, p, summary, owner";

const KEY_COLS: &str =
    "id, name, admin, fm_ts(created_at) AS created_at, fm_ts(revoked_at) AS revoked_at";

/// Connections per process: the API's handlers and a worker's heartbeats share them.
const MAX_CONNECTIONS: u32 = 16;

impl PgStore {
    /// Connect and apply the migrations. The database must exist.
    pub async fn open(url: &str) -> Result<PgStore, sqlx::Error> {
        let opts = PgConnectOptions::from_str(url)?;
        let pool = PgPoolOptions::new()
            .max_connections(MAX_CONNECTIONS)
            .acquire_timeout(Duration::from_secs(10))
            .connect_with(opts)
            .await?;
        sqlx::migrate!("./migrations/postgres").run(&pool).await?;
        Ok(PgStore {
            pool,
            key_ttl_s: DEFAULT_KEY_TTL_S as f64,
        })
    }

    /// Remember Idempotency-Keys for `seconds` after their job was enqueued (0: forever).
    pub fn with_key_ttl(mut self, seconds: f64) -> PgStore {
        self.key_ttl_s = seconds;
        self
    }

    /// The key lifetime in seconds, `None` for forever (bound as `$n::float8`).
    fn key_ttl(&self) -> Option<f64> {
        (self.key_ttl_s > 0.0).then_some(self.key_ttl_s)
    }

    pub async fn ping(&self) -> Result<(), sqlx::Error> {
        sqlx::query_scalar::<_, i32>("SELECT 1")
            .fetch_one(&self.pool)
            .await
            .map(|_| ())
    }

    // ---- meshes ----

    pub async fn insert_mesh(&self, m: &MeshRow) -> Result<MeshRow, sqlx::Error> {
        sqlx::query_as::<_, MeshRow>(sql!(
            "INSERT INTO meshes (id, format, file_hash, file_size, content_hash, vertices, \
             faces, report, owner) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9) \
             RETURNING {MESH_COLS}"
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
        sqlx::query_as::<_, MeshRow>(sql!("SELECT {MESH_COLS} FROM meshes WHERE id = $1"))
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
        let rows = sqlx::query_as::<_, MeshRow>(sql!(
            "SELECT {MESH_COLS} FROM meshes WHERE ($3::text IS NULL OR owner = $3) \
             ORDER BY meshes.created_at, id LIMIT $1 OFFSET $2"
        ))
        .bind(limit)
        .bind(offset)
        .bind(owner)
        .fetch_all(&self.pool)
        .await?;
        let total = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM meshes WHERE ($1::text IS NULL OR owner = $1)",
        )
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        Ok((rows, total))
    }

    /// Delete a mesh unless an unfinished job uses it. `Ok(Err(()))` = in use;
    /// `Ok(Ok(Some(file_hash)))` = deleted and its file is no longer referenced. The mesh row is
    /// locked first, so a concurrent delete of the same mesh waits and then finds nothing.
    pub async fn delete_mesh(
        &self,
        id: &str,
    ) -> Result<Result<Option<Option<String>>, ()>, sqlx::Error> {
        let mut tx = self.pool.begin().await?;
        let hash = sqlx::query_scalar::<_, String>(
            "SELECT file_hash FROM meshes WHERE id = $1 FOR UPDATE",
        )
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(hash) = hash else {
            return Ok(Ok(None));
        };
        let in_use = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM jobs WHERE status IN ($2, $3) \
             AND (source_id = $1 OR target_id = $1)",
        )
        .bind(id)
        .bind(JobStatus::Enqueued)
        .bind(JobStatus::Processing)
        .fetch_one(&mut *tx)
        .await?;
        if in_use > 0 {
            return Ok(Err(()));
        }
        match sqlx::query("DELETE FROM meshes WHERE id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await
        {
            // An unfinished job's foreign key (a job inserted after the count above).
            Err(e) if is_fk_violation(&e) => return Ok(Err(())),
            r => r?,
        };
        let others =
            sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM meshes WHERE file_hash = $1")
                .bind(&hash)
                .fetch_one(&mut *tx)
                .await?;
        tx.commit().await?;
        Ok(Ok(Some(if others == 0 { Some(hash) } else { None })))
    }

    // ---- models ----

    pub async fn insert_model(&self, m: &ModelRow) -> Result<ModelRow, sqlx::Error> {
        sqlx::query_as::<_, ModelRow>(sql!(
            "INSERT INTO models (id, file_hash, file_size, k, p, summary, owner) \
             VALUES ($1, $2, $3, $4, $5, $6, $7) RETURNING {MODEL_COLS}"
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
        sqlx::query_as::<_, ModelRow>(sql!("SELECT {MODEL_COLS} FROM models WHERE id = $1"))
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
        let rows = sqlx::query_as::<_, ModelRow>(sql!(
            "SELECT {MODEL_COLS} FROM models WHERE ($3::text IS NULL OR owner = $3) \
             ORDER BY models.created_at, id LIMIT $1 OFFSET $2"
        ))
        .bind(limit)
        .bind(offset)
        .bind(owner)
        .fetch_all(&self.pool)
        .await?;
        let total = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM models WHERE ($1::text IS NULL OR owner = $1)",
        )
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        Ok((rows, total))
    }

    /// Delete a model unless an enqueued or processing job names it ([`Deleted::InUse`]). The
    /// row is locked first (see [`Self::insert_job`]).
    pub async fn delete_model(&self, id: &str) -> Result<Deleted, sqlx::Error> {
        let mut tx = self.pool.begin().await?;
        let hash = sqlx::query_scalar::<_, String>(
            "SELECT file_hash FROM models WHERE id = $1 FOR UPDATE",
        )
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(hash) = hash else {
            return Ok(Deleted::NotFound);
        };
        let in_use = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM jobs WHERE status IN ($2, $3) AND model_id = $1",
        )
        .bind(id)
        .bind(JobStatus::Enqueued)
        .bind(JobStatus::Processing)
        .fetch_one(&mut *tx)
        .await?;
        if in_use > 0 {
            return Ok(Deleted::InUse);
        }
        match sqlx::query("DELETE FROM models WHERE id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await
        {
            // `jobs.job_model` of an unfinished job.
            Err(e) if is_fk_violation(&e) => return Ok(Deleted::InUse),
            r => r?,
        };
        let others =
            sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM models WHERE file_hash = $1")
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
            "INSERT INTO api_keys (id, name, key_hash, admin) VALUES ($1, $2, $3, $4) \
             RETURNING {KEY_COLS}"
        ))
        .bind(id)
        .bind(name)
        .bind(key_hash)
        .bind(admin)
        .fetch_one(&self.pool)
        .await
    }

    pub async fn key_by_hash(&self, key_hash: &str) -> Result<Option<ApiKeyRow>, sqlx::Error> {
        sqlx::query_as::<_, ApiKeyRow>(sql!("SELECT {KEY_COLS} FROM api_keys WHERE key_hash = $1"))
            .bind(key_hash)
            .fetch_optional(&self.pool)
            .await
    }

    pub async fn list_keys(&self) -> Result<Vec<ApiKeyRow>, sqlx::Error> {
        sqlx::query_as::<_, ApiKeyRow>(sql!(
            "SELECT {KEY_COLS} FROM api_keys ORDER BY api_keys.created_at, id"
        ))
        .fetch_all(&self.pool)
        .await
    }

    pub async fn revoke_key(&self, id: &str) -> Result<bool, sqlx::Error> {
        let r = sqlx::query(
            "UPDATE api_keys SET revoked_at = now() WHERE id = $1 AND revoked_at IS NULL",
        )
        .bind(id)
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected() == 1)
    }

    // ---- jobs ----

    /// Insert an enqueued job, or return the job that already has this Idempotency-Key. The
    /// job's model row is share-locked by the insert, so a concurrent [`Self::delete_model`]
    /// either sees the job or has deleted the model first (then nothing is inserted).
    pub async fn insert_job(&self, j: &NewJob<'_>) -> Result<Inserted, sqlx::Error> {
        if let Some(key) = j.idempotency_key {
            // An expired key is forgotten: the request makes a new job.
            sqlx::query(
                "UPDATE jobs SET idempotency_key = NULL WHERE idempotency_key = $1 \
                 AND $2::float8 IS NOT NULL AND enqueued_at < now() - make_interval(secs => $2)",
            )
            .bind(key)
            .bind(self.key_ttl())
            .execute(&self.pool)
            .await?;
            if let Some(j) = self.job_by_key(key).await? {
                return Ok(Inserted::Existing(j));
            }
        }
        let res = sqlx::query_as::<_, JobRow>(sql!(
            "INSERT INTO jobs (id, status, source_id, target_id, request, request_hash, \
             idempotency_key, model_id, owner, kind, source_mesh, target_mesh, job_model) \
             SELECT $1, $2, $3, $4, $5, $6, $7, $8::text, $9, $10, $3, $4, $8::text \
             WHERE $8::text IS NULL OR EXISTS (SELECT 1 FROM models WHERE id = $8 FOR SHARE) \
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
            "SELECT {JOB_COLS} FROM jobs WHERE idempotency_key = $1 \
             AND ($2::float8 IS NULL OR jobs.enqueued_at >= now() - make_interval(secs => $2))"
        ))
        .bind(key)
        .bind(self.key_ttl())
        .fetch_optional(&self.pool)
        .await
    }

    pub async fn get_job(&self, id: &str) -> Result<Option<JobRow>, sqlx::Error> {
        sqlx::query_as::<_, JobRow>(sql!("SELECT {JOB_COLS} FROM jobs WHERE id = $1"))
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
            "SELECT {JOB_COLS} FROM jobs WHERE ($1::text IS NULL OR status = $1) \
             AND ($4::text IS NULL OR owner = $4) ORDER BY seq LIMIT $2 OFFSET $3"
        ))
        .bind(status)
        .bind(limit)
        .bind(offset)
        .bind(owner)
        .fetch_all(&self.pool)
        .await?;
        let total = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM jobs WHERE ($1::text IS NULL OR status = $1) \
             AND ($2::text IS NULL OR owner = $2)",
        )
        .bind(status)
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        Ok((rows, total))
    }

    /// Number of enqueued jobs ahead of the job with queue number `seq`.
    pub async fn queue_position(&self, seq: i64) -> Result<i64, sqlx::Error> {
        sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM jobs WHERE status = $1 AND seq < $2")
            .bind(JobStatus::Enqueued)
            .bind(seq)
            .fetch_one(&self.pool)
            .await
    }

    pub async fn count_status(&self, status: JobStatus) -> Result<i64, sqlx::Error> {
        sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM jobs WHERE status = $1")
            .bind(status)
            .fetch_one(&self.pool)
            .await
    }

    /// `(status, count)` for every status present.
    pub async fn counts_by_status(&self) -> Result<Vec<(JobStatus, i64)>, sqlx::Error> {
        sqlx::query_as::<_, (JobStatus, i64)>("SELECT status, COUNT(*) FROM jobs GROUP BY status")
            .fetch_all(&self.pool)
            .await
    }

    /// See [`super::Store::usage`].
    pub async fn usage(&self, owner: Option<&str>) -> Result<Usage, sqlx::Error> {
        let (mesh_bytes, meshes): (i64, i64) = sqlx::query_as(
            "SELECT COALESCE(SUM(file_size), 0)::bigint, COUNT(*) FROM meshes \
             WHERE owner IS NOT DISTINCT FROM $1::text",
        )
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        let model_bytes: i64 = sqlx::query_scalar(
            "SELECT COALESCE(SUM(file_size), 0)::bigint FROM models \
             WHERE owner IS NOT DISTINCT FROM $1::text",
        )
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        let (result_bytes, jobs_in_flight): (i64, i64) = sqlx::query_as(
            "SELECT COALESCE(SUM(result_size) FILTER (WHERE kind = 'match'), 0)::bigint, \
             COUNT(*) FILTER (WHERE status IN ($2, $3)) \
             FROM jobs WHERE owner IS NOT DISTINCT FROM $1::text",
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
            "DELETE FROM jobs WHERE status IN ($1, $2, $3) \
             AND finished_at < now() - make_interval(secs => $4) \
             RETURNING kind, result_hash",
        )
        .bind(JobStatus::Succeeded)
        .bind(JobStatus::Failed)
        .bind(JobStatus::Canceled)
        .bind(seconds)
        .fetch_all(&mut *tx)
        .await?;
        let mut unreferenced = Vec::new();
        for (kind, hash) in &gone {
            let Some(h) = hash.as_ref().filter(|_| kind == "match") else {
                continue;
            };
            let others: i64 =
                sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE result_hash = $1")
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

    /// Cancel a job that is still enqueued; `true` when it was.
    pub async fn cancel_enqueued(&self, id: &str) -> Result<bool, sqlx::Error> {
        let r = sqlx::query(
            "UPDATE jobs SET status = $1, finished_at = now(), error_code = $2, \
             error_message = 'canceled before it started', canceled_by = $3 \
             WHERE id = $4 AND status = $5",
        )
        .bind(JobStatus::Canceled)
        .bind(Code::Canceled.as_str())
        .bind(CanceledBy::Api)
        .bind(id)
        .bind(JobStatus::Enqueued)
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected() == 1)
    }
}
