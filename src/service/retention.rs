//! Disk housekeeping of `flowmatch serve` (issue 17): retention of finished jobs
//! (`--retain-days`), the orphan sweep of the blob store, and the disk figures of `/metrics`.
//!
//! **Retention**: jobs that finished more than `--retain-days` ago are deleted with their rows;
//! the result object of a deleted matching job goes with it once no remaining job refers to it
//! (results are content-addressed: two equal requests share one) and it was not written again
//! since the cutoff (a job finishing with the same result refreshes its modification time).
//! Meshes and models are kept: they are what users uploaded (or trained) and stay until
//! deleted; a mesh whose jobs were all pruned can be deleted as any unused mesh.
//!
//! **Orphan sweep**, at start-up and then every hour: objects of the blob store under
//! `meshes/`, `models/`, `results/` and `bases/v2/` that no row refers to (a mesh file whose
//! rows were deleted, a result of a pruned job, an eigenbasis of a mesh content no mesh has any
//! more, a file of a crash between the object write and its row) are removed, each logged with
//! its size, once they are older than [`ORPHAN_MIN_AGE`]: a younger object may be one whose row
//! is being written by this or another process (objects are written before their rows).

use super::App;
use super::blobs::{BlobError, Blobs, result_key};
use super::files::BASES;
use super::store::{Referenced, Store};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, SystemTime};

/// Objects younger than this are never swept (their row may be on its way).
pub const ORPHAN_MIN_AGE: Duration = Duration::from_secs(3600);

/// Errors of a housekeeping pass (logged; the service keeps running).
#[derive(Debug, thiserror::Error)]
pub enum HousekeepingError {
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    #[error("{0}")]
    Blob(#[from] BlobError),
}

/// What one sweep found.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Swept {
    /// Keys removed, with their sizes.
    pub removed: Vec<(String, u64)>,
    /// Bytes of the objects kept, per prefix (`meshes`, `models`, `results`, `bases`).
    pub kept_bytes: Vec<(&'static str, u64)>,
}

/// Is the object `name` (the last part of its key) under `prefix` referenced by a row?
/// Lock files of the eigenbasis cache are never swept.
fn referenced(prefix: &str, name: &str, refs: &Referenced) -> bool {
    match prefix {
        "meshes" => refs.mesh_files.contains(name),
        "models" => refs.model_files.contains(name),
        "results" => name
            .strip_suffix(".json")
            .is_some_and(|h| refs.results.contains(h)),
        // `<content hash>-k<k>-<operator>.bin`
        _ => match name.strip_suffix(".bin") {
            Some(n) => n
                .split_once("-k")
                .is_some_and(|(h, _)| refs.mesh_contents.contains(h)),
            None => true,
        },
    }
}

/// Remove the objects no row refers to that are older than `min_age`; see the module doc.
pub async fn sweep_orphans(
    store: &Store,
    blobs: &Blobs,
    min_age: Duration,
) -> Result<Swept, HousekeepingError> {
    // The rows first: an object written after this read is younger than `min_age`.
    let refs = store.referenced_blobs().await?;
    let now = SystemTime::now();
    let mut out = Swept::default();
    for (label, prefix) in [
        ("meshes", "meshes"),
        ("models", "models"),
        ("results", "results"),
        ("bases", BASES),
    ] {
        let mut kept = 0u64;
        for (key, size, modified) in blobs.list(prefix).await? {
            let name = key.rsplit('/').next().unwrap_or(&key);
            let young = now.duration_since(modified).unwrap_or_default() < min_age;
            if young || referenced(label, name, &refs) {
                kept += size;
                continue;
            }
            blobs.delete(&key).await?;
            tracing::info!(key = %key, bytes = size, "removed an orphan object (no row refers to it)");
            out.removed.push((key, size));
        }
        out.kept_bytes.push((label, kept));
    }
    Ok(out)
}

/// Retention: delete the jobs finished more than `retain_s` seconds ago and the result objects
/// only they referred to (unless written again since the cutoff). Returns (jobs, results).
pub async fn prune(
    store: &Store,
    blobs: &Blobs,
    retain_s: f64,
) -> Result<(u64, u64), HousekeepingError> {
    let (jobs, unreferenced) = store.prune_finished(retain_s).await?;
    let cutoff = SystemTime::now() - Duration::from_secs_f64(retain_s);
    let mut results = 0;
    for hash in unreferenced {
        let key = result_key(&hash);
        match blobs.modified(&key).await? {
            Some(t) if t < cutoff => {
                blobs.delete(&key).await?;
                results += 1;
            }
            _ => {}
        }
    }
    if jobs > 0 {
        tracing::info!(
            jobs,
            results,
            retain_s,
            "pruned finished jobs (--retain-days)"
        );
    }
    Ok((jobs, results))
}

/// Seconds between two housekeeping passes: an hour, or a quarter of the retention when that
/// is shorter (at least one second).
pub fn interval(retain_s: Option<f64>) -> Duration {
    let s = retain_s.map_or(3600.0, |r| (r / 4.0).clamp(1.0, 3600.0));
    Duration::from_secs_f64(s)
}

/// One pass: retention (with `--retain-days`), then the orphan sweep; the kept bytes go to
/// the telemetry's disk gauges.
pub async fn pass(app: &App) {
    let retain_s = app.config.retain_s();
    if let Some(r) = retain_s
        && let Err(e) = prune(&app.store, &app.blobs, r).await
    {
        tracing::warn!(error = %e, "retention pass failed");
    }
    if let Err(e) = app.cache.enforce_disk_budget_async().await {
        tracing::warn!(error = %e, "eigenbasis disk budget pass failed");
    }
    match sweep_orphans(&app.store, &app.blobs, ORPHAN_MIN_AGE).await {
        Ok(s) => {
            if !s.removed.is_empty() {
                let bytes: u64 = s.removed.iter().map(|r| r.1).sum();
                tracing::info!(objects = s.removed.len(), bytes, "orphan sweep");
            }
            app.telemetry
                .orphans_removed
                .fetch_add(s.removed.len() as u64, Ordering::Relaxed);
            if let Ok(mut d) = app.telemetry.blob_bytes.lock() {
                *d = s.kept_bytes;
            }
        }
        Err(e) => tracing::warn!(error = %e, "orphan sweep failed"),
    }
}

/// Housekeeping of `serve`: a pass at start-up, then every [`interval`].
pub async fn run(app: Arc<App>) {
    let every = interval(app.config.retain_s());
    loop {
        pass(&app).await;
        tokio::time::sleep(every).await;
    }
}
