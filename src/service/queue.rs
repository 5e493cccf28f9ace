//! The queue as the executor sees it: claim, record the outcome, hand back, heartbeat, wake.
//!
//! On SQLite (one process) a claim is plain and the outcome is written unconditionally; on
//! PostgreSQL every claim holds a lease for this process's worker id, renewed by
//! [`Queue::heartbeat`], and every outcome is written only while that lease is still ours
//! (`store::leases`). Idle executors on PostgreSQL are woken by `LISTEN flowmatch_jobs`
//! ([`Queue::listen`]), with the dispatcher's one-second polling as the fallback.

use super::config::WorkerConfig;
use super::errors::Code;
use super::store::leases::JOBS_CHANNEL;
use super::store::{JobRow, Store};
use super::task::{CanceledBy, JobStatus};
use crate::pipeline::Stage;
use std::time::Duration;

type R<T> = Result<T, sqlx::Error>;

pub struct Queue {
    pub store: Store,
    /// This process's id in `jobs.worker`: `host-pid-random`.
    pub worker: String,
    lease_s: f64,
    max_attempts: i64,
}

/// What a heartbeat learned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Beat {
    /// The lease is ours; `true` when a cancel has been requested.
    Held { cancel_requested: bool },
    /// Another worker (or the reaper) has the job now: stop and record nothing.
    Lost,
}

/// `host-pid-8 hex digits`, unique per process.
pub fn worker_id() -> String {
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "host".into());
    let tag = uuid::Uuid::new_v4().simple().to_string();
    format!("{host}-{}-{}", std::process::id(), &tag[..8])
}

impl Queue {
    pub fn new(store: Store, config: &WorkerConfig) -> Queue {
        Queue {
            store,
            worker: worker_id(),
            lease_s: config.lease_s(),
            max_attempts: config.max_attempts(),
        }
    }

    /// Claims hold leases (PostgreSQL).
    pub fn leased(&self) -> bool {
        matches!(self.store, Store::Postgres(_))
    }

    /// Seconds between heartbeats: 1 s, or a third of the lease if that is shorter.
    pub fn heartbeat_interval(&self) -> Duration {
        Duration::from_secs_f64((self.lease_s / 3.0).clamp(0.05, 1.0))
    }

    /// Claim the oldest enqueued job. On PostgreSQL, expired leases are taken back first.
    pub async fn claim(&self) -> R<Option<JobRow>> {
        match &self.store {
            Store::Sqlite(s) => s.claim_next().await,
            Store::Postgres(p) => {
                let r = p.reap_expired(self.max_attempts).await?;
                if r.requeued + r.failed + r.canceled > 0 {
                    tracing::warn!(
                        requeued = r.requeued,
                        failed = r.failed,
                        canceled = r.canceled,
                        "took back jobs whose lease expired"
                    );
                }
                p.claim_leased(&self.worker, self.lease_s).await
            }
        }
    }

    /// Renew the lease of job `id` and store its progress (PostgreSQL; SQLite keeps progress
    /// in memory and has no lease to lose).
    pub async fn heartbeat(&self, id: &str, progress: Option<(Stage, f64)>) -> R<Beat> {
        match &self.store {
            Store::Sqlite(_) => Ok(Beat::Held {
                cancel_requested: false,
            }),
            Store::Postgres(p) => {
                let stage = progress.map(|(s, _)| s.as_str());
                let fraction = progress.map(|(_, f)| f);
                Ok(
                    match p
                        .heartbeat(id, &self.worker, self.lease_s, stage, fraction)
                        .await?
                    {
                        Some(c) => Beat::Held {
                            cancel_requested: c,
                        },
                        None => Beat::Lost,
                    },
                )
            }
        }
    }

    /// Record success; `false` when the lease was lost meanwhile (nothing written).
    pub async fn succeed(&self, id: &str, hash: &str, size: i64) -> R<bool> {
        match &self.store {
            Store::Sqlite(s) => s.finish_succeeded(id, hash, size).await.map(|_| true),
            Store::Postgres(p) => {
                p.finish_succeeded_leased(id, &self.worker, hash, size)
                    .await
            }
        }
    }

    /// Record a failure or a cancel; `false` when the lease was lost meanwhile.
    pub async fn fail(
        &self,
        id: &str,
        status: JobStatus,
        code: Code,
        message: &str,
        by: Option<CanceledBy>,
    ) -> R<bool> {
        match &self.store {
            Store::Sqlite(s) => s
                .finish_error(id, status, code, message, by)
                .await
                .map(|_| true),
            Store::Postgres(p) => {
                p.finish_error_leased(id, &self.worker, status, code, message, by)
                    .await
            }
        }
    }

    /// Put the job back in the queue (graceful shutdown).
    pub async fn hand_back(&self, id: &str) -> R<bool> {
        match &self.store {
            Store::Sqlite(s) => s.requeue(id).await.map(|_| true),
            Store::Postgres(p) => p.requeue_leased(id, &self.worker).await,
        }
    }

    /// PostgreSQL: call `wake` on every `NOTIFY flowmatch_jobs` until the task is aborted
    /// (reconnecting after an error). SQLite: returns at once (the API wakes in-process).
    pub async fn listen(&self, wake: &tokio::sync::Notify) {
        let Store::Postgres(p) = &self.store else {
            return;
        };
        loop {
            let mut listener = match sqlx::postgres::PgListener::connect_with(&p.pool).await {
                Ok(l) => l,
                Err(e) => {
                    tracing::warn!(error = %e, "cannot LISTEN; polling only, retrying in 5 s");
                    tokio::time::sleep(Duration::from_secs(5)).await;
                    continue;
                }
            };
            if let Err(e) = listener.listen(JOBS_CHANNEL).await {
                tracing::warn!(error = %e, "LISTEN failed; polling only, retrying in 5 s");
                tokio::time::sleep(Duration::from_secs(5)).await;
                continue;
            }
            // A notification may have been missed while (re)connecting.
            wake.notify_one();
            loop {
                match listener.recv().await {
                    Ok(_) => wake.notify_one(),
                    Err(e) => {
                        tracing::warn!(error = %e, "LISTEN connection lost; reconnecting");
                        break;
                    }
                }
            }
        }
    }
}
