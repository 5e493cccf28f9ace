//! `/v1/jobs`: create (idempotent, bounded queue), list, get, cancel, and the immutable result
//! (strong ETag, gzip on request).

use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::{AppState, Page, json_response, with_location};
use crate::service::App;
use crate::service::auth::Caller;
use crate::service::blobs::{mesh_key, result_key};
use crate::service::errors::{ApiError, Code};
use crate::service::files::hash_bytes;
use crate::service::request::{Counts, JobRequest, StoredOptions};
use crate::service::store::{Inserted, JobRow, MeshRow, NewJob};
use crate::service::task::{CanceledBy, JobStatus};
use axum::Extension;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::{Value, json};
use std::sync::atomic::Ordering;

async fn job_view(app: &App, row: &JobRow, full: bool) -> Result<Value, ApiError> {
    let queue_position = if row.status == JobStatus::Enqueued {
        Some(app.store.queue_position(row.seq).await?)
    } else {
        None
    };
    // Progress of a job running in this process is read from memory; of a job running in a
    // worker process, from the store (written by its heartbeat, at most a second old).
    let (stage, progress) = match (row.status, app.executor.running_job(&row.id)) {
        (JobStatus::Processing, Some(r)) => match r.progress.lock().ok().and_then(|p| *p) {
            Some((s, f)) => (Some(s.as_str().to_string()), Some(f)),
            None => (None, Some(0.0)),
        },
        (JobStatus::Processing, None) => (row.stage.clone(), Some(row.progress.unwrap_or(0.0))),
        (JobStatus::Succeeded, _) => (None, Some(1.0)),
        _ => (None, None),
    };
    let error = match (&row.error_code, &row.error_message) {
        (Some(c), m) => json!({"code": c, "message": m.clone().unwrap_or_default()}),
        _ => Value::Null,
    };
    let learn = row.kind == "learn";
    // A training job's model has the job's id, once it has succeeded.
    let model = match (learn, row.status) {
        (true, JobStatus::Succeeded) => Some(row.id.clone()),
        (true, _) => None,
        (false, _) => row.model_id.clone(),
    };
    let mut v = json!({
        "id": row.id,
        "kind": row.kind,
        "status": row.status,
        "source": row.source_id,
        "target": row.target_id,
        "model": model,
        "enqueued_at": row.enqueued_at,
        "queue_position": queue_position,
    });
    if full {
        let stored: Option<StoredOptions> = serde_json::from_str(&row.request).ok();
        v["started_at"] = json!(row.started_at);
        v["finished_at"] = json!(row.finished_at);
        v["duration_s"] = json!(row.duration_s);
        v["attempts"] = json!(row.attempts);
        v["stage"] = json!(stage);
        v["progress"] = json!(progress);
        v["error"] = error;
        v["canceled_by"] = json!(row.canceled_by);
        v["options"] = if learn {
            Value::Null
        } else {
            json!(stored.map(|r| r.options.unwrap_or_default()))
        };
        v["result"] = match (learn, row.status) {
            (true, JobStatus::Succeeded) => json!(format!("/v1/models/{}", row.id)),
            (false, JobStatus::Succeeded) => json!(format!("/v1/jobs/{}/result", row.id)),
            _ => Value::Null,
        };
    }
    Ok(v)
}

pub(super) fn idempotency_key(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let Some(v) = headers.get("idempotency-key") else {
        return Ok(None);
    };
    let s = v.to_str().unwrap_or("");
    if s.is_empty() || s.len() > 255 || !s.bytes().all(|b| (0x21..0x7f).contains(&b)) {
        return Err(ApiError::new(
            Code::InvalidIdempotencyKey,
            "Idempotency-Key must be 1 to 255 visible ASCII characters",
        ));
    }
    Ok(Some(s.to_string()))
}

