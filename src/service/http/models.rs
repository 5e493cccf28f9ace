//! `/v1/models`: learned models (issue 14). Upload a model file (the bytes `flowmatch learn
//! --out` writes, `crate::learn::model`) or post a training job over uploaded meshes
//! (`crate::learn::train`, run on the job queue), list, get, delete. A job names a model by its id
//! (`model` of the job body); a model is refused at upload when its header, version, checksum or
//! content is wrong (422 `invalid_model`, naming what), and cannot be deleted while an enqueued
//! or processing job names it (409 `model_in_use`).

use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::{AppState, Page, json_response, with_location};
use crate::learn::model::Model;
use crate::service::App;
use crate::service::auth::Caller;
use crate::service::blobs::model_key;
use crate::service::errors::{ApiError, Code};
use crate::service::files::hash_bytes;
use crate::service::quota;
use crate::service::quota::content_length;
use crate::service::request::{Counts, TrainRequest, model_summary};
use crate::service::store::{Deleted, ModelRow, NewJob};
use axum::Extension;
use axum::body::Body;
use axum::extract::FromRequest;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};

fn model_view(row: &ModelRow) -> Value {
    let mut v = json!({
        "id": row.id,
        "created_at": row.created_at,
        "file_size": row.file_size,
        "file_hash": row.file_hash,
    });
    if let Ok(Value::Object(s)) = serde_json::from_str::<Value>(&row.summary) {
        for (k, x) in s {
            v[k] = x;
        }
    }
    v["links"] = json!({ "self": format!("/v1/models/{}", row.id) });
    v
}

/// What a `POST /v1/models` body is, by its Content-Type: a model file
/// (`application/octet-stream` or none) or a training request (`application/json`).
#[derive(PartialEq)]
enum Upload {
    File,
    Training,
}

fn upload_kind(headers: &HeaderMap) -> Result<Upload, ApiError> {
    let Some(ct) = headers.get(header::CONTENT_TYPE) else {
        return Ok(Upload::File);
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
        "" | "application/octet-stream" => Ok(Upload::File),
        "application/json" => Ok(Upload::Training),
        other => Err(ApiError::new(
            Code::UnsupportedMediaType,
            format!(
                "Content-Type {other:?}: a model file is uploaded as application/octet-stream \
                 (the bytes of `flowmatch learn --out`), a training job as application/json"
            ),
        )),
    }
}

/// `POST /v1/models`: a model file (`application/octet-stream`: read, at most
/// `--max-json-bytes`, checked by [`Model::from_bytes`] — header, version, checksum, content —
/// stored in the blob store under its hash, 201 with the model), or a training job
/// (`application/json`, [`TrainRequest`]: checked against the meshes and the limits, queued,
/// 202 with the job; its model gets the job's id).
pub async fn upload(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    if upload_kind(&headers)? == Upload::Training {
        return train(app, caller, headers, body).await;
    }
    let limit = app.config.max_json_bytes;
    quota::check_storage(&app, &caller, content_length(&headers), false).await?;
    let bytes = axum::body::to_bytes(body, limit).await.map_err(|e| {
        if std::error::Error::source(&e).is_some_and(|s| s.is::<http_body_util::LengthLimitError>())
        {
            ApiError::new(
                Code::PayloadTooLarge,
                format!("the model file exceeds the limit of {limit} bytes (--max-json-bytes)"),
            )
        } else {
            ApiError::new(Code::InvalidRequest, format!("cannot read the body: {e}"))
        }
    })?;
    let parse_bytes = bytes.clone();
    let model = tokio::task::spawn_blocking(move || Model::from_bytes(&parse_bytes))
        .await
        .map_err(ApiError::internal)?
        .map_err(|e| ApiError::new(Code::InvalidModel, e.to_string()))?;
    let file_hash = hash_bytes(&bytes);
    let file_size = bytes.len() as i64;
    // The final byte-quota check, the object and the row under the owner's quota guard.
    let _quota = if quota::storage_quota_set(&app, false) {
        Some(app.quota_locks.hold(caller.owner.as_deref()).await)
    } else {
        None
    };
    quota::check_storage(&app, &caller, bytes.len() as u64, false).await?;
    app.blobs
        .put(&model_key(&file_hash), bytes)
        .await
        .map_err(ApiError::internal)?;
    let row = ModelRow {
        id: uuid::Uuid::new_v4().to_string(),
        created_at: String::new(),
        file_hash,
        file_size,
        k: model.k as i64,
        p: model.p as i64,
        summary: model_summary(&model).to_string(),
        owner: caller.owner.clone(),
    };
    let row = app.store.insert_model(&row).await?;
    let loc = format!("/v1/models/{}", row.id);
    Ok(with_location(
        json_response(StatusCode::CREATED, &model_view(&row)),
        &loc,
    ))
}

