//! Job execution: the queue ([`super::queue`]: SQLite, or PostgreSQL with leases) feeding rayon
//! worker pools, bridged to tokio. The same executor runs inside `flowmatch serve` and is the
//! whole of `flowmatch worker`.
//!
//! A dispatcher task claims the oldest enqueued job when one of `max_concurrent_jobs` slots is
//! free (woken by an in-process notification or, on PostgreSQL, `LISTEN`; polling every second
//! as a fallback). On PostgreSQL a heartbeat task per running job renews its lease every second,
//! writes its stage and progress to the store (the API serves them from there) and reads cancel
//! requests; a job whose lease was lost is stopped and its outcome not recorded. Each slot owns
//! a rayon pool of `threads_per_job` threads; the job runs there (`ThreadPool::spawn`) and reports
//! back on a oneshot channel, so no compute runs on the async runtime and no job can be stolen
//! into another job's stack. The job is wrapped in `catch_unwind` (a panic fails that job with
//! code `internal`) and gets a cooperative cancel flag. Failures carry a code of [`Code::JOB`].
//! Meshes are read from the blob store ([`super::blobs`]) before the job goes to its pool, and the
//! result object is written there (whole or not at all) before the job is marked `succeeded`, so a
//! result is never half-written or lost.

use super::blobs::{Blobs, mesh_key, model_key, result_key};
use super::cache::{BasisCache, JobBases};
use super::config::WorkerConfig;
use super::errors::Code;
use super::field_cache::FieldCache;
use super::files::hash_bytes;
use super::ingest::read_clean;
use super::queue::{Beat, Queue};
use super::request::{JobRequest, TrainRequest, model_summary};
use super::store::{JobRow, MeshRow, ModelRow, Store};
use super::task::{CanceledBy, JobStatus};
use super::telemetry::Telemetry;
use crate::cancel::CancelToken;
use crate::learn::LearnError;
use crate::learn::model::Model;
use crate::learn::train::{TrainOptions, TrainStep, train};
use crate::mesh::Mesh;
use crate::mesh::io::MeshFormat;
use crate::pipeline::{self, PipelineError, Stage};
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::Instrument;

mod learn;

/// In-memory state of a job being computed.
pub struct Running {
    pub cancel: CancelToken,
    pub canceled_by: Mutex<Option<CanceledBy>>,
    /// Current stage and fraction in [0, 1].
    pub progress: Mutex<Option<(Stage, f64)>>,
    /// The lease was lost (PostgreSQL): another worker owns the job now.
    pub lost: AtomicBool,
    /// The job's deadline (`--job-timeout-s`) passed: it was stopped, and fails with `timeout`.
    pub timed_out: AtomicBool,
}

/// Tries to record a job's outcome (the waits between them 0.5 s, 1 s, 2 s, 4 s).
const OUTCOME_ATTEMPTS: u32 = 5;

/// What a job needs before it goes to its pool: its request, its meshes' rows and its model's
/// file.
struct Prepared {
    req: JobRequest,
    source: MeshRow,
    target: MeshRow,
    model: Option<bytes::Bytes>,
}

/// Why a job did not succeed: a code of [`Code::JOB`] and a message for `job.error`.
struct Failure {
    code: Code,
    message: String,
}

impl Failure {
    fn internal(message: impl Into<String>) -> Failure {
        Failure {
            code: Code::Internal,
            message: message.into(),
        }
    }

    /// The job code of a pipeline error; a code outside [`Code::JOB`] is logged and reported
    /// as `internal`.
    fn of_pipeline(e: &PipelineError) -> Failure {
        let code = Code::of_job(e.code()).unwrap_or_else(|| {
            tracing::error!(code = e.code(), "pipeline error code outside the catalogue");
            Code::Internal
        });
        Failure {
            code,
            message: e.to_string(),
        }
    }
}

pub struct Executor {
    pub store: Store,
    pub queue: Queue,
    pub blobs: Blobs,
    pub cache: Arc<BasisCache>,
    /// Field sets of targets (vector-field basis + operators), in memory.
    pub field_cache: FieldCache,
    pub telemetry: Arc<Telemetry>,
    pub config: WorkerConfig,
    pub running: Mutex<HashMap<String, Arc<Running>>>,
    pub wake: tokio::sync::Notify,
    pools: Mutex<Vec<Arc<rayon::ThreadPool>>>,
    shutting_down: AtomicBool,
    /// Notified by [`Executor::shutdown`] only.
    stopped: tokio::sync::Notify,
}

