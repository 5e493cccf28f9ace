//! The web viewer (issue 18): a single-page app of plain ES modules and WebGL in `web/`,
//! embedded in the binary at build time and served at `/` and `/viewer` (the page) and
//! `/viewer/{asset}` (its modules and style sheet). It talks to the public API only.

use super::extract::ApiPath;
use crate::service::errors::{ApiError, Code};
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

const INDEX: &str = include_str!("../../../web/index.html");

/// `(file name, content type, text)` of every asset under `/viewer/`.
const ASSETS: &[(&str, &str, &str)] = &[
    ("app.js", JS, include_str!("../../../web/app.js")),
    ("api.js", JS, include_str!("../../../web/api.js")),
    ("gl.js", JS, include_str!("../../../web/gl.js")),
    ("math.js", JS, include_str!("../../../web/math.js")),
    ("plot.js", JS, include_str!("../../../web/plot.js")),
    ("result.js", JS, include_str!("../../../web/result.js")),
    ("inputs.js", JS, include_str!("../../../web/inputs.js")),
    (
        "style.css",
        "text/css; charset=utf-8",
        include_str!("../../../web/style.css"),
    ),
];

const JS: &str = "text/javascript; charset=utf-8";

fn text(content_type: &'static str, body: &'static str) -> Response {
    let mut r = body.into_response();
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    // Revalidated on every load, so a new binary's viewer is picked up at once.
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    r
}

/// `GET /` and `GET /viewer`: the page (`?job=ID` opens a job's result).
pub async fn index() -> Response {
    text("text/html; charset=utf-8", INDEX)
}

/// `GET /viewer/{asset}`.
pub async fn asset(ApiPath(name): ApiPath) -> Result<Response, ApiError> {
    ASSETS
        .iter()
        .find(|(n, _, _)| *n == name)
        .map(|&(_, ct, body)| text(ct, body))
        .ok_or_else(|| {
            ApiError::new(
                Code::RouteNotFound,
                format!("the viewer has no asset {name:?}"),
            )
        })
}
