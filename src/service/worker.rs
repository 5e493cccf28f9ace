//! `flowmatch worker`: a process with no HTTP API that computes jobs from a PostgreSQL queue
//! shared with `flowmatch serve --compute off` (or other serves and workers).
//!
//! It opens the same data directory, blob store, store, eigenbasis cache and executor as `serve`
//! ([`super::Parts::open`]), then runs the dispatcher until SIGTERM or SIGINT: claims with a
//! lease ([`super::queue`]), heartbeats carrying progress and cancel requests, `LISTEN` wake-ups.
//! On the signal it stops claiming, lets the running jobs finish for `--shutdown-grace-s`, hands
//! the rest back to the queue, and exits.

use super::config::WorkerConfig;
use super::store::Backend;
use super::{Parts, ServeError, shutdown_signal};
use std::time::Duration;

/// Run a worker until SIGINT/SIGTERM; prints `flowmatch worker WORKER_ID started` to stdout.
pub async fn run(config: WorkerConfig) -> Result<(), ServeError> {
    let url = config.database_url();
    if Backend::of_url(&url) != Backend::Postgres {
        return Err(ServeError::NeedsPostgres(
            "flowmatch worker shares the queue with other processes: \
             --database-url must be postgres://..."
                .into(),
        ));
    }
    let parts = Parts::open(&config, 0.0).await?;
    let executor = parts.executor.clone();
    println!("flowmatch worker {} started", executor.queue.worker);
    tracing::info!(
        worker = %executor.queue.worker,
        data_dir = %config.data_dir.display(),
        blob_store = %parts.blobs.name(),
        threads = config.workers(),
        max_concurrent_jobs = config.max_concurrent_jobs,
        lease_s = config.lease_s(),
        "flowmatch worker started"
    );
    let dispatcher = tokio::spawn(executor.clone().dispatch());
    shutdown_signal().await;
    tracing::info!("shutting down: finishing or handing back the running jobs");
    executor
        .shutdown(Duration::from_secs(config.shutdown_grace_s))
        .await;
    dispatcher.abort();
    parts.store.close().await;
    tracing::info!("stopped");
    Ok(())
}