pub async fn create(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    headers: HeaderMap,
    ApiJson(req): ApiJson<JobRequest>,
) -> Result<Response, ApiError> {
    // Stored per owner: another owner's equal key is another key.
    let key = idempotency_key(&headers)?.map(|k| caller.scoped_key(&k));
    let canonical = serde_json::to_string(&req).map_err(ApiError::internal)?;
    let request_hash = hash_bytes(canonical.as_bytes());
    let counts = |m: &MeshRow| Counts {
        vertices: m.vertices as usize,
        faces: m.faces as usize,
    };
    let mesh = |id: String| {
        let (app, caller) = (app.clone(), caller.clone());
        async move {
            app.store
                .get_mesh(&id)
                .await?
                .filter(|m| caller.sees(m.owner.as_deref()))
                .ok_or_else(|| ApiError::new(Code::UnknownMesh, format!("no mesh with id {id:?}")))
        }
    };
    let s = mesh(req.source.clone()).await?;
    let t = mesh(req.target.clone()).await?;
    req.validate(counts(&s), counts(&t))?;
    req.check_limits(counts(&s), counts(&t), &app.config.limits)?;
    if let Some(m) = &req.model {
        super::models::model_for_job(&app, &caller, m, req.options().k).await?;
    }
    let id = uuid::Uuid::new_v4().to_string();
    let new = NewJob {
        model_id: req.model.as_deref(),
        owner: caller.owner.as_deref(),
        ..NewJob::new(&id, &s.id, &t.id, &canonical, &request_hash, key.as_deref())
    };
    enqueue(&app, &caller, &new).await
}

/// Insert a checked job (`job.idempotency_key` already scoped to its owner) unless the queue is
/// full, and answer 202 with its summary, `Location` and `Retry-After`; a replay of a known
/// Idempotency-Key is answered with its job even when the queue is full.
pub(super) async fn enqueue(
    app: &AppState,
    caller: &Caller,
    job: &NewJob<'_>,
) -> Result<Response, ApiError> {
    let known = match job.idempotency_key {
        Some(k) => app.store.job_by_key(k).await?.is_some(),
        None => false,
    };
    // The jobs-in-flight quota is checked and the job inserted under the owner's guard, so two
    // concurrent posts cannot both take the last slot.
    let _quota = match (known, app.config.quota_jobs) {
        (false, Some(_)) => Some(app.quota_locks.hold(caller.owner.as_deref()).await),
        _ => None,
    };
    if !known {
        crate::service::quota::check_job(app, caller).await?;
    }
    let enqueued = app.store.count_status(JobStatus::Enqueued).await?;
    if !known && enqueued >= app.config.queue_bound as i64 {
        app.telemetry
            .jobs_rejected_queue_full
            .fetch_add(1, Ordering::Relaxed);
        let mut e = ApiError::new(
            Code::QueueFull,
            format!(
                "{enqueued} jobs are waiting (bound {}); retry later",
                app.config.queue_bound
            ),
        );
        e.retry_after = Some(5);
        return Err(e);
    }
    let (row, replayed) = match app.store.insert_job(job).await? {
        Inserted::New(r) => (r, false),
        Inserted::MeshMissing => {
            return Err(ApiError::new(
                Code::UnknownMesh,
                format!(
                    "mesh {:?} or {:?} was deleted meanwhile",
                    job.source_id, job.target_id
                ),
            ));
        }
        Inserted::ModelMissing => {
            return Err(ApiError::new(
                Code::UnknownModel,
                format!(
                    "model {:?} was deleted meanwhile",
                    job.model_id.unwrap_or_default()
                ),
            ));
        }
        Inserted::Existing(r) if r.request_hash == job.request_hash => (r, true),
        Inserted::Existing(r) => {
            return Err(ApiError::new(
                Code::IdempotencyKeyReused,
                format!(
                    "Idempotency-Key already used for job {} with a different body",
                    r.id
                ),
            ));
        }
    };
    if !replayed {
        app.executor.wake.notify_one();
    }
    let view = job_view(app, &row, false).await?;
    let loc = format!("/v1/jobs/{}", row.id);
    let mut resp = with_location(json_response(StatusCode::ACCEPTED, &view), &loc);
    resp.headers_mut()
        .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
    if replayed {
        resp.headers_mut()
            .insert("idempotent-replayed", HeaderValue::from_static("true"));
    }
    Ok(resp)
}

#[derive(Deserialize)]
pub struct JobListQuery {
    status: Option<String>,
    limit: Option<i64>,
    offset: Option<i64>,
}