impl Executor {
    pub fn new(
        store: Store,
        blobs: Blobs,
        cache: Arc<BasisCache>,
        telemetry: Arc<Telemetry>,
        config: WorkerConfig,
    ) -> Result<Arc<Executor>, rayon::ThreadPoolBuildError> {
        let mut pools = Vec::new();
        for slot in 0..config.max_concurrent_jobs {
            let p = rayon::ThreadPoolBuilder::new()
                .num_threads(config.threads_per_job())
                .thread_name(move |i| format!("flowmatch-job{slot}-{i}"))
                .build()?;
            pools.push(Arc::new(p));
        }
        Ok(Arc::new(Executor {
            queue: Queue::new(store.clone(), &config),
            store,
            blobs,
            cache,
            field_cache: FieldCache::new(config.field_cache_bytes),
            telemetry,
            config,
            running: Mutex::new(HashMap::new()),
            wake: tokio::sync::Notify::new(),
            pools: Mutex::new(pools),
            shutting_down: AtomicBool::new(false),
            stopped: tokio::sync::Notify::new(),
        }))
    }

    pub fn running_count(&self) -> usize {
        self.running.lock().map(|r| r.len()).unwrap_or(0)
    }

    pub fn running_job(&self, id: &str) -> Option<Arc<Running>> {
        self.running.lock().ok()?.get(id).cloned()
    }

    /// Ask a running job to stop; `false` when it is not running here.
    pub fn cancel(&self, id: &str, by: CanceledBy) -> bool {
        match self.running_job(id) {
            Some(r) => {
                if let Ok(mut c) = r.canceled_by.lock() {
                    c.get_or_insert(by);
                }
                r.cancel.cancel();
                true
            }
            None => false,
        }
    }

    /// The dispatcher loop; returns when shutdown starts.
    pub async fn dispatch(self: Arc<Self>) {
        let slots = self.config.max_concurrent_jobs;
        if slots == 0 {
            tracing::info!("no job slots: jobs are queued but not run here");
            return;
        }
        let listener = {
            let me = self.clone();
            tokio::spawn(async move { me.queue.listen(&me.wake).await })
        };
        self.claim_loop(slots).await;
        listener.abort();
    }

    async fn claim_loop(self: &Arc<Self>, slots: usize) {
        let sem = Arc::new(tokio::sync::Semaphore::new(slots));
        loop {
            let Ok(permit) = sem.clone().acquire_owned().await else {
                return;
            };
            if self.shutting_down.load(Ordering::SeqCst) {
                return;
            }
            match self.queue.claim().await {
                Ok(Some(job)) => {
                    let me = self.clone();
                    let span = tracing::info_span!("job", job_id = %job.id);
                    tokio::spawn(
                        async move {
                            me.run_job(job).await;
                            drop(permit);
                        }
                        .instrument(span),
                    );
                }
                Ok(None) => {
                    drop(permit);
                    tokio::select! {
                        _ = self.wake.notified() => {}
                        _ = self.stopped.notified() => return,
                        _ = tokio::time::sleep(Duration::from_secs(1)) => {}
                    }
                }
                Err(e) => {
                    drop(permit);
                    tracing::error!(error = %e, "cannot claim a job");
                    tokio::time::sleep(Duration::from_secs(1)).await;
                }
            }
        }
    }

