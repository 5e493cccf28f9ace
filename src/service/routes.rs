//! HTTP routes under `/v1` plus the operational endpoints. The route table [`route_table`] is the
//! single source of the router and is compared with `openapi.yaml` by the tests.

use super::App;
use super::errors::{ApiError, Code};
use super::files::hash_bytes;
use super::metrics::{Snapshot, render};
use super::request::{Counts, JobRequest, StoredOptions};
use super::store::{Inserted, JobRow, MeshRow};
use crate::mesh::io::{MeshFormat, read_mesh_bytes, sniff_format};
use crate::mesh::validate::{ValidationOptions, validate_and_clean};
use axum::Json;
use axum::body::Body;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, FromRequestParts, Path, Query, Request, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{MethodRouter, delete, get, post};
use http_body_util::BodyExt;
use serde::Deserialize;
use serde::de::DeserializeOwned;
use serde_json::{Value, json};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;
use tokio::io::AsyncWriteExt;

pub type AppState = Arc<App>;

/// Every route: (method, path in OpenAPI syntax, handler).
pub fn route_table() -> Vec<(&'static str, &'static str, MethodRouter<AppState>)> {
    vec![
        ("GET", "/healthz", get(healthz)),
        ("GET", "/readyz", get(readyz)),
        ("GET", "/metrics", get(metrics)),
        ("GET", "/openapi.yaml", get(openapi)),
        ("POST", "/v1/meshes", post(upload_mesh)),
        ("GET", "/v1/meshes", get(list_meshes)),
        ("GET", "/v1/meshes/{id}", get(get_mesh)),
        ("DELETE", "/v1/meshes/{id}", delete(delete_mesh)),
        ("GET", "/v1/meshes/{id}/file", get(mesh_file)),
        ("POST", "/v1/jobs", post(create_job)),
        ("GET", "/v1/jobs", get(list_jobs)),
        ("GET", "/v1/jobs/{id}", get(get_job)),
        ("POST", "/v1/jobs/{id}/cancel", post(cancel_job)),
        ("GET", "/v1/jobs/{id}/result", get(job_result)),
    ]
}

/// `(method, path)` of every route.
pub fn route_list() -> Vec<(&'static str, &'static str)> {
    route_table().into_iter().map(|(m, p, _)| (m, p)).collect()
}

// ---------- extractors with problem+json rejections ----------

/// JSON body; syntax errors are 400 `malformed_json`, schema mismatches 422 (`unknown_field`
/// for an unknown field), a missing JSON content type 415, an oversized body 413.
pub struct ApiJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;
    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        match Json::<T>::from_request(req, state).await {
            Ok(Json(v)) => Ok(ApiJson(v)),
            Err(rej) => Err(json_rejection(rej)),
        }
    }
}

fn json_rejection(rej: JsonRejection) -> ApiError {
    let text = rej.body_text();
    match rej {
        JsonRejection::JsonSyntaxError(_) => ApiError::new(Code::MalformedJson, text),
        JsonRejection::JsonDataError(_) if text.contains("unknown field") => {
            ApiError::new(Code::UnknownField, text)
        }
        JsonRejection::JsonDataError(_) => ApiError::new(Code::InvalidRequest, text),
        JsonRejection::MissingJsonContentType(_) => ApiError::new(
            Code::UnsupportedMediaType,
            "expected a request body with Content-Type: application/json",
        ),
        _ if rej.status() == StatusCode::PAYLOAD_TOO_LARGE => {
            ApiError::new(Code::PayloadTooLarge, text)
        }
        _ => ApiError::new(Code::InvalidRequest, text),
    }
}

/// Query string; errors are 400 `invalid_query`.
pub struct ApiQuery<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, ApiError> {
        Query::<T>::try_from_uri(&parts.uri)
            .map(|q| ApiQuery(q.0))
            .map_err(|e| ApiError::new(Code::InvalidQuery, e.body_text()))
    }
}

/// A path parameter.
pub struct ApiPath(pub String);

impl<S: Send + Sync> FromRequestParts<S> for ApiPath {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        Path::<String>::from_request_parts(parts, state)
            .await
            .map(|p| ApiPath(p.0))
            .map_err(|e| ApiError::new(Code::RouteNotFound, e.body_text()))
    }
}

#[derive(Deserialize)]
pub struct Page {
    limit: Option<i64>,
    offset: Option<i64>,
}