pub async fn list(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiQuery(page): ApiQuery<Page>,
) -> Result<Response, ApiError> {
    let (limit, offset) = page.get()?;
    let (rows, total) = app.store.list_models(caller.scope(), limit, offset).await?;
    let items: Vec<Value> = rows.iter().map(model_view).collect();
    Ok(json_response(
        StatusCode::OK,
        &json!({"items": items, "total": total, "limit": limit, "offset": offset}),
    ))
}

/// The model `id` if the caller may see it (another owner's model is not found).
async fn find_model(app: &App, caller: &Caller, id: &str) -> Result<ModelRow, ApiError> {
    app.store
        .get_model(id)
        .await?
        .filter(|m| caller.sees(m.owner.as_deref()))
        .ok_or_else(|| ApiError::new(Code::ModelNotFound, format!("no model with id {id:?}")))
}

pub async fn get_one(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    let row = find_model(&app, &caller, &id).await?;
    Ok(json_response(StatusCode::OK, &model_view(&row)))
}

/// `DELETE /v1/models/{id}`: refused with 409 `model_in_use` while an enqueued or processing
/// job names the model (cancel the job, or wait for it); a finished job keeps naming it.
pub async fn delete_one(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiPath(id): ApiPath,
) -> Result<Response, ApiError> {
    find_model(&app, &caller, &id).await?;
    match app.store.delete_model(&id).await? {
        Deleted::InUse => Err(ApiError::new(
            Code::ModelInUse,
            format!("model {id} is named by an enqueued or processing job"),
        )),
        Deleted::NotFound => Err(ApiError::new(
            Code::ModelNotFound,
            format!("no model with id {id:?}"),
        )),
        Deleted::Done(unreferenced) => {
            if let Some(hash) = unreferenced
                && let Err(e) = app.blobs.delete(&model_key(&hash)).await
            {
                tracing::warn!(error = %e, "cannot delete an unreferenced model file");
            }
            Ok(StatusCode::NO_CONTENT.into_response())
        }
    }
}

/// A training job (`POST /v1/models` with a JSON [`TrainRequest`]).
async fn train(
    app: AppState,
    caller: Caller,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let req = axum::http::Request::builder()
        .header(header::CONTENT_TYPE, "application/json")
        .body(body)
        .map_err(ApiError::internal)?;
    let ApiJson(req) = ApiJson::<TrainRequest>::from_request(req, &()).await?;
    let key = super::jobs::idempotency_key(&headers)?.map(|k| caller.scoped_key(&k));
    let mut rows = Vec::with_capacity(req.meshes.len());
    for id in &req.meshes {
        let m = app
            .store
            .get_mesh(id)
            .await?
            .filter(|m| caller.sees(m.owner.as_deref()))
            .ok_or_else(|| ApiError::new(Code::UnknownMesh, format!("no mesh with id {id:?}")))?;
        rows.push(m);
    }
    let counts: Vec<Counts> = rows
        .iter()
        .map(|m| Counts {
            vertices: m.vertices as usize,
            faces: m.faces as usize,
        })
        .collect();
    req.validate(&counts, &app.config.limits)?;
    let canonical = serde_json::to_string(&req).map_err(ApiError::internal)?;
    let request_hash = hash_bytes(canonical.as_bytes());
    let id = uuid::Uuid::new_v4().to_string();
    let job = NewJob {
        owner: caller.owner.as_deref(),
        kind: "learn",
        ..NewJob::new(
            &id,
            &rows[0].id,
            &rows[1].id,
            &canonical,
            &request_hash,
            key.as_deref(),
        )
    };
    super::jobs::enqueue(&app, &caller, &job).await
}

/// The model a job names, checked against the job's options before any work: the model must
/// exist and be the caller's (422 `unknown_model`) and have been learned at the job's `options.k` (422
/// `model_mismatch`, naming both values). The job body has no descriptor options of its own:
/// the model's (checked at upload) are the ones the job computes.
pub async fn model_for_job(
    app: &App,
    caller: &Caller,
    id: &str,
    k: usize,
) -> Result<ModelRow, ApiError> {
    let row = app
        .store
        .get_model(id)
        .await?
        .filter(|m| caller.sees(m.owner.as_deref()))
        .ok_or_else(|| ApiError::new(Code::UnknownModel, format!("no model with id {id:?}")))?;
    if row.k != k as i64 {
        return Err(ApiError::new(
            Code::ModelMismatch,
            format!(
                "model {id} was learned at k = {}, the job asks for options.k = {k}; \
                 set options.k to {} or use a model learned at k = {k}",
                row.k, row.k
            ),
        ));
    }
    Ok(row)
}
