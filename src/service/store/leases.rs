//! The worker side of the PostgreSQL queue (issue 16): leased claims, heartbeats that carry
//! progress and cancel requests, expired leases put back, and the numbers `/metrics` shows.
//!
//! A worker claims a job with a lease (`lease_expires_at = now() + lease`, `worker = its id`) and
//! renews it with a heartbeat every second; every write a worker makes to its job is guarded by
//! `worker = its id AND status = 'processing'`, so a worker that lost its lease (killed, paused,
//! cut off) can no longer change the job. A processing job whose lease has expired is taken back
//! by [`PgStore::reap_expired`], which any worker runs before it claims: back to `enqueued`, or
//! `failed` with `too_many_attempts` once it was started `max_attempts` times, or `canceled` if a
//! cancel had been requested. Inserting or re-enqueueing a job sends `NOTIFY flowmatch_jobs`
//! (a trigger of `migrations/postgres/0002_workers.sql`), which idle workers LISTEN to.

use super::JobRow;
use super::postgres::PgStore;
use crate::service::errors::Code;
use crate::service::task::{CanceledBy, JobStatus};

/// The channel idle workers LISTEN on.
pub const JOBS_CHANNEL: &str = "flowmatch_jobs";

/// SQL assembled only from the constants of this module (never from input): audited as safe.
macro_rules! sql {
    ($($t:tt)*) => {
        sqlx::AssertSqlSafe(format!($($t)*))
    };
}

type R<T> = Result<T, sqlx::Error>;

/// What [`PgStore::reap_expired`] did with the jobs whose lease had expired.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Reaped {
    pub requeued: u64,
    pub failed: u64,
    pub canceled: u64,
}

/// Queue figures for `/metrics`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct QueueStats {
    /// Seconds the oldest enqueued job has waited (0 when none waits).
    pub oldest_enqueued_s: f64,
    /// `(worker id, processing jobs)`.
    pub running_by_worker: Vec<(String, i64)>,
    /// Leases that expired, over all jobs.
    pub lease_expiries: i64,
}

impl PgStore {
    /// Claim the oldest enqueued job for `worker` with a lease of `lease_s` seconds.
    pub async fn claim_leased(&self, worker: &str, lease_s: f64) -> R<Option<JobRow>> {
        sqlx::query_as::<_, JobRow>(sql!(
            "UPDATE jobs SET status = $1, started_at = now(), attempts = attempts + 1, \
             worker = $3, lease_expires_at = now() + make_interval(secs => $4), stage = NULL, \
             progress = 0 \
             WHERE seq = (SELECT seq FROM jobs WHERE status = $2 ORDER BY seq LIMIT 1 \
             FOR UPDATE SKIP LOCKED) RETURNING {}",
            super::postgres::JOB_COLS
        ))
        .bind(JobStatus::Processing)
        .bind(JobStatus::Enqueued)
        .bind(worker)
        .bind(lease_s)
        .fetch_optional(&self.pool)
        .await
    }

    /// Renew the lease of `worker`'s job `id` and record its stage and progress. `Some(true)`
    /// when a cancel has been requested, `None` when the lease is no longer this worker's.
    pub async fn heartbeat(
        &self,
        id: &str,
        worker: &str,
        lease_s: f64,
        stage: Option<&str>,
        progress: Option<f64>,
    ) -> R<Option<bool>> {
        sqlx::query_scalar::<_, bool>(
            "UPDATE jobs SET lease_expires_at = now() + make_interval(secs => $3), stage = $4, \
             progress = $5 WHERE id = $1 AND worker = $2 AND status = $6 \
             RETURNING cancel_requested_at IS NOT NULL",
        )
        .bind(id)
        .bind(worker)
        .bind(lease_s)
        .bind(stage)
        .bind(progress)
        .bind(JobStatus::Processing)
        .fetch_optional(&self.pool)
        .await
    }