pub async fn list(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiQuery(q): ApiQuery<JobListQuery>,
) -> Result<Response, ApiError> {
    let (limit, offset) = Page {
        limit: q.limit,
        offset: q.offset,
    }
    .get()?;
    let status = match &q.status {
        Some(s) => Some(
            s.parse::<JobStatus>()
                .map_err(|e| ApiError::new(Code::InvalidQuery, e.to_string()))?,
        ),
        None => None,
    };
    let (rows, total) = app
        .store
        .list_jobs(caller.scope(), status, limit, offset)
        .await?;
    let mut items = Vec::with_capacity(rows.len());
    for r in &rows {
        items.push(job_view(&app, r, true).await?);
    }
    Ok(json_response(
        StatusCode::OK,
        &json!({"items": items, "total": total, "limit": limit, "offset": offset}),
    ))
}

/// The job `id` if the caller may see it (another owner's job is not found).
async fn find_job(app: &App, caller: &Caller, id: &str) -> Result<JobRow, ApiError> {
    app.store
        .get_job(id)
        .await?
        .filter(|j| caller.sees(j.owner.as_deref()))
        .ok_or_else(|| ApiError::new(Code::JobNotFound, format!("no job with id {id:?}")))
}

pub async fn get_one(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    let row = find_job(&app, &caller, &id).await?;
    Ok(json_response(
        StatusCode::OK,
        &job_view(&app, &row, true).await?,
    ))
}

pub async fn cancel(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    let row = find_job(&app, &caller, &id).await?;
    match row.status {
        JobStatus::Enqueued if app.store.cancel_enqueued(&id).await? => {}
        JobStatus::Enqueued | JobStatus::Processing => {
            // Claimed meanwhile, or running: the request is stored first (a worker process
            // reads it at its next heartbeat; an executor that registers the job after this
            // reads it then; after a restart the job is recorded canceled), then a job running
            // in this process is signalled at once; the executor records `canceled`.
            app.store.request_cancel(&id).await?;
            app.executor.cancel(&id, CanceledBy::Api);
        }
        s @ (JobStatus::Succeeded | JobStatus::Failed | JobStatus::Canceled) => {
            return Err(ApiError::new(
                Code::JobFinished,
                format!("job {id} has already finished ({s})"),
            ));
        }
    }
    let row = find_job(&app, &caller, &id).await?;
    Ok(json_response(
        StatusCode::ACCEPTED,
        &job_view(&app, &row, true).await?,
    ))
}

fn accepts_gzip(headers: &HeaderMap) -> bool {
    headers
        .get_all(header::ACCEPT_ENCODING)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|item| {
            let mut parts = item.split(';');
            let name = parts.next().unwrap_or("").trim();
            let q_zero = parts.any(|p| {
                let p = p.trim();
                p.strip_prefix("q=")
                    .is_some_and(|q| q.trim().parse::<f64>().ok() == Some(0.0))
            });
            (name.eq_ignore_ascii_case("gzip") || name == "*") && !q_zero
        })
}

fn etag_matches(headers: &HeaderMap, etag: &str) -> bool {
    headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(|t| t.trim().trim_start_matches("W/"))
        .any(|t| t == "*" || t == etag)
}

/// `?format=` of the result route.
#[derive(Deserialize)]
pub struct ResultQuery {
    format: Option<String>,
}

/// The two forms of a result: the stored JSON, or the binary form of
/// [`crate::service::result_bin`] (meshes and maps as typed arrays).
#[derive(Clone, Copy, PartialEq)]
enum ResultFormat {
    Json,
    Bin,
}

