//! Operational endpoints: liveness, readiness, Prometheus metrics, the OpenAPI document.

use super::{AppState, json_response};
use crate::service::errors::{ApiError, Code};
use crate::service::store::Store;
use crate::service::telemetry::{Snapshot, render};
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::json;
use std::sync::atomic::Ordering;

pub async fn healthz() -> Response {
    json_response(StatusCode::OK, &json!({"status": "ok"}))
}

pub async fn readyz(State(app): State<AppState>) -> Result<Response, ApiError> {
    if let Err(e) = app.store.ping().await {
        return Err(ApiError::new(
            Code::NotReady,
            format!("database unavailable: {e}"),
        ));
    }
    let files = app.files.clone();
    match tokio::task::spawn_blocking(move || files.probe()).await {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            return Err(ApiError::new(
                Code::NotReady,
                format!("data directory unavailable: {e}"),
            ));
        }
        Err(e) => return Err(ApiError::internal(e)),
    }
    if app.blobs.directory_files().map(|f| f.root()) != Some(app.files.root())
        && let Err(e) = app.blobs.probe().await
    {
        return Err(ApiError::new(
            Code::NotReady,
            format!("blob store unavailable: {e}"),
        ));
    }
    if app.shutting_down.load(Ordering::SeqCst) {
        return Err(ApiError::new(Code::NotReady, "shutting down"));
    }
    Ok(json_response(StatusCode::OK, &json!({"status": "ready"})))
}

pub async fn metrics(State(app): State<AppState>) -> Result<Response, ApiError> {
    let queue = match &app.store {
        Store::Postgres(pg) => Some(pg.queue_stats().await?),
        Store::Sqlite(_) => None,
    };
    let oldest_enqueued_s = match (&app.store, &queue) {
        (_, Some(q)) => q.oldest_enqueued_s,
        (Store::Sqlite(s), None) => s.oldest_enqueued_s().await?,
        (Store::Postgres(_), None) => 0.0,
    };
    let snap = Snapshot {
        oldest_enqueued_s,
        queue,
        jobs_by_status: app.store.counts_by_status().await?,
        running: app.executor.running_count(),
        cache_memory_hits: app.cache.memory_hits.load(Ordering::Relaxed),
        cache_disk_hits: app.cache.disk_hits.load(Ordering::Relaxed),
        cache_misses: app.cache.misses.load(Ordering::Relaxed),
        cache_bytes: app.cache.bytes(),
        cache_entries: app.cache.entries(),
        cache_budget: app.config.worker.cache_bytes,
        cache_disk_evictions: app.cache.disk_evictions.load(Ordering::Relaxed),
        data_dir_free_bytes: crate::service::quota::free_bytes(app.files.root()).ok(),
    };
    let text = render(&app.telemetry, &snap);
    Ok((
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
        .into_response())
}

pub const OPENAPI_YAML: &str = include_str!("../../../openapi.yaml");

pub async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI_YAML).into_response()
}