impl Page {
    fn get(&self) -> Result<(i64, i64), ApiError> {
        let limit = self.limit.unwrap_or(20);
        let offset = self.offset.unwrap_or(0);
        if !(1..=1000).contains(&limit) {
            return Err(ApiError::new(
                Code::InvalidQuery,
                format!("limit = {limit} must be in [1, 1000]"),
            ));
        }
        if offset < 0 {
            return Err(ApiError::new(
                Code::InvalidQuery,
                format!("offset = {offset} must be >= 0"),
            ));
        }
        Ok((limit, offset))
    }
}

fn json_response(status: StatusCode, v: &Value) -> Response {
    (status, Json(v)).into_response()
}

fn with_location(mut r: Response, loc: &str) -> Response {
    if let Ok(v) = HeaderValue::from_str(loc) {
        r.headers_mut().insert(header::LOCATION, v);
    }
    r
}

// ---------- operational ----------

async fn healthz() -> Response {
    json_response(StatusCode::OK, &json!({"status": "ok"}))
}

async fn readyz(State(app): State<AppState>) -> Result<Response, ApiError> {
    if let Err(e) = app.store.ping().await {
        return Err(ApiError::new(
            Code::NotReady,
            format!("database unavailable: {e}"),
        ));
    }
    if app.shutting_down.load(Ordering::SeqCst) {
        return Err(ApiError::new(Code::NotReady, "shutting down"));
    }
    Ok(json_response(StatusCode::OK, &json!({"status": "ready"})))
}

async fn metrics(State(app): State<AppState>) -> Result<Response, ApiError> {
    let snap = Snapshot {
        jobs_by_status: app.store.counts_by_status().await?,
        running: app.executor.running_count(),
        cache_memory_hits: app.cache.memory_hits.load(Ordering::Relaxed),
        cache_disk_hits: app.cache.disk_hits.load(Ordering::Relaxed),
        cache_misses: app.cache.misses.load(Ordering::Relaxed),
        cache_bytes: app.cache.bytes(),
        cache_entries: app.cache.entries(),
        cache_budget: app.config.cache_bytes,
    };
    let text = render(&app.metrics, &snap);
    Ok((
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
        .into_response())
}

pub const OPENAPI_YAML: &str = include_str!("../../openapi.yaml");

async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI_YAML).into_response()
}

// ---------- meshes ----------

#[derive(Deserialize)]
pub struct UploadQuery {
    format: Option<String>,
}

/// Mesh format named by a Content-Type; `Ok(None)` for a generic type (sniff the bytes).
fn content_type_format(headers: &HeaderMap) -> Result<Option<MeshFormat>, ApiError> {
    let Some(ct) = headers.get(header::CONTENT_TYPE) else {
        return Ok(None);
    };
    let mime = ct
        .to_str()
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    match mime.as_str() {
        "" | "application/octet-stream" | "text/plain" => Ok(None),
        "model/obj" | "application/x-obj" | "text/x-obj" => Ok(Some(MeshFormat::Obj)),
        "model/off" | "model/x-off" | "application/x-off" | "text/x-off" => {
            Ok(Some(MeshFormat::Off))
        }
        "model/ply" | "model/x-ply" | "application/ply" | "application/x-ply" | "text/x-ply" => {
            Ok(Some(MeshFormat::Ply))
        }
        _ => Err(ApiError::new(
            Code::UnsupportedMediaType,
            format!(
                "Content-Type {mime:?} is not a mesh type (use model/obj, model/x-off, model/x-ply, \
                 application/octet-stream, or the `format` query parameter)"
            ),
        )),
    }
}

fn format_name(f: MeshFormat) -> &'static str {
    match f {
        MeshFormat::Obj => "obj",
        MeshFormat::Off => "off",
        MeshFormat::Ply => "ply",
    }
}

fn mesh_view(row: &MeshRow) -> Value {
    let mut v = json!({
        "id": row.id,
        "created_at": row.created_at,
        "format": row.format,
        "file_size": row.file_size,
        "file_hash": row.file_hash,
        "content_hash": row.content_hash,
    });
    if let Ok(Value::Object(r)) = serde_json::from_str::<Value>(&row.report) {
        for (k, x) in r {
            v[k] = x;
        }
    }
    v["links"] = json!({
        "self": format!("/v1/meshes/{}", row.id),
        "file": format!("/v1/meshes/{}/file", row.id),
    });
    v
}

