//! HTTP layer: handlers per resource ([`meshes`], [`jobs`], [`models`], [`ops`] for health, readiness,
//! metrics and the spec, [`viewer`] for the embedded web viewer), the extractors that turn rejections into problem+json ([`extract`]),
//! and the route table [`route_table`], the single source of the router, compared with
//! `openapi.yaml` by the tests.

pub mod extract;
pub mod jobs;
pub mod meshes;
pub mod models;
pub mod ops;
pub mod viewer;

use super::App;
use super::errors::{ApiError, Code};
use axum::Json;
use axum::extract::Request;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{MethodRouter, delete, get, post};
use serde::Deserialize;
use serde_json::Value;
use std::sync::Arc;

pub type AppState = Arc<App>;

/// Every route: (method, path in OpenAPI syntax, handler).
pub fn route_table() -> Vec<(&'static str, &'static str, MethodRouter<AppState>)> {
    vec![
        ("GET", "/", get(viewer::index)),
        ("GET", "/viewer", get(viewer::index)),
        ("GET", "/viewer/{asset}", get(viewer::asset)),
        ("GET", "/healthz", get(ops::healthz)),
        ("GET", "/readyz", get(ops::readyz)),
        ("GET", "/metrics", get(ops::metrics)),
        ("GET", "/openapi.yaml", get(ops::openapi)),
        ("POST", "/v1/meshes", post(meshes::upload)),
        ("GET", "/v1/meshes", get(meshes::list)),
        ("GET", "/v1/meshes/{id}", get(meshes::get_one)),
        ("DELETE", "/v1/meshes/{id}", delete(meshes::delete_one)),
        ("GET", "/v1/meshes/{id}/file", get(meshes::file)),
        ("POST", "/v1/jobs", post(jobs::create)),
        ("GET", "/v1/jobs", get(jobs::list)),
        ("GET", "/v1/jobs/{id}", get(jobs::get_one)),
        ("POST", "/v1/jobs/{id}/cancel", post(jobs::cancel)),
        ("GET", "/v1/jobs/{id}/result", get(jobs::result)),
        ("POST", "/v1/models", post(models::upload)),
        ("GET", "/v1/models", get(models::list)),
        ("GET", "/v1/models/{id}", get(models::get_one)),
        ("DELETE", "/v1/models/{id}", delete(models::delete_one)),
    ]
}

/// `(method, path)` of every route.
pub fn route_list() -> Vec<(&'static str, &'static str)> {
    route_table().into_iter().map(|(m, p, _)| (m, p)).collect()
}

/// `limit` / `offset` of a list route.
#[derive(Deserialize)]
pub struct Page {
    pub limit: Option<i64>,
    pub offset: Option<i64>,
}

impl Page {
    /// `(limit, offset)`: limit in [1, 1000] (default 20), offset >= 0 (default 0).
    pub fn get(&self) -> Result<(i64, i64), ApiError> {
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

pub(crate) fn json_response(status: StatusCode, v: &Value) -> Response {
    (status, Json(v)).into_response()
}

pub(crate) fn with_location(mut r: Response, loc: &str) -> Response {
    if let Ok(v) = HeaderValue::from_str(loc) {
        r.headers_mut().insert(header::LOCATION, v);
    }
    r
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