    async fn run_job(self: &Arc<Self>, job: JobRow) {
        let id = job.id.clone();
        tracing::info!(attempt = job.attempts, "job started");
        if self.config.debug_abort_job.as_deref() == Some(id.as_str()) {
            tracing::error!(job_id = %id, "--debug-abort-job: aborting the process");
            std::process::abort();
        }
        self.telemetry.jobs_started.fetch_add(1, Ordering::Relaxed);
        let started = Instant::now();
        let running = Arc::new(Running {
            cancel: CancelToken::new(),
            canceled_by: Mutex::new(None),
            progress: Mutex::new(None),
            lost: AtomicBool::new(false),
            timed_out: AtomicBool::new(false),
        });
        if let Ok(mut r) = self.running.lock() {
            r.insert(id.clone(), running.clone());
        }
        // A cancel stored before the job was registered here (the API stores it first).
        match self.store.cancel_requested(&id).await {
            Ok(true) => {
                self.cancel(&id, CanceledBy::Api);
            }
            Ok(false) => {}
            Err(e) => tracing::warn!(job_id = %id, error = %e, "cannot read the cancel request"),
        }
        let deadline = self.config.job_timeout_s.map(|t| {
            let r = running.clone();
            tokio::spawn(async move {
                tokio::time::sleep(Duration::from_secs_f64(t)).await;
                r.timed_out.store(true, Ordering::SeqCst);
                r.cancel.cancel();
            })
        });
        let heartbeat = self
            .queue
            .leased()
            .then(|| tokio::spawn(self.clone().heartbeat(id.clone(), running.clone())));
        let outcome = if job.kind == "learn" {
            self.learn(&job, running.clone()).await
        } else {
            match self.prepare(&job).await {
                Ok(p) => self.compute(p, running.clone()).await,
                Err(f) => Err(f),
            }
        };
        if let Some(h) = heartbeat {
            h.abort();
        }
        if let Some(d) = deadline {
            d.abort();
        }
        let canceled_by = running.canceled_by.lock().ok().and_then(|c| *c);
        let timed_out = running.timed_out.load(Ordering::SeqCst) && canceled_by.is_none();
        let outcome = match outcome {
            Err(f) if f.code == Code::Canceled && timed_out => Err(Failure {
                code: Code::Timeout,
                message: format!(
                    "the job ran longer than this service's deadline of {} s (--job-timeout-s)",
                    self.config.job_timeout_s.unwrap_or_default()
                ),
            }),
            o => o,
        };
        // The outcome, recorded with retries (a database that is briefly unreachable must not
        // leave the job `processing` until the next start-up or lease expiry).
        enum Record {
            Nothing,
            Succeed(String, i64),
            HandBack,
            Fail(JobStatus, Code, String, Option<CanceledBy>),
        }
        let record = match outcome {
            _ if running.lost.load(Ordering::SeqCst) => {
                tracing::warn!(job_id = %id, "lease lost: another worker has the job; outcome not recorded");
                Record::Nothing
            }
            Ok((hash, size)) => {
                tracing::info!(job_id = %id, "job succeeded");
                self.telemetry.job_finished(
                    &job.kind,
                    JobStatus::Succeeded,
                    started.elapsed().as_secs_f64(),
                );
                Record::Succeed(hash, size as i64)
            }
            Err(f) if f.code == Code::Canceled && canceled_by == Some(CanceledBy::Shutdown) => {
                tracing::info!(job_id = %id, "job interrupted by shutdown, re-enqueued");
                Record::HandBack
            }
            Err(f) => {
                let status = if f.code == Code::Canceled {
                    JobStatus::Canceled
                } else {
                    JobStatus::Failed
                };
                tracing::info!(job_id = %id, code = f.code.as_str(), message = %f.message, "job {status}");
                self.telemetry
                    .job_finished(&job.kind, status, started.elapsed().as_secs_f64());
                let by = (status == JobStatus::Canceled)
                    .then_some(canceled_by.unwrap_or(CanceledBy::Api));
                Record::Fail(status, f.code, f.message, by)
            }
        };
        let mut attempt = 0;
        let res = loop {
            let r = match &record {
                Record::Nothing => Ok(true),
                Record::Succeed(hash, size) => self.queue.succeed(&id, hash, *size).await,
                Record::HandBack => self.queue.hand_back(&id).await,
                Record::Fail(status, code, message, by) => {
                    self.queue.fail(&id, *status, *code, message, *by).await
                }
            };
            attempt += 1;
            match r {
                Err(e) if attempt < OUTCOME_ATTEMPTS => {
                    tracing::warn!(job_id = %id, error = %e, attempt, "cannot record the job outcome; retrying");
                    tokio::time::sleep(Duration::from_millis(250 << attempt)).await;
                }
                r => break r,
            }
        };
        match res {
            Ok(true) => {}
            Ok(false) => {
                tracing::warn!(job_id = %id, "lease lost before the outcome was recorded; another worker has the job");
            }
            Err(e) => tracing::error!(job_id = %id, error = %e, "cannot record the job outcome"),
        }
        if let Ok(mut r) = self.running.lock() {
            r.remove(&id);
        }
        // No `stopped` notification here: it would end an idle dispatcher. The dispatcher
        // wakes on the slot semaphore, which the caller releases.
    }

    /// PostgreSQL: renew the lease of job `id` every [`Queue::heartbeat_interval`] with its
    /// current progress until aborted; a stored cancel request cancels it (by the API), a lost
    /// lease stops it.
    async fn heartbeat(self: Arc<Self>, id: String, running: Arc<Running>) {
        let mut tick = tokio::time::interval(self.queue.heartbeat_interval());
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        tick.tick().await; // the first tick is immediate; the claim has just set the lease
        loop {
            tick.tick().await;
            let progress = running.progress.lock().ok().and_then(|p| *p);
            match self.queue.heartbeat(&id, progress).await {
                Ok(Beat::Held { cancel_requested }) => {
                    if cancel_requested && !running.cancel.is_canceled() {
                        tracing::info!(job_id = %id, "cancel requested through the store");
                        self.cancel(&id, CanceledBy::Api);
                    }
                }
                Ok(Beat::Lost) => {
                    running.lost.store(true, Ordering::SeqCst);
                    running.cancel.cancel();
                    return;
                }
                Err(e) => tracing::warn!(job_id = %id, error = %e, "heartbeat failed"),
            }
        }
    }

