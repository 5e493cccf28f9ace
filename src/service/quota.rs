//! Per-owner quotas and the free-space check (issue 17), checked before an upload is received
//! or a job is queued.
//!
//! `--quota-bytes` caps what an owner stores (its mesh files, model files and results),
//! `--quota-meshes` its meshes: over either, an upload is answered 507 with code
//! `quota_bytes_exceeded` / `quota_meshes_exceeded`. `--quota-jobs` caps its jobs in flight
//! (enqueued and processing): one more is 429 `quota_jobs_exceeded` with `Retry-After`. The
//! owner is the API key (rows made with `--auth off` are one owner; admins have quotas too).
//! `--min-free-bytes` keeps that much free on the data directory's file system: an upload
//! (whose `Content-Length`, when given, is counted ahead of receiving it) or a job (whose result
//! needs room) that would leave less is 507 `insufficient_storage`.
//!
//! Each check runs twice: early, from the store's figures, so that a request over a quota is
//! refused before its body is received or parsed; and last, under the owner's [`QuotaLocks`]
//! guard, held from that final check until the new row is inserted ([`QuotaLocks::hold`]).
//! So two uploads (or jobs) of one owner arriving together cannot both pass a quota that has
//! room for one: the second one's final check sees the first one's row. The guard is per
//! process: one SQLite data directory has one process (its lock); on PostgreSQL the API
//! processes of one deployment (usually one, `serve --compute off`) each serialise their own
//! requests, so N API processes can overshoot by at most N - 1 requests.

use super::App;
use super::auth::Caller;
use super::errors::{ApiError, Code};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// One async mutex per owner, held around the final quota check and the insert of the row it
/// admits (see the module doc). Taken only when a quota is set.
#[derive(Default)]
pub struct QuotaLocks {
    owners: Mutex<HashMap<Option<String>, Arc<tokio::sync::Mutex<()>>>>,
}

impl QuotaLocks {
    /// The guard of `owner`'s quota (waits while another request of that owner holds it).
    pub async fn hold(&self, owner: Option<&str>) -> tokio::sync::OwnedMutexGuard<()> {
        let m = {
            let mut g = self.owners.lock().unwrap_or_else(|p| p.into_inner());
            g.entry(owner.map(str::to_string)).or_default().clone()
        };
        m.lock_owned().await
    }
}

/// Whether a storage quota applies (the final check and its guard are needed).
pub fn storage_quota_set(app: &App, mesh: bool) -> bool {
    app.config.quota_bytes.is_some() || (mesh && app.config.quota_meshes.is_some())
}

/// The request's `Content-Length` (0 when absent or malformed): counted before the body is
/// received.
pub fn content_length(headers: &axum::http::HeaderMap) -> u64 {
    headers
        .get(axum::http::header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(0)
}

/// Seconds of `Retry-After` on a 429 `quota_jobs_exceeded`.
pub const JOBS_RETRY_AFTER_S: u64 = 5;

/// Free bytes of the file system holding `path` (for unprivileged users).
pub fn free_bytes(path: &std::path::Path) -> std::io::Result<u64> {
    let s = rustix::fs::statvfs(path)?;
    Ok(s.f_bavail.saturating_mul(s.f_frsize))
}

/// 507 `insufficient_storage` when `incoming` more bytes would leave less than
/// `--min-free-bytes` free on the data directory's file system.
pub fn check_free_space(app: &App, incoming: u64) -> Result<(), ApiError> {
    let min = app.config.min_free_bytes;
    if min == 0 {
        return Ok(());
    }
    let free = free_bytes(app.files.root()).map_err(ApiError::internal)?;
    if free.saturating_sub(incoming) < min {
        return Err(ApiError::new(
            Code::InsufficientStorage,
            format!(
                "the data directory has {free} bytes free; this service keeps at least {min} \
                 free (--min-free-bytes){}",
                if incoming > 0 {
                    format!(" and the upload has {incoming} bytes")
                } else {
                    String::new()
                }
            ),
        ));
    }
    Ok(())
}

/// Before storing `incoming` bytes for `caller` (`mesh`: a new mesh row): the byte and mesh
/// quotas, then the free space.
pub async fn check_storage(
    app: &App,
    caller: &Caller,
    incoming: u64,
    mesh: bool,
) -> Result<(), ApiError> {
    let c = &app.config;
    if c.quota_bytes.is_some() || (mesh && c.quota_meshes.is_some()) {
        let u = app.store.usage(caller.owner.as_deref()).await?;
        if mesh
            && let Some(q) = c.quota_meshes
            && u.meshes as u64 >= q
        {
            return Err(ApiError::new(
                Code::QuotaMeshesExceeded,
                format!(
                    "this owner has {} meshes, the quota is {q} (--quota-meshes); delete one first",
                    u.meshes
                ),
            ));
        }
        if let Some(q) = c.quota_bytes
            && u.bytes as u64 + incoming > q
        {
            return Err(ApiError::new(
                Code::QuotaBytesExceeded,
                format!(
                    "this owner stores {} bytes; {incoming} more would exceed the quota of {q} \
                     bytes (--quota-bytes)",
                    u.bytes
                ),
            ));
        }
    }
    check_free_space(app, incoming)
}

/// Before queuing a job for `caller`: the jobs-in-flight quota (429), then the free space.
pub async fn check_job(app: &App, caller: &Caller) -> Result<(), ApiError> {
    if let Some(q) = app.config.quota_jobs {
        let u = app.store.usage(caller.owner.as_deref()).await?;
        if u.jobs_in_flight as u64 >= q {
            let mut e = ApiError::new(
                Code::QuotaJobsExceeded,
                format!(
                    "this owner has {} jobs enqueued or processing, the quota is {q} \
                     (--quota-jobs); retry when one has finished",
                    u.jobs_in_flight
                ),
            );
            e.retry_after = Some(JOBS_RETRY_AFTER_S);
            return Err(e);
        }
    }
    check_free_space(app, 0)
}