async fn upload_mesh(
    State(app): State<AppState>,
    ApiQuery(q): ApiQuery<UploadQuery>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let declared = match &q.format {
        Some(f) => Some(MeshFormat::from_name(f).ok_or_else(|| {
            ApiError::new(
                Code::InvalidQuery,
                format!("format = {f:?}: expected obj, off or ply"),
            )
        })?),
        None => None,
    };
    let from_type = content_type_format(&headers)?;
    let max = app.config.max_upload_bytes;
    let too_large = || {
        ApiError::new(
            Code::PayloadTooLarge,
            format!("the upload exceeds the limit of {max} bytes"),
        )
    };
    if let Some(len) = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|s| s.parse::<u64>().ok())
        && len > max
    {
        return Err(too_large());
    }
    // Stream the body to a temporary file, hashing it on the way.
    let tmp = app.files.tmp_path();
    let guard = TmpGuard(Some(tmp.clone()));
    let mut file = tokio::fs::File::create(&tmp)
        .await
        .map_err(ApiError::internal)?;
    let mut hasher = blake3::Hasher::new();
    let mut size = 0u64;
    let mut body = body;
    let idle = Duration::from_secs(app.config.read_timeout_s);
    loop {
        let frame = match tokio::time::timeout(idle, body.frame()).await {
            Err(_) => {
                return Err(ApiError::new(
                    Code::RequestTimeout,
                    format!("no upload data received for {} s", idle.as_secs()),
                ));
            }
            Ok(None) => break,
            Ok(Some(Err(e))) => {
                return Err(ApiError::new(
                    Code::InvalidRequest,
                    format!("cannot read the body: {e}"),
                ));
            }
            Ok(Some(Ok(frame))) => frame,
        };
        if let Ok(data) = frame.into_data() {
            size += data.len() as u64;
            if size > max {
                return Err(too_large());
            }
            hasher.update(&data);
            file.write_all(&data).await.map_err(ApiError::internal)?;
        }
    }
    file.flush().await.map_err(ApiError::internal)?;
    drop(file);
    let file_hash = hasher.finalize().to_hex().to_string();
    let max_vertices = app.config.max_vertices;
    let tmp2 = tmp.clone();
    let parsed = tokio::task::spawn_blocking(move || -> Result<_, ApiError> {
        let bytes = std::fs::read(&tmp2).map_err(ApiError::internal)?;
        let format = declared.or(from_type).or_else(|| sniff_format(&bytes)).ok_or_else(|| {
            ApiError::new(
                Code::MeshParseError,
                "cannot recognise the mesh format; give it with the `format` query parameter or Content-Type",
            )
        })?;
        let read = read_mesh_bytes(&bytes, format, "upload")
            .map_err(|e| ApiError::new(Code::MeshParseError, e.to_string()))?;
        if read.mesh.n_vertices() > max_vertices {
            return Err(ApiError::new(
                Code::MeshTooLarge,
                format!("the mesh has {} vertices; the limit is {max_vertices}", read.mesh.n_vertices()),
            ));
        }
        let mut clean = validate_and_clean(&read.mesh, &ValidationOptions::default())
            .map_err(|e| ApiError::new(Code::InvalidMesh, e.to_string()))?;
        let mut w = read.warnings;
        w.append(&mut clean.report.warnings);
        clean.report.warnings = w;
        let content_hash = super::cache::mesh_content_hash(&clean.mesh);
        Ok((format, clean.report, content_hash))
    })
    .await
    .map_err(ApiError::internal)??;
    let (format, report, content_hash) = parsed;
    app.files
        .commit(&tmp, &app.files.mesh_path(&file_hash))
        .map_err(ApiError::internal)?;
    drop(guard);
    let row = MeshRow {
        id: uuid::Uuid::new_v4().to_string(),
        created_at: String::new(),
        format: format_name(format).into(),
        file_hash,
        file_size: size as i64,
        content_hash,
        vertices: report.vertices as i64,
        faces: report.faces as i64,
        report: serde_json::to_string(&report).map_err(ApiError::internal)?,
    };
    let row = app.store.insert_mesh(&row).await?;
    app.metrics.uploads.fetch_add(1, Ordering::Relaxed);
    app.metrics.upload_bytes.fetch_add(size, Ordering::Relaxed);
    let loc = format!("/v1/meshes/{}", row.id);
    Ok(with_location(
        json_response(StatusCode::CREATED, &mesh_view(&row)),
        &loc,
    ))
}

/// Removes a temporary upload file unless it was committed.
struct TmpGuard(Option<std::path::PathBuf>);

impl Drop for TmpGuard {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = std::fs::remove_file(p);
        }
    }
}

