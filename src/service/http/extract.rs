//! Extractors whose rejections are problem+json errors of the catalogue.

use crate::service::errors::{ApiError, Code};
use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, FromRequestParts, Path, Query, Request};
use axum::http::StatusCode;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

/// JSON body; syntax errors are 400 `malformed_json`, schema mismatches 422 (`unknown_field`
/// for an unknown field), a missing JSON content type 415, an oversized body 413. A body over
/// [`BLOCKING_JSON_BYTES`] is deserialised on a blocking thread (an initial map of 10^6 entries
/// takes tens of milliseconds, which would stall the other requests of an async thread).
pub struct ApiJson<T>(pub T);

/// Bodies larger than this are parsed by `spawn_blocking`.
pub const BLOCKING_JSON_BYTES: usize = 64 << 10;

impl<S: Send + Sync, T: DeserializeOwned + Send + 'static> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;
    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        if !json_content_type(req.headers()) {
            return Err(ApiError::new(
                Code::UnsupportedMediaType,
                "expected a request body with Content-Type: application/json",
            ));
        }
        let bytes = Bytes::from_request(req, state).await.map_err(|rej| {
            let code = if rej.status() == StatusCode::PAYLOAD_TOO_LARGE {
                Code::PayloadTooLarge
            } else {
                Code::InvalidRequest
            };
            ApiError::new(code, rej.body_text())
        })?;
        let parsed = if bytes.len() > BLOCKING_JSON_BYTES {
            tokio::task::spawn_blocking(move || Json::<T>::from_bytes(&bytes))
                .await
                .map_err(ApiError::internal)?
        } else {
            Json::<T>::from_bytes(&bytes)
        };
        parsed.map(|Json(v)| ApiJson(v)).map_err(json_rejection)
    }
}

/// `application/json` or `application/*+json` (parameters such as `charset` allowed), as
/// axum's `Json` accepts.
fn json_content_type(headers: &axum::http::HeaderMap) -> bool {
    let Some(ct) = headers
        .get(axum::http::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
    else {
        return false;
    };
    let mime = ct
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    match mime.split_once('/') {
        Some(("application", sub)) => sub == "json" || sub.ends_with("+json"),
        _ => false,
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
