//! `/v1/meshes`: upload (streamed, hashed, parsed, validated, committed), list, get, download,
//! delete.

use super::extract::{ApiPath, ApiQuery};
use super::{AppState, Page, json_response, with_location};
use crate::mesh::io::ReadLimits;
use crate::service::App;
use crate::service::auth::Caller;
use crate::service::blobs::mesh_key;
use crate::service::errors::{ApiError, Code};
use crate::service::ingest::{self, IngestError, Limits, Parsed};
use crate::service::quota;
use crate::service::retention;
use crate::service::store::MeshRow;
use axum::Extension;
use axum::body::Body;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::{Value, json};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

#[derive(Deserialize)]
pub struct UploadQuery {
    format: Option<String>,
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

/// One upload counted in a gauge while the value lives (also when the request is dropped).
struct Waiting<'a>(&'a AtomicU64);

impl<'a> Waiting<'a> {
    fn new(g: &'a AtomicU64) -> Waiting<'a> {
        g.fetch_add(1, Ordering::Relaxed);
        Waiting(g)
    }
}

impl Drop for Waiting<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

/// `POST /v1/meshes`: the steps of [`ingest`], then the row.
pub async fn upload(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiQuery(q): ApiQuery<UploadQuery>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let declared = ingest::declared_format(q.format.as_deref(), &headers)?;
    let limits = Limits {
        max_bytes: app.config.max_upload_bytes,
        idle: Duration::from_secs(app.config.read_timeout_s),
        total: Duration::from_secs(app.config.upload_timeout_s),
        read: ReadLimits {
            max_vertices: app.config.max_vertices,
            max_faces: app.config.max_faces,
        },
    };
    // Quotas and free space: with the announced length before receiving, with the received
    // size after (the body may have had no Content-Length).
    quota::check_storage(&app, &caller, quota::content_length(&headers), true).await?;
    let received = ingest::receive(&app.files, &headers, body, &limits).await?;
    quota::check_storage(&app, &caller, received.size, true).await?;
    let path = received.path().map(|p| p.to_path_buf());
    // --max-concurrent-parses: the file is read whole and parsed under a slot.
    let waiting = Waiting::new(&app.telemetry.upload_parses_waiting);
    let slot = app.parse_slots.acquire().await;
    drop(waiting);
    let _slot = slot.map_err(ApiError::internal)?;
    let delay = Duration::from_millis(app.config.debug_parse_delay_ms);
    let parsed = app
        .parse_threads
        .run(move || -> Result<Parsed, IngestError> {
            std::thread::sleep(delay);
            let bytes = match path {
                Some(p) => {
                    // A header over the caps is refused from the file's first bytes.
                    let mut head = Vec::new();
                    std::io::Read::read_to_end(
                        &mut std::io::Read::take(std::fs::File::open(&p)?, ingest::HEAD_BYTES),
                        &mut head,
                    )?;
                    if let Some(e) = ingest::over_limit_in_head(&head, declared, &limits.read) {
                        return Err(e);
                    }
                    std::fs::read(p)?
                }
                None => Vec::new(),
            };
            ingest::parse(bytes, declared, &limits.read)
        })
        .await??;
    drop(_slot);
    let (file_hash, size) = (received.file_hash.clone(), received.size);
    received.commit(&app.blobs).await?;
    // The final quota check and the insert, under the owner's guard: a concurrent upload of
    // the same owner sees this row. (Refused here, the committed file is left to the orphan
    // sweep, or to the rows of equal uploads.)
    let _quota = if quota::storage_quota_set(&app, true) {
        let guard = app.quota_locks.hold(caller.owner.as_deref()).await;
        quota::check_storage(&app, &caller, size, true).await?;
        Some(guard)
    } else {
        None
    };
    let row = MeshRow {
        id: uuid::Uuid::new_v4().to_string(),
        created_at: String::new(),
        format: ingest::format_name(parsed.format).into(),
        file_hash,
        file_size: size as i64,
        content_hash: parsed.content_hash,
        vertices: parsed.report.vertices as i64,
        faces: parsed.report.faces as i64,
        report: serde_json::to_string(&parsed.report).map_err(ApiError::internal)?,
        owner: caller.owner.clone(),
    };
    let row = app.store.insert_mesh(&row).await?;
    app.telemetry.uploads.fetch_add(1, Ordering::Relaxed);
    app.telemetry
        .upload_bytes
        .fetch_add(size, Ordering::Relaxed);
    let loc = format!("/v1/meshes/{}", row.id);
    Ok(with_location(
        json_response(StatusCode::CREATED, &mesh_view(&row)),
        &loc,
    ))
}

pub async fn list(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiQuery(page): ApiQuery<Page>,
) -> Result<Response, ApiError> {
    let (limit, offset) = page.get()?;
    let (rows, total) = app.store.list_meshes(caller.scope(), limit, offset).await?;
    let items: Vec<Value> = rows.iter().map(mesh_view).collect();
    Ok(json_response(
        StatusCode::OK,
        &json!({"items": items, "total": total, "limit": limit, "offset": offset}),
    ))
}

/// The mesh `id` if the caller may see it (another owner's mesh is not found).
async fn find_mesh(app: &App, caller: &Caller, id: &str) -> Result<MeshRow, ApiError> {
    app.store
        .get_mesh(id)
        .await?
        .filter(|m| caller.sees(m.owner.as_deref()))
        .ok_or_else(|| ApiError::new(Code::MeshNotFound, format!("no mesh with id {id:?}")))
}

pub async fn get_one(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    let row = find_mesh(&app, &caller, &id).await?;
    Ok(json_response(StatusCode::OK, &mesh_view(&row)))
}

pub async fn file(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    let row = find_mesh(&app, &caller, &id).await?;
    let bytes = app
        .blobs
        .get(&mesh_key(&row.file_hash))
        .await
        .map_err(ApiError::internal)?
        .ok_or_else(|| {
            ApiError::internal(format!(
                "mesh {}: its file {} is missing from the blob store",
                row.id, row.file_hash
            ))
        })?;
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

pub async fn delete_one(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    find_mesh(&app, &caller, &id).await?;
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
                remove_unreferenced(&app, &mesh_key(&hash)).await;
            }
            Ok(StatusCode::NO_CONTENT.into_response())
        }
    }
}

/// Remove the file of a deleted mesh that no row refers to any more, unless it was written in
/// the last [`retention::ORPHAN_MIN_AGE`]: then an upload of the same bytes may be committing it
/// now, before its row (the upload/delete race); the orphan sweep removes it later if it
/// stays unreferenced.
async fn remove_unreferenced(app: &App, key: &str) {
    let recent = match app.blobs.modified(key).await {
        Ok(Some(t)) => t.elapsed().unwrap_or_default() < retention::ORPHAN_MIN_AGE,
        Ok(None) => return,
        Err(e) => {
            tracing::warn!(error = %e, "cannot stat an unreferenced mesh file");
            return;
        }
    };
    if recent {
        return;
    }
    if let Err(e) = app.blobs.delete(key).await {
        tracing::warn!(error = %e, "cannot delete an unreferenced mesh file");
    }
}