async fn list_meshes(
    State(app): State<AppState>,
    ApiQuery(page): ApiQuery<Page>,
) -> Result<Response, ApiError> {
    let (limit, offset) = page.get()?;
    let (rows, total) = app.store.list_meshes(limit, offset).await?;
    let items: Vec<Value> = rows.iter().map(mesh_view).collect();
    Ok(json_response(
        StatusCode::OK,
        &json!({"items": items, "total": total, "limit": limit, "offset": offset}),
    ))
}

async fn find_mesh(app: &App, id: &str) -> Result<MeshRow, ApiError> {
    app.store
        .get_mesh(id)
        .await?
        .ok_or_else(|| ApiError::new(Code::MeshNotFound, format!("no mesh with id {id:?}")))
}

async fn get_mesh(State(app): State<AppState>, ApiPath(id): ApiPath) -> Result<Response, ApiError> {
    let row = find_mesh(&app, &id).await?;
    Ok(json_response(StatusCode::OK, &mesh_view(&row)))
}

async fn mesh_file(
    State(app): State<AppState>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    let row = find_mesh(&app, &id).await?;
    let bytes = tokio::fs::read(app.files.mesh_path(&row.file_hash))
        .await
        .map_err(ApiError::internal)?;
    let ct = match row.format.as_str() {
        "obj" => "model/obj",
        "off" => "model/x-off",
        _ => "model/x-ply",
    };
    let etag = format!("\"{}\"", row.file_hash);
    Ok((
        [
            (header::CONTENT_TYPE, ct.to_string()),
            (header::ETAG, etag),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{}.{}\"", row.id, row.format),
            ),
        ],
        bytes,
    )
        .into_response())
}

async fn delete_mesh(
    State(app): State<AppState>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    match app.store.delete_mesh(&id).await? {
        Err(()) => Err(ApiError::new(
            Code::MeshInUse,
            format!("mesh {id} is used by an enqueued or processing job"),
        )),
        Ok(None) => Err(ApiError::new(
            Code::MeshNotFound,
            format!("no mesh with id {id:?}"),
        )),
        Ok(Some(unreferenced)) => {
            if let Some(hash) = unreferenced {
                let _ = tokio::fs::remove_file(app.files.mesh_path(&hash)).await;
            }
            Ok(StatusCode::NO_CONTENT.into_response())
        }
    }
}

// ---------- jobs ----------

