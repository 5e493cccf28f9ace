//! The HTTP matching service (issue 6): axum + tokio, a durable job queue in SQLite or
//! PostgreSQL feeding rayon worker pools, an eigenbasis cache, content-addressed files.
//! `flowmatch serve`, and `flowmatch worker` ([`worker`]: the executor alone, on PostgreSQL).
//!
//! Modules: [`config`] (flags and `FLOWMATCH_*`), [`auth`] (API keys, owners), [`http`] (handlers per resource, route table),
//! [`errors`] (the one error catalogue, RFC 9457), [`store`] (sqlx SQLite or PostgreSQL +
//! migrations), [`queue`] (claims, leases, heartbeats, wake-ups), [`blobs`] (meshes, results and
//! eigenbases in a directory or S3), [`files`] (the data directory, atomic files), [`jobs`] (executor), [`cache`]
//! (eigenbasis LRU, persisted), [`telemetry`] (Prometheus counters and text), [`request`] (job
//! body).
//! Middleware is assembled in one place, [`router`].

pub mod auth;
pub mod blobs;
pub mod cache;
pub mod config;
pub mod errors;
pub mod field_cache;
pub mod files;
pub mod http;
pub mod ingest;
pub mod jobs;
pub mod queue;
pub mod quota;
pub mod request;
pub mod result_bin;
pub mod retention;
pub mod store;
pub mod task;
pub mod telemetry;
pub mod worker;

use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use errors::{ApiError, Code};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::{DefaultOnFailure, DefaultOnResponse, TraceLayer};

pub use config::{Compute, Config, JobLimits, WorkerConfig};