    /// The stored request, the rows of its meshes, and the file of its model.
    async fn prepare(&self, job: &JobRow) -> Result<Prepared, Failure> {
        let req: JobRequest = serde_json::from_str(&job.request)
            .map_err(|e| Failure::internal(format!("stored request is unreadable: {e}")))?;
        let get = |id: String| async move {
            match self.store.get_mesh(&id).await {
                Ok(Some(m)) => Ok(m),
                Ok(None) => Err(Failure {
                    code: Code::MeshUnavailable,
                    message: format!("mesh {id} no longer exists"),
                }),
                Err(e) => Err(Failure::internal(format!("database: {e}"))),
            }
        };
        let s = get(req.source.clone()).await?;
        let t = get(req.target.clone()).await?;
        let model = match &req.model {
            Some(id) => Some(self.model_bytes(id).await?),
            None => None,
        };
        Ok(Prepared {
            req,
            source: s,
            target: t,
            model,
        })
    }

    /// The file of model `id`, from the blob store (a job's model cannot be deleted while the
    /// job is enqueued or processing; this is for a store changed by hand).
    async fn model_bytes(&self, id: &str) -> Result<bytes::Bytes, Failure> {
        let gone = |m: String| Failure {
            code: Code::ModelUnavailable,
            message: format!("model {id}: {m}"),
        };
        let row = match self.store.get_model(id).await {
            Ok(Some(r)) => r,
            Ok(None) => return Err(gone("it no longer exists".into())),
            Err(e) => return Err(Failure::internal(format!("database: {e}"))),
        };
        match self.blobs.get(&model_key(&row.file_hash)).await {
            Ok(Some(b)) => Ok(b),
            Ok(None) => Err(gone(format!(
                "its file is missing from blob store {}",
                self.blobs.name()
            ))),
            Err(e) => Err(gone(format!("cannot read its file: {e}"))),
        }
    }

