//! API keys and owners (issue 17).
//!
//! A key is 32 random bytes shown once as `fmk_<64 hex digits>` (`flowmatch keys create`); the
//! store keeps only its BLAKE3 hash ([`hash_key`]), its id, name, admin flag and times. A
//! request to `/v1/...` carries it as `Authorization: Bearer KEY`; [`authenticate`] turns it
//! into the request's [`Caller`]: the owner of what the request creates (meshes, jobs, models
//! carry the key id as their `owner`) and the scope of what it may see: its own rows, or all
//! of them for an admin key. Another owner's id answers as an unknown id (404), so ids cannot be
//! probed. Without a key, or with an unknown or revoked one: 401 `unauthorized` with
//! `WWW-Authenticate: Bearer`.
//!
//! `--auth off` (the default on a loopback address): no keys are asked for and every request is
//! an anonymous admin (rows get no owner). `--auth required` (the default on any other address).
//! The operational routes (`/healthz`, `/readyz`, `/metrics`, `/openapi.yaml`) and the viewer's
//! static files are open either way.

use super::App;
use super::errors::{ApiError, Code};
use axum::extract::{Request, State};
use axum::http::{HeaderValue, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::sync::Arc;

/// `serve --auth`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum AuthMode {
    /// Every `/v1/` request needs a valid API key.
    Required,
    /// No keys: everyone is an anonymous admin.
    Off,
}

/// Prefix of every key.
pub const KEY_PREFIX: &str = "fmk_";

/// The authenticated caller of a request.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Caller {
    /// The key id: the owner of the rows the request creates (`None` with `--auth off`).
    pub owner: Option<String>,
    /// Sees every owner's rows.
    pub admin: bool,
}

impl Caller {
    /// The caller of a service with `--auth off`.
    pub fn anonymous() -> Caller {
        Caller {
            owner: None,
            admin: true,
        }
    }

    /// May the caller see a row of `owner`?
    pub fn sees(&self, owner: Option<&str>) -> bool {
        self.admin || (self.owner.is_some() && self.owner.as_deref() == owner)
    }

    /// The owner a list is filtered by (`None`: every row).
    pub fn scope(&self) -> Option<&str> {
        if self.admin {
            None
        } else {
            self.owner.as_deref()
        }
    }

    /// An Idempotency-Key as stored: keys of different owners never meet.
    pub fn scoped_key(&self, key: &str) -> String {
        match &self.owner {
            Some(o) => format!("{o}/{key}"),
            None => key.to_string(),
        }
    }
}

/// The stored form of a key: BLAKE3 of its text, hex.
pub fn hash_key(key: &str) -> String {
    blake3::hash(key.as_bytes()).to_hex().to_string()
}

/// A new key: [`KEY_PREFIX`] and 32 random bytes from the operating system, hex.
pub fn new_key() -> Result<String, getrandom::Error> {
    let mut b = [0u8; 32];
    getrandom::fill(&mut b)?;
    let hex: String = b.iter().map(|x| format!("{x:02x}")).collect();
    Ok(format!("{KEY_PREFIX}{hex}"))
}

/// Is `addr` (`HOST:PORT` as given to `--addr`) a loopback address?
pub fn is_loopback(addr: &str) -> bool {
    let host = match addr.rsplit_once(':') {
        Some((h, _)) => h,
        None => addr,
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.eq_ignore_ascii_case("localhost") {
        return true;
    }
    host.parse::<std::net::IpAddr>()
        .is_ok_and(|ip| ip.is_loopback())
}

fn unauthorized(detail: &str) -> Response {
    let mut r = ApiError::new(Code::Unauthorized, detail).into_response();
    r.headers_mut().insert(
        header::WWW_AUTHENTICATE,
        HeaderValue::from_static("Bearer realm=\"flowmatch\""),
    );
    r
}

/// The middleware: on `/v1/` routes, the request's [`Caller`] from its key (or 401), put in the
/// request's extensions for the handlers.
pub async fn authenticate(State(app): State<Arc<App>>, mut req: Request, next: Next) -> Response {
    if !req.uri().path().starts_with("/v1/") {
        return next.run(req).await;
    }
    let caller = match app.config.auth_mode() {
        AuthMode::Off => Caller::anonymous(),
        AuthMode::Required => {
            let Some(value) = req.headers().get(header::AUTHORIZATION) else {
                return unauthorized(
                    "this service needs an API key: send `Authorization: Bearer KEY` \
                     (keys are made by `flowmatch keys create`)",
                );
            };
            let key = value
                .to_str()
                .ok()
                .and_then(|v| v.strip_prefix("Bearer ").or(v.strip_prefix("bearer ")))
                .map(str::trim);
            let Some(key) = key.filter(|k| !k.is_empty()) else {
                return unauthorized("the Authorization header must be `Bearer KEY`");
            };
            match app.store.key_by_hash(&hash_key(key)).await {
                Ok(Some(k)) if k.revoked_at.is_none() => Caller {
                    owner: Some(k.id),
                    admin: k.admin,
                },
                Ok(_) => return unauthorized("unknown or revoked API key"),
                Err(e) => return ApiError::from(e).into_response(),
            }
        }
    };
    req.extensions_mut().insert(caller);
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_random_and_hashed_and_loopback_is_recognised() {
        let (a, b) = (new_key().unwrap(), new_key().unwrap());
        assert_ne!(a, b);
        assert_eq!(a.len(), KEY_PREFIX.len() + 64);
        assert!(a[KEY_PREFIX.len()..].bytes().all(|c| c.is_ascii_hexdigit()));
        assert_eq!(hash_key(&a), hash_key(&a));
        assert_ne!(hash_key(&a), hash_key(&b));
        assert_eq!(hash_key(&a).len(), 64);
        for l in [
            "127.0.0.1:8080",
            "127.1.2.3:0",
            "[::1]:8080",
            "localhost:80",
        ] {
            assert!(is_loopback(l), "{l}");
        }
        for o in [
            "0.0.0.0:8080",
            "[::]:8080",
            "10.0.0.1:8080",
            "example.org:80",
        ] {
            assert!(!is_loopback(o), "{o}");
        }
    }

    #[test]
    fn auth_defaults_to_off_on_loopback_and_required_elsewhere() {
        let mut c = crate::service::Config::with_data_dir(".".into());
        c.addr = "127.0.0.1:8080".into();
        assert_eq!(c.auth_mode(), AuthMode::Off);
        c.addr = "0.0.0.0:8080".into();
        assert_eq!(c.auth_mode(), AuthMode::Required);
        c.auth = Some(AuthMode::Off);
        assert_eq!(c.auth_mode(), AuthMode::Off);
        c.addr = "127.0.0.1:8080".into();
        c.auth = Some(AuthMode::Required);
        assert_eq!(c.auth_mode(), AuthMode::Required);
    }

    #[test]
    fn callers_see_their_own_rows_and_admins_all() {
        let alice = Caller {
            owner: Some("a".into()),
            admin: false,
        };
        assert!(alice.sees(Some("a")));
        assert!(!alice.sees(Some("b")));
        assert!(!alice.sees(None));
        assert_eq!(alice.scope(), Some("a"));
        assert_eq!(alice.scoped_key("k"), "a/k");
        let admin = Caller {
            owner: Some("x".into()),
            admin: true,
        };
        assert!(admin.sees(Some("a")) && admin.sees(None));
        assert_eq!(admin.scope(), None);
        let anon = Caller::anonymous();
        assert!(anon.sees(Some("a")));
        assert_eq!(anon.scoped_key("k"), "k");
    }
}