/// Errors of service start-up.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("cannot start the upload parse threads: {0}")]
    ParseThreads(#[source] std::io::Error),
    #[error("data directory {path}: {source}")]
    DataDir {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("database {url}: {source}")]
    Database {
        url: String,
        #[source]
        source: sqlx::Error,
    },
    #[error("{0}")]
    BlobStore(#[from] blobs::BlobError),
    #[error("cannot listen on {addr}: {source}")]
    Listen {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot build the worker pool: {0}")]
    Pool(#[from] rayon::ThreadPoolBuildError),
    #[error("{0}")]
    NeedsPostgres(String),
    #[error("{0}")]
    InvalidConfig(String),
    #[error("{0}")]
    DataDirInUse(String),
}

/// What computes jobs, shared by `serve` and `worker`: files, blob store, store, cache, executor.
pub struct Parts {
    pub files: files::Files,
    pub blobs: blobs::Blobs,
    pub store: store::Store,
    pub cache: Arc<cache::BasisCache>,
    pub telemetry: Arc<telemetry::Telemetry>,
    pub executor: Arc<jobs::Executor>,
}

impl Parts {
    /// Open the data directory, the blob store (checked with [`blobs::Blobs::probe`]) and the
    /// database (applying migrations). SQLite: re-enqueue the jobs
    /// that were `processing` when the previous process stopped. PostgreSQL: nothing of the
    /// kind (other processes may be running jobs); jobs of a stopped process come back when
    /// their lease expires. Idempotency-Keys live `key_ttl_s` seconds.
    pub async fn open(config: &WorkerConfig, key_ttl_s: f64) -> Result<Parts, ServeError> {
        config.check().map_err(ServeError::InvalidConfig)?;
        let files = files::Files::open(&config.data_dir).map_err(|source| ServeError::DataDir {
            path: config.data_dir.display().to_string(),
            source,
        })?;
        let blobs = blobs::Blobs::open(config.blob_store.as_deref(), &files)?;
        blobs.probe().await?;
        let url = config.database_url();
        let store = store::Store::open(&url)
            .await
            .map_err(|source| ServeError::Database {
                url: url.clone(),
                source,
            })?
            .with_key_ttl(key_ttl_s);
        if let store::Store::Sqlite(s) = &store {
            let (requeued, failed, canceled) = s
                .requeue_processing(config.max_attempts())
                .await
                .map_err(|source| ServeError::Database { url, source })?;
            if requeued > 0 {
                tracing::info!(
                    requeued,
                    "re-enqueued jobs interrupted by the previous shutdown"
                );
            }
            if canceled > 0 {
                tracing::info!(
                    canceled,
                    "canceled jobs whose cancel was requested before the previous shutdown"
                );
            }
            if failed > 0 {
                tracing::warn!(
                    failed,
                    max_attempts = config.max_attempts(),
                    "failed jobs whose process stopped during each of their attempts (too_many_attempts)"
                );
            }
        }
        let pg = match &store {
            store::Store::Postgres(pg) => Some(pg.pool.clone()),
            store::Store::Sqlite(_) => None,
        };
        let persist = cache::Persist::new(blobs.clone(), tokio::runtime::Handle::current(), pg)
            .with_disk_budget(config.basis_disk_budget_bytes);
        // bases are computed on a job's pool: the eigensolver gets that pool's threads
        let cache = Arc::new(cache::BasisCache::new(
            Some(persist),
            config.cache_bytes,
            config.threads_per_job(),
        ));
        let telemetry = Arc::new(telemetry::Telemetry::default());
        let executor = jobs::Executor::new(
            store.clone(),
            blobs.clone(),
            cache.clone(),
            telemetry.clone(),
            config.clone(),
        )?;
        Ok(Parts {
            files,
            blobs,
            store,
            cache,
            telemetry,
            executor,
        })
    }
}

/// Shared state of the service.
pub struct App {
    pub config: Config,
    pub store: store::Store,
    /// The data directory (uploads in progress in its `tmp/`).
    pub files: files::Files,
    pub blobs: blobs::Blobs,
    pub cache: Arc<cache::BasisCache>,
    pub telemetry: Arc<telemetry::Telemetry>,
    pub executor: Arc<jobs::Executor>,
    pub shutting_down: AtomicBool,
    /// Slots of `--max-concurrent-parses`: an upload is read and parsed holding one.
    pub parse_slots: tokio::sync::Semaphore,
    /// The threads that parse uploads, one per slot ([`ingest::ParseThreads`]).
    pub parse_threads: ingest::ParseThreads,
    /// Per-owner guards of the final quota checks ([`quota::QuotaLocks`]).
    pub quota_locks: quota::QuotaLocks,
    /// SQLite: the exclusive lock of the data directory ([`files::lock_exclusive`]).
    _lock: Option<files::DirLock>,
}

impl App {
    /// Open the data directory and database ([`Parts::open`]). With `--compute off` the
    /// executor has no job slots (jobs are left to `flowmatch worker` processes), which needs
    /// PostgreSQL.
    pub async fn open(config: Config) -> Result<Arc<App>, ServeError> {
        cors_layer(&config.cors_origin).map_err(ServeError::InvalidConfig)?;
        config.check().map_err(ServeError::InvalidConfig)?;
        let mut worker = config.worker.clone();
        if config.compute == Compute::Off {
            if store::Backend::of_url(&worker.database_url()) != store::Backend::Postgres {
                return Err(ServeError::NeedsPostgres(
                    "--compute off leaves jobs to `flowmatch worker` processes, which need a \
                     shared PostgreSQL database: --database-url postgres://..."
                        .into(),
                ));
            }
            worker.max_concurrent_jobs = 0;
        }
        // One process per SQLite store: a second one would re-enqueue the first one's running
        // jobs at its start-up and run them twice. Taken before the database is opened.
        // (PostgreSQL deployments share a data directory between processes by design.)
        let lock = if store::Backend::of_url(&worker.database_url()) == store::Backend::Sqlite {
            Some(files::lock_exclusive(&worker.data_dir).map_err(ServeError::DataDirInUse)?)
        } else {
            None
        };
        let parts = Parts::open(&worker, config.idempotency_ttl_s as f64).await?;
        let parse_slots = tokio::sync::Semaphore::new(config.max_concurrent_parses.max(1));
        let parse_threads = ingest::ParseThreads::start(config.max_concurrent_parses.max(1))
            .map_err(ServeError::ParseThreads)?;
        Ok(Arc::new(App {
            config,
            store: parts.store,
            files: parts.files,
            blobs: parts.blobs,
            cache: parts.cache,
            telemetry: parts.telemetry,
            executor: parts.executor,
            shutting_down: AtomicBool::new(false),
            parse_slots,
            parse_threads,
            quota_locks: quota::QuotaLocks::default(),
            _lock: lock,
        }))
    }
}

/// Request id into a task-local (for problem bodies and logs), a total timeout for every route
/// but the streamed upload, and the response counter.
async fn request_context(State(app): State<Arc<App>>, req: Request, next: Next) -> Response {
    let id = req
        .headers()
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("-")
        .to_string();
    let upload = req.method() == axum::http::Method::POST && req.uri().path() == "/v1/meshes";
    let route = req
        .extensions()
        .get::<axum::extract::MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |m| m.as_str().to_string());
    let method = req.method().as_str().to_string();
    let t0 = std::time::Instant::now();
    let limit = Duration::from_secs(app.config.request_timeout_s);
    let resp = errors::REQUEST_ID
        .scope(id, async move {
            if upload {
                next.run(req).await
            } else {
                match tokio::time::timeout(limit, next.run(req)).await {
                    Ok(r) => r,
                    Err(_) => ApiError::new(
                        Code::RequestTimeout,
                        format!("the request took longer than {} s", limit.as_secs()),
                    )
                    .into_response(),
                }
            }
        })
        .await;
    app.telemetry.count_request(resp.status().as_u16());
    app.telemetry
        .request_done(&method, &route, t0.elapsed().as_secs_f64());
    resp
}

fn panic_response(err: Box<dyn std::any::Any + Send + 'static>) -> Response {
    let msg = err
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| err.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "unknown panic".into());
    ApiError::internal(format!("handler panicked: {msg}")).into_response()
}

/// The router with all middleware.
pub fn router(app: Arc<App>) -> Router {
    let mut r = Router::new();
    for (_, path, handler) in http::route_table() {
        r = r.route(path, handler);
    }
    let middleware = ServiceBuilder::new()
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
        .layer(
            TraceLayer::new_for_http().make_span_with(|req: &Request| {
                let rid = req
                    .headers()
                    .get("x-request-id")
                    .and_then(|v| v.to_str().ok())
                    .unwrap_or("-");
                tracing::info_span!("request", method = %req.method(), path = %req.uri().path(), request_id = %rid)
            })
            .on_response(DefaultOnResponse::new().level(tracing::Level::INFO))
            // 5xx are expected under load (503 queue_full); internal errors log their own ERROR.
            .on_failure(DefaultOnFailure::new().level(tracing::Level::WARN)),
        )
        .layer(PropagateRequestIdLayer::x_request_id())
        .layer(CompressionLayer::new())
        .layer(axum::middleware::from_fn_with_state(app.clone(), request_context))
        .layer(axum::middleware::from_fn_with_state(
            app.clone(),
            auth::authenticate,
        ))
        .layer(CatchPanicLayer::custom(panic_response));
    let cors = cors_layer(&app.config.cors_origin);
    let r = r
        .fallback(http::route_not_found)
        .method_not_allowed_fallback(http::method_not_allowed)
        .layer(DefaultBodyLimit::max(app.config.max_json_bytes))
        .layer(middleware);
    // Outermost: a preflight is answered before routing and authentication.
    match cors {
        Ok(Some(c)) => r.layer(c).with_state(app),
        Ok(None) => r.with_state(app),
        Err(e) => {
            // App::open has checked the origins; a router built from an unchecked Config
            // answers without CORS headers.
            tracing::error!(error = %e, "CORS disabled");
            r.with_state(app)
        }
    }
}

/// The CORS layer of `--cors-origin` (`None` without origins): the listed origins (or any with
/// `*`) may call GET, POST and DELETE with `Authorization`, `Content-Type`, `Idempotency-Key`
/// and `If-None-Match`, and read `Location`, `ETag`, `Retry-After` and `X-Request-Id`.
/// Preflights are cached for an hour. An origin that is not a valid header value is an error.
pub fn cors_layer(origins: &[String]) -> Result<Option<CorsLayer>, String> {
    use axum::http::{HeaderName, HeaderValue, Method, header};
    let origins: Vec<&str> = origins
        .iter()
        .map(|o| o.trim())
        .filter(|o| !o.is_empty())
        .collect();
    if origins.is_empty() {
        return Ok(None);
    }
    let allow = if origins.contains(&"*") {
        AllowOrigin::any()
    } else {
        let mut list = Vec::with_capacity(origins.len());
        for o in &origins {
            let host = o
                .strip_prefix("https://")
                .or_else(|| o.strip_prefix("http://"));
            if host.is_none_or(|h| h.is_empty() || h.contains('/')) {
                return Err(format!(
                    "--cors-origin {o:?}: an origin is scheme://host[:port] (no path), or *"
                ));
            }
            list.push(HeaderValue::from_str(o).map_err(|e| format!("--cors-origin {o:?}: {e}"))?);
        }
        AllowOrigin::list(list)
    };
    Ok(Some(
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([Method::GET, Method::POST, Method::DELETE])
            .allow_headers([
                header::AUTHORIZATION,
                header::CONTENT_TYPE,
                header::IF_NONE_MATCH,
                HeaderName::from_static("idempotency-key"),
            ])
            .expose_headers([
                header::LOCATION,
                header::ETAG,
                header::RETRY_AFTER,
                HeaderName::from_static("x-request-id"),
            ])
            .max_age(Duration::from_secs(3600)),
    ))
}

/// Run the service until SIGINT/SIGTERM; prints `flowmatch listening on http://ADDR` to stdout.
pub async fn serve(config: Config) -> Result<(), ServeError> {
    let app = App::open(config).await?;
    let listener = tokio::net::TcpListener::bind(&app.config.addr)
        .await
        .map_err(|source| ServeError::Listen {
            addr: app.config.addr.clone(),
            source,
        })?;
    let local = listener.local_addr().map_err(|source| ServeError::Listen {
        addr: app.config.addr.clone(),
        source,
    })?;
    println!("flowmatch listening on http://{local}");
    tracing::info!(
        addr = %local,
        data_dir = %app.config.worker.data_dir.display(),
        blob_store = %app.blobs.name(),
        compute = ?app.config.compute,
        workers = app.config.worker.workers(),
        max_concurrent_jobs = app.executor.config.max_concurrent_jobs,
        "flowmatch serve started"
    );
    let dispatcher = tokio::spawn(app.executor.clone().dispatch());
    let housekeeping = tokio::spawn(retention::run(app.clone()));
    let service = router(app.clone());

    let mut builder =
        hyper_util::server::conn::auto::Builder::new(hyper_util::rt::TokioExecutor::new());
    builder
        .http1()
        .timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(Duration::from_secs(app.config.read_timeout_s));
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let mut signal = std::pin::pin!(shutdown_signal());
    // --max-connections: a permit per open connection, taken before the next accept.
    let connections = Arc::new(tokio::sync::Semaphore::new(
        app.config.max_connections.max(1),
    ));
    loop {
        let permit = tokio::select! {
            p = connections.clone().acquire_owned() => match p {
                Ok(p) => p,
                Err(_) => break,
            },
            _ = &mut signal => break,
        };
        tokio::select! {
            conn = listener.accept() => {
                let (stream, _) = match conn {
                    Ok(c) => c,
                    Err(e) => {
                        tracing::warn!(error = %e, "accept failed");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    }
                };
                let io = hyper_util::rt::TokioIo::new(stream);
                let svc = hyper_util::service::TowerToHyperService::new(
                    tower::ServiceExt::map_request(service.clone(), |r: Request<hyper::body::Incoming>| {
                        r.map(axum::body::Body::new)
                    }),
                );
                let conn = builder.serve_connection_with_upgrades(io, svc).into_owned();
                let fut = graceful.watch(conn);
                tokio::spawn(async move {
                    let _ = fut.await;
                    drop(permit);
                });
            }
            _ = &mut signal => break,
        }
    }
    tracing::info!("shutting down: draining connections and jobs");
    app.shutting_down.store(true, Ordering::SeqCst);
    drop(listener);
    let grace = Duration::from_secs(app.config.worker.shutdown_grace_s);
    let drain = async {
        tokio::select! {
            _ = graceful.shutdown() => {}
            _ = tokio::time::sleep(Duration::from_secs(10)) => {}
        }
    };
    tokio::join!(drain, app.executor.shutdown(grace));
    dispatcher.abort();
    housekeeping.abort();
    app.store.close().await;
    tracing::info!("stopped");
    Ok(())
}

/// SIGINT or SIGTERM.
pub(crate) async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