pub async fn result(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiPath(id): ApiPath,
    ApiQuery(q): ApiQuery<ResultQuery>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let format = match q.format.as_deref() {
        None | Some("json") => ResultFormat::Json,
        Some("bin") => ResultFormat::Bin,
        Some(f) => {
            return Err(ApiError::new(
                Code::InvalidQuery,
                format!("format = {f:?} must be json or bin"),
            ));
        }
    };
    let row = find_job(&app, &caller, &id).await?;
    if row.kind == "learn" {
        return Err(ApiError::new(
            Code::ResultUnavailable,
            format!(
                "job {id} is a training job: its result is the model /v1/models/{id} once it \
                 has succeeded"
            ),
        ));
    }
    let (Some(hash), JobStatus::Succeeded) = (&row.result_hash, row.status) else {
        return Err(ApiError::new(
            Code::ResultNotReady,
            format!(
                "job {id} is {}; a result exists only once it has succeeded",
                row.status
            ),
        ));
    };
    let gzip = accepts_gzip(&headers);
    let tag = match format {
        ResultFormat::Json => hash.clone(),
        ResultFormat::Bin => format!("{hash}-bin{}", crate::service::result_bin::VERSION),
    };
    let etag = if gzip {
        format!("\"{tag}-gzip\"")
    } else {
        format!("\"{tag}\"")
    };
    let common = |r: &mut Response| {
        let h = r.headers_mut();
        if let Ok(v) = HeaderValue::from_str(&etag) {
            h.insert(header::ETAG, v);
        }
        h.insert(header::VARY, HeaderValue::from_static("accept-encoding"));
        h.insert(
            header::CACHE_CONTROL,
            HeaderValue::from_static("public, max-age=31536000, immutable"),
        );
    };
    if etag_matches(&headers, &etag) {
        let mut r = StatusCode::NOT_MODIFIED.into_response();
        common(&mut r);
        return Ok(r);
    }
    let mut bytes = app
        .blobs
        .get(&result_key(hash))
        .await
        .map_err(ApiError::internal)?
        .ok_or_else(|| {
            ApiError::internal(format!(
                "job {id}: its result {hash} is missing from the blob store"
            ))
        })?;
    if format == ResultFormat::Bin {
        let source = mesh_of(&app, &row.source_id).await?;
        let target = mesh_of(&app, &row.target_id).await?;
        bytes = bytes::Bytes::from(
            tokio::task::spawn_blocking(move || encode_bin(&bytes, &source, &target))
                .await
                .map_err(ApiError::internal)??,
        );
    }
    let mut r = if gzip {
        let gz = tokio::task::spawn_blocking(move || {
            use std::io::Write;
            let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
            e.write_all(&bytes)?;
            e.finish()
        })
        .await
        .map_err(ApiError::internal)?
        .map_err(ApiError::internal)?;
        let mut r = gz.into_response();
        r.headers_mut()
            .insert(header::CONTENT_ENCODING, HeaderValue::from_static("gzip"));
        r
    } else {
        bytes.into_response()
    };
    let content_type = match format {
        ResultFormat::Json => "application/json",
        ResultFormat::Bin => "application/octet-stream",
    };
    r.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    common(&mut r);
    Ok(r)
}

/// The stored row of a job's mesh (a job's meshes cannot be deleted while it runs, but may be
/// afterwards: then the binary form is unavailable).
async fn mesh_of(app: &App, id: &str) -> Result<(MeshRow, bytes::Bytes), ApiError> {
    let gone = || {
        ApiError::new(
            Code::ResultUnavailable,
            format!("mesh {id} of this job was deleted; only the JSON result is available"),
        )
    };
    let row = app.store.get_mesh(id).await?.ok_or_else(gone)?;
    let file = app
        .blobs
        .get(&mesh_key(&row.file_hash))
        .await
        .map_err(ApiError::internal)?
        .ok_or_else(gone)?;
    Ok((row, file))
}

fn encode_bin(
    result: &[u8],
    source: &(MeshRow, bytes::Bytes),
    target: &(MeshRow, bytes::Bytes),
) -> Result<Vec<u8>, ApiError> {
    let load = |(row, file): &(MeshRow, bytes::Bytes)| {
        let format = crate::mesh::io::MeshFormat::from_name(&row.format)
            .ok_or_else(|| ApiError::internal(format!("mesh {}: format {}", row.id, row.format)))?;
        crate::service::ingest::read_clean(file, format, &row.id).map_err(ApiError::internal)
    };
    let (s, t) = (load(source)?, load(target)?);
    let v: Value = serde_json::from_slice(result).map_err(ApiError::internal)?;
    // A result written before the binary form existed lacks `initial_map` / `flow_map`.
    crate::service::result_bin::encode(&v, &s, &t).map_err(|e| {
        ApiError::new(
            Code::ResultUnavailable,
            format!("the binary form cannot be built from this stored result: {e}"),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gzip_negotiation_and_etag_matching() {
        let mut h = HeaderMap::new();
        h.insert(
            header::ACCEPT_ENCODING,
            HeaderValue::from_static("br, gzip;q=0.5"),
        );
        assert!(accepts_gzip(&h));
        h.insert(
            header::ACCEPT_ENCODING,
            HeaderValue::from_static("gzip;q=0, br"),
        );
        assert!(!accepts_gzip(&h));
        h.insert(
            header::IF_NONE_MATCH,
            HeaderValue::from_static("\"a\", W/\"b\""),
        );
        assert!(etag_matches(&h, "\"b\""));
        assert!(!etag_matches(&h, "\"c\""));
    }
}
