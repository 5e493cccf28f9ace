//! `/v1/meshes`: upload (streamed, hashed, parsed, validated, committed), list, get, download,
//! delete.

use super::extract::{ApiPath, ApiQuery};
use super::{AppState, Page, json_response, with_location};
use crate::mesh::io::{MeshFormat, read_mesh_bytes, sniff_format};
use crate::mesh::validate::{ValidationOptions, validate_and_clean};
use crate::service::App;
use crate::service::errors::{ApiError, Code};
use crate::service::store::MeshRow;
use axum::body::Body;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use http_body_util::BodyExt;
use serde::Deserialize;
use serde_json::{Value, json};
use std::sync::atomic::Ordering;
use std::time::Duration;
use tokio::io::AsyncWriteExt;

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

pub async fn upload(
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
        let content_hash = crate::service::cache::mesh_content_hash(&clean.mesh);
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

/// Removes a temporary upload file unless it was committed.
struct TmpGuard(Option<std::path::PathBuf>);

impl Drop for TmpGuard {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = std::fs::remove_file(p);
        }
    }
}

pub async fn list(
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

pub async fn get_one(
    State(app): State<AppState>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    let row = find_mesh(&app, &id).await?;
    Ok(json_response(StatusCode::OK, &mesh_view(&row)))
}

pub async fn file(State(app): State<AppState>, ApiPath(id): ApiPath) -> Result<Response, ApiError> {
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

pub async fn delete_one(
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