    /// Run the pipeline on a slot's rayon pool; returns the result object's hash and size.
    async fn compute(
        self: &Arc<Self>,
        prepared: Prepared,
        running: Arc<Running>,
    ) -> Result<(String, usize), Failure> {
        let Prepared {
            req,
            source: src,
            target: tgt,
            model,
        } = prepared;
        let pool = self.pools.lock().ok().and_then(|mut p| p.pop());
        let Some(pool) = pool else {
            return Err(Failure::internal("no free worker pool"));
        };
        let give_back = |pool| {
            if let Ok(mut p) = self.pools.lock() {
                p.push(pool);
            }
        };
        let (src_bytes, tgt_bytes) =
            match tokio::try_join!(self.mesh_bytes(&src), self.mesh_bytes(&tgt)) {
                Ok(b) => b,
                Err(f) => {
                    give_back(pool);
                    return Err(f);
                }
            };
        let (tx, rx) = tokio::sync::oneshot::channel();
        let me = self.clone();
        pool.spawn(move || {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                let source = me.parse_mesh(&src, &src_bytes)?;
                let target = me.parse_mesh(&tgt, &tgt_bytes)?;
                let model = match (&req.model, &model) {
                    (Some(id), Some(bytes)) => {
                        Some(Arc::new(Model::from_bytes(bytes).map_err(|e| Failure {
                            code: Code::ModelUnavailable,
                            message: format!("model {id}: its stored file is unreadable: {e}"),
                        })?))
                    }
                    _ => None,
                };
                me.execute(&req, source, target, model, &running)
            }));
            let _ = tx.send(r);
        });
        let r = rx.await;
        give_back(pool);
        match r {
            // The result object is written before the row that refers to it.
            Ok(Ok(Ok(bytes))) => {
                let hash = hash_bytes(&bytes);
                let size = bytes.len();
                self.blobs
                    .put(&result_key(&hash), bytes.into())
                    .await
                    .map_err(|e| Failure::internal(format!("cannot write the result: {e}")))?;
                Ok((hash, size))
            }
            Ok(Ok(Err(f))) => Err(f),
            Ok(Err(panic)) => {
                self.telemetry.jobs_panicked.fetch_add(1, Ordering::Relaxed);
                let msg = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "unknown panic".into());
                tracing::error!(panic = %msg, "job panicked");
                Err(Failure::internal(
                    "the job failed with an internal error (a panic); see the server log",
                ))
            }
            Err(_) => Err(Failure::internal("the worker disappeared")),
        }
    }

    /// Blocking part of a job (on a rayon pool thread).
    fn execute(
        &self,
        req: &JobRequest,
        source: Mesh,
        target: Mesh,
        model: Option<Arc<Model>>,
        running: &Running,
    ) -> Result<Vec<u8>, Failure> {
        let (source, target) = (Arc::new(source), Arc::new(target));
        let input = req
            .to_input(source, target, model)
            .map_err(|e| Failure::of_pipeline(&PipelineError::InvalidInput(e.detail)))?;
        let bases = JobBases::new(&self.cache, &running.cancel).with_fields(&self.field_cache);
        let delay = self.config.debug_stage_delay_ms;
        let stage_start: Mutex<Option<(Stage, Instant)>> = Mutex::new(None);
        let progress = |stage: Stage, fraction: f64| {
            if let Ok(mut p) = running.progress.lock() {
                *p = Some((stage, fraction.clamp(0.0, 1.0)));
            }
            let mut changed = false;
            if let Ok(mut s) = stage_start.lock() {
                match *s {
                    Some((st, _)) if st == stage => {}
                    prev => {
                        if let Some((st, t0)) = prev {
                            self.telemetry
                                .stage_done(st.as_str(), t0.elapsed().as_secs_f64());
                        }
                        *s = Some((stage, Instant::now()));
                        changed = true;
                    }
                }
            }
            if changed && delay > 0 {
                let until = Instant::now() + Duration::from_millis(delay);
                while Instant::now() < until && !running.cancel.is_canceled() {
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        };
        let out = pipeline::run(&input, &bases, &progress, &running.cancel);
        if let Ok(s) = stage_start.lock()
            && let Some((st, t0)) = *s
        {
            self.telemetry
                .stage_done(st.as_str(), t0.elapsed().as_secs_f64());
        }
        let mut result = out.map_err(|e| Failure::of_pipeline(&e))?;
        let hits = bases.hits.load(Ordering::Relaxed);
        let misses = bases.misses.load(Ordering::Relaxed);
        result.timings_s.basis_cache_hits = Some(hits);
        result.timings_s.basis_cache_misses = Some(misses);
        result.timings_s.field_cache_hits = Some(bases.field_hits.load(Ordering::Relaxed));
        result.timings_s.field_cache_misses = Some(bases.field_misses.load(Ordering::Relaxed));
        let bytes = serde_json::to_vec(&result)
            .map_err(|e| Failure::internal(format!("cannot serialise the result: {e}")))?;
        Ok(bytes)
    }

    fn unavailable(row: &MeshRow, m: String) -> Failure {
        Failure {
            code: Code::MeshUnavailable,
            message: format!("mesh {}: {m}", row.id),
        }
    }

    /// The uploaded file of a mesh, from the blob store.
    async fn mesh_bytes(&self, row: &MeshRow) -> Result<bytes::Bytes, Failure> {
        match self.blobs.get(&mesh_key(&row.file_hash)).await {
            Ok(Some(b)) => Ok(b),
            Ok(None) => Err(Self::unavailable(
                row,
                format!("its file is missing from blob store {}", self.blobs.name()),
            )),
            Err(e) => Err(Self::unavailable(row, format!("cannot read its file: {e}"))),
        }
    }

    /// Read and clean a mesh's file (blocking).
    fn parse_mesh(&self, row: &MeshRow, bytes: &[u8]) -> Result<Mesh, Failure> {
        let format = MeshFormat::from_name(&row.format)
            .ok_or_else(|| Self::unavailable(row, format!("unknown format {}", row.format)))?;
        read_clean(bytes, format, &row.id).map_err(|e| Self::unavailable(row, e.to_string()))
    }

    /// Graceful shutdown: stop claiming, give running jobs `grace` to finish, then cancel them so
    /// they are re-enqueued (a job still running at exit is re-enqueued at the next start-up).
    pub async fn shutdown(&self, grace: Duration) {
        self.shutting_down.store(true, Ordering::SeqCst);
        self.stopped.notify_waiters();
        let deadline = Instant::now() + grace;
        while self.running_count() > 0 && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let ids: Vec<String> = self
            .running
            .lock()
            .map(|r| r.keys().cloned().collect())
            .unwrap_or_default();
        for id in &ids {
            self.cancel(id, CanceledBy::Shutdown);
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.running_count() > 0 && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}