async fn job_view(app: &App, row: &JobRow, full: bool) -> Result<Value, ApiError> {
    let queue_position = if row.status == "enqueued" {
        Some(app.store.queue_position(row.seq).await?)
    } else {
        None
    };
    let (stage, progress) = match (row.status.as_str(), app.executor.running_job(&row.id)) {
        ("processing", Some(r)) => match r.progress.lock().ok().and_then(|p| *p) {
            Some((s, f)) => (Some(s.as_str()), Some(f)),
            None => (None, Some(0.0)),
        },
        ("processing", None) => (None, Some(0.0)),
        ("succeeded", _) => (None, Some(1.0)),
        _ => (None, None),
    };
    let error = match (&row.error_code, &row.error_message) {
        (Some(c), m) => json!({"code": c, "message": m.clone().unwrap_or_default()}),
        _ => Value::Null,
    };
    let mut v = json!({
        "id": row.id,
        "status": row.status,
        "source": row.source_id,
        "target": row.target_id,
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
        v["options"] = json!(stored.map(|r| r.options.unwrap_or_default()));
        v["result"] = if row.status == "succeeded" {
            json!(format!("/v1/jobs/{}/result", row.id))
        } else {
            Value::Null
        };
    }
    Ok(v)
}

fn idempotency_key(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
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

async fn create_job(
    State(app): State<AppState>,
    headers: HeaderMap,
    ApiJson(req): ApiJson<JobRequest>,
) -> Result<Response, ApiError> {
    let key = idempotency_key(&headers)?;
    let canonical = serde_json::to_string(&req).map_err(ApiError::internal)?;
    let request_hash = hash_bytes(canonical.as_bytes());
    let counts = |m: &MeshRow| Counts {
        vertices: m.vertices as usize,
        faces: m.faces as usize,
    };
    let mesh = |id: String| {
        let app = app.clone();
        async move {
            app.store
                .get_mesh(&id)
                .await?
                .ok_or_else(|| ApiError::new(Code::UnknownMesh, format!("no mesh with id {id:?}")))
        }
    };
    let s = mesh(req.source.clone()).await?;
    let t = mesh(req.target.clone()).await?;
    req.validate(counts(&s), counts(&t))?;
    // A replay of a known key is answered even when the queue is full.
    let known = match &key {
        Some(k) => app.store.job_by_key(k).await?.is_some(),
        None => false,
    };
    let enqueued = app.store.count_status("enqueued").await?;
    if !known && enqueued >= app.config.queue_bound as i64 {
        app.metrics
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
    let id = uuid::Uuid::new_v4().to_string();
    let inserted = app
        .store
        .insert_job(&id, &s.id, &t.id, &canonical, &request_hash, key.as_deref())
        .await?;
    let (row, replayed) = match inserted {
        Inserted::New(r) => (r, false),
        Inserted::Existing(r) if r.request_hash == request_hash => (r, true),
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
    let view = job_view(&app, &row, false).await?;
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

const STATUSES: [&str; 5] = ["enqueued", "processing", "succeeded", "failed", "canceled"];

async fn list_jobs(
    State(app): State<AppState>,
    ApiQuery(q): ApiQuery<JobListQuery>,
) -> Result<Response, ApiError> {
    let (limit, offset) = Page {
        limit: q.limit,
        offset: q.offset,
    }
    .get()?;
    if let Some(s) = &q.status
        && !STATUSES.contains(&s.as_str())
    {
        return Err(ApiError::new(
            Code::InvalidQuery,
            format!("status = {s:?}: expected one of {STATUSES:?}"),
        ));
    }
    let (rows, total) = app
        .store
        .list_jobs(q.status.as_deref(), limit, offset)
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

async fn find_job(app: &App, id: &str) -> Result<JobRow, ApiError> {
    app.store
        .get_job(id)
        .await?
        .ok_or_else(|| ApiError::new(Code::JobNotFound, format!("no job with id {id:?}")))
}

async fn get_job(State(app): State<AppState>, ApiPath(id): ApiPath) -> Result<Response, ApiError> {
    let row = find_job(&app, &id).await?;
    Ok(json_response(
        StatusCode::OK,
        &job_view(&app, &row, true).await?,
    ))
}

async fn cancel_job(
    State(app): State<AppState>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    let row = find_job(&app, &id).await?;
    match row.status.as_str() {
        "enqueued" if app.store.cancel_enqueued(&id).await? => {}
        "enqueued" | "processing" => {
            // Claimed meanwhile, or running: signal the worker; it records `canceled`.
            app.executor.cancel(&id, "api");
        }
        s => {
            return Err(ApiError::new(
                Code::JobFinished,
                format!("job {id} has already finished ({s})"),
            ));
        }
    }
    let row = find_job(&app, &id).await?;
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

async fn job_result(
    State(app): State<AppState>,
    ApiPath(id): ApiPath,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let row = find_job(&app, &id).await?;
    let (Some(hash), "succeeded") = (&row.result_hash, row.status.as_str()) else {
        return Err(ApiError::new(
            Code::ResultNotReady,
            format!(
                "job {id} is {}; a result exists only once it has succeeded",
                row.status
            ),
        ));
    };
    let gzip = accepts_gzip(&headers);
    let etag = if gzip {
        format!("\"{hash}-gzip\"")
    } else {
        format!("\"{hash}\"")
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
    let path = app.files.result_path(hash);
    let bytes = tokio::fs::read(&path).await.map_err(ApiError::internal)?;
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
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    common(&mut r);
    Ok(r)
}

// ---------- fallbacks ----------

pub async fn route_not_found(req: Request) -> ApiError {
    ApiError::new(
        Code::RouteNotFound,
        format!("no route {} {}", req.method(), req.uri().path()),
    )
}

/// Does `path` match the route pattern (`{x}` matches one segment)?
pub fn path_matches(pattern: &str, path: &str) -> bool {
    let (p, q): (Vec<_>, Vec<_>) = (pattern.split('/').collect(), path.split('/').collect());
    p.len() == q.len()
        && p.iter()
            .zip(&q)
            .all(|(a, b)| (a.starts_with('{') && !b.is_empty()) || a == b)
}

pub async fn method_not_allowed(req: Request) -> Response {
    let path = req.uri().path().to_string();
    let mut allowed: Vec<&str> = route_list()
        .into_iter()
        .filter(|(_, p)| path_matches(p, &path))
        .map(|(m, _)| m)
        .collect();
    if allowed.contains(&"GET") {
        allowed.push("HEAD");
    }
    let mut r = ApiError::new(
        Code::MethodNotAllowed,
        format!("method {} is not allowed on {path}", req.method()),
    )
    .into_response();
    if let Ok(v) = HeaderValue::from_str(&allowed.join(", ")) {
        r.headers_mut().insert(header::ALLOW, v);
    }
    r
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