    /// Ask the worker running job `id` to stop (its next heartbeat reads it); `true` when the
    /// job is processing.
    pub async fn request_cancel(&self, id: &str) -> R<bool> {
        let r = sqlx::query(
            "UPDATE jobs SET cancel_requested_at = COALESCE(cancel_requested_at, now()) \
             WHERE id = $1 AND status = $2",
        )
        .bind(id)
        .bind(JobStatus::Processing)
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected() == 1)
    }

    /// Was a cancel requested for job `id`?
    pub async fn cancel_requested(&self, id: &str) -> R<bool> {
        Ok(sqlx::query_scalar::<_, bool>(
            "SELECT cancel_requested_at IS NOT NULL FROM jobs WHERE id = $1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?
        .unwrap_or(false))
    }

    /// Take back every processing job whose lease has expired (see the module doc).
    pub async fn reap_expired(&self, max_attempts: i64) -> R<Reaped> {
        let rows = sqlx::query_scalar::<_, JobStatus>(
            "UPDATE jobs SET lease_expiries = lease_expiries + 1, worker = NULL, \
             lease_expires_at = NULL, stage = NULL, progress = NULL, \
             status = CASE WHEN cancel_requested_at IS NOT NULL THEN $2 \
                 WHEN attempts >= $1 THEN $3 ELSE $4 END, \
             started_at = CASE WHEN cancel_requested_at IS NULL AND attempts < $1 THEN NULL \
                 ELSE started_at END, \
             finished_at = CASE WHEN cancel_requested_at IS NULL AND attempts < $1 THEN NULL \
                 ELSE now() END, \
             error_code = CASE WHEN cancel_requested_at IS NOT NULL THEN $5 \
                 WHEN attempts >= $1 THEN $6 ELSE NULL END, \
             error_message = CASE WHEN cancel_requested_at IS NOT NULL \
                 THEN 'canceled; its worker stopped before it could record it' \
                 WHEN attempts >= $1 THEN format('the job was started %s times and its worker \
                 stopped each time (lease expired); it is not retried', attempts) \
                 ELSE NULL END, \
             canceled_by = CASE WHEN cancel_requested_at IS NOT NULL THEN $7 ELSE NULL END \
             WHERE status = $8 AND lease_expires_at < now() RETURNING status",
        )
        .bind(max_attempts)
        .bind(JobStatus::Canceled)
        .bind(JobStatus::Failed)
        .bind(JobStatus::Enqueued)
        .bind(Code::Canceled.as_str())
        .bind(Code::TooManyAttempts.as_str())
        .bind(CanceledBy::Api)
        .bind(JobStatus::Processing)
        .fetch_all(&self.pool)
        .await?;
        let mut r = Reaped::default();
        for s in rows {
            match s {
                JobStatus::Enqueued => r.requeued += 1,
                JobStatus::Failed => r.failed += 1,
                _ => r.canceled += 1,
            }
        }
        Ok(r)
    }

    /// Mark `worker`'s processing job succeeded; `false` when it no longer holds the lease.
    pub async fn finish_succeeded_leased(
        &self,
        id: &str,
        worker: &str,
        result_hash: &str,
        result_size: i64,
    ) -> R<bool> {
        let r = sqlx::query(
            "UPDATE jobs SET status = $1, finished_at = now(), result_hash = $2, \
             result_size = $3, worker = NULL, lease_expires_at = NULL, stage = NULL, \
             progress = NULL WHERE id = $4 AND worker = $5 AND status = $6",
        )
        .bind(JobStatus::Succeeded)
        .bind(result_hash)
        .bind(result_size)
        .bind(id)
        .bind(worker)
        .bind(JobStatus::Processing)
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected() == 1)
    }

    /// Mark `worker`'s processing job failed or canceled; `false` when it no longer holds the
    /// lease.
    pub async fn finish_error_leased(
        &self,
        id: &str,
        worker: &str,
        status: JobStatus,
        code: Code,
        message: &str,
        canceled_by: Option<CanceledBy>,
    ) -> R<bool> {
        let r = sqlx::query(
            "UPDATE jobs SET status = $1, finished_at = now(), error_code = $2, \
             error_message = $3, canceled_by = $4, worker = NULL, lease_expires_at = NULL, \
             stage = NULL, progress = NULL WHERE id = $5 AND worker = $6 AND status = $7",
        )
        .bind(status)
        .bind(code.as_str())
        .bind(message)
        .bind(canceled_by)
        .bind(id)
        .bind(worker)
        .bind(JobStatus::Processing)
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected() == 1)
    }

    /// Hand `worker`'s job back to the queue (graceful shutdown): `enqueued`, lease released.
    pub async fn requeue_leased(&self, id: &str, worker: &str) -> R<bool> {
        let r = sqlx::query(
            "UPDATE jobs SET status = $1, started_at = NULL, worker = NULL, \
             lease_expires_at = NULL, stage = NULL, progress = NULL \
             WHERE id = $2 AND worker = $3 AND status = $4",
        )
        .bind(JobStatus::Enqueued)
        .bind(id)
        .bind(worker)
        .bind(JobStatus::Processing)
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected() == 1)
    }

    /// Figures for `/metrics`.
    pub async fn queue_stats(&self) -> R<QueueStats> {
        let oldest = sqlx::query_scalar::<_, Option<f64>>(
            "SELECT EXTRACT(EPOCH FROM now() - min(enqueued_at))::float8 FROM jobs \
             WHERE status = $1",
        )
        .bind(JobStatus::Enqueued)
        .fetch_one(&self.pool)
        .await?;
        let running_by_worker = sqlx::query_as::<_, (String, i64)>(
            "SELECT worker, COUNT(*) FROM jobs WHERE status = $1 AND worker IS NOT NULL \
             GROUP BY worker ORDER BY worker",
        )
        .bind(JobStatus::Processing)
        .fetch_all(&self.pool)
        .await?;
        let lease_expiries =
            sqlx::query_scalar::<_, i64>("SELECT COALESCE(SUM(lease_expiries), 0)::int8 FROM jobs")
                .fetch_one(&self.pool)
                .await?;
        Ok(QueueStats {
            oldest_enqueued_s: oldest.unwrap_or(0.0).max(0.0),
            running_by_worker,
            lease_expiries,
        })
    }
}
