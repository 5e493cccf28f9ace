//! Eigenbasis cache: per (content hash of the cleaned mesh, k, operator), in memory with a byte
//! budget (least recently used evicted first) and persisted in the blob store under
//! `bases/v2/<key>.bin` ([`super::blobs`]) with the checksummed [`Eigenbasis::to_bytes`] codec, so
//! a restart, and every other process of the deployment, reads it instead of recomputing it. The
//! key is the basis's own [`EigenbasisKey`] ([`Mesh::content_hash`], k, operator). Version 1 of
//! the cache (`bases/*.bin`: its own "FMEB0001" codec under another mesh hash) is never read; an
//! object that does not decode (corrupted, truncated) is removed and recomputed.
//!
//! Concurrent requests for the same key compute it once: the first marks the key in flight, the
//! others wait on a condition variable (never inside a shared rayon pool: each job has its own
//! pool, see `jobs`, so a waiting thread cannot be asked to run the computation it waits for). A job's cancel flag stops its own solve (at the solver's next block)
//! and its own wait; when the computing job is canceled, a waiting job takes the computation over.
//!
//! Across processes (`serve` and `worker` processes of one deployment), a key missing from the
//! blob store is computed under an exclusive lock ([`CrossLock`]): on a directory store an `flock`
//! on its file `bases/v2/<key>.lock`; on S3 with PostgreSQL a session advisory lock
//! (`pg_try_advisory_lock`, released by `pg_advisory_unlock` or when the connection closes, so a
//! killed process never keeps it). A process that finds the lock taken waits for it (watching its
//! cancel flag), then reads the basis the other process wrote instead of computing it again.
//! Lookups block (`Handle::block_on`): the cache is called from jobs' rayon threads only.
//!
//! **Disk budget** (`--basis-disk-budget-bytes`, [`Persist::disk_budget`]): the persisted
//! bases are an LRU too. Recency is the object's modification time, which a directory store
//! refreshes whenever a basis is read from disk, and at most every [`TOUCH_EVERY`] while it is
//! served from memory (so a basis hot in memory is not the first evicted from disk); S3 objects
//! cannot be touched and keep their write time (least recently *written* first). After each
//! basis is written, and at every housekeeping pass of `serve`, the `.bin` objects under
//! `bases/v2/` beyond the budget are removed, oldest first ([`evict_over_budget`]); the one just
//! written is always kept, so the bases on disk exceed the budget by at most that one. An
//! evicted basis is recomputed when next needed; a process reading it at the time keeps its
//! open file (or its copy of the object).

use super::blobs::{Blobs, basis_key};
use super::field_cache::{FieldCache, field_key};
use super::files::Files;
use crate::cancel::CancelToken;
use crate::mesh::Mesh;
use crate::pipeline::{BasisProvider, FieldBasisKind, FieldSet, PipelineError};
use crate::spectral::{
    EigenOptions, Eigenbasis, EigenbasisKey, SpectralError, compute_eigenbasis, eigen::OPERATOR_ID,
};
use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant, SystemTime};

type ComputeFn =
    dyn Fn(&Mesh, usize, &CancelToken) -> Result<Eigenbasis, SpectralError> + Send + Sync;

/// How often a waiting job looks at its cancel flag.
const CANCEL_POLL: Duration = Duration::from_millis(50);

/// A basis served from memory refreshes the modification time of its file (its recency in the
/// disk LRU) at most this often.
pub const TOUCH_EVERY: Duration = Duration::from_secs(60);

/// Where a basis came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    Memory,
    Disk,
    Computed,
}

struct Entry {
    basis: Arc<Eigenbasis>,
    bytes: u64,
    last_used: u64,
    /// When its file's modification time was last refreshed (or it was read or written).
    touched: Instant,
}

#[derive(Default)]
struct Inner {
    entries: HashMap<EigenbasisKey, Entry>,
    in_flight: HashSet<EigenbasisKey>,
    tick: u64,
    bytes: u64,
}

/// How processes sharing a blob store agree on which one computes a basis.
#[derive(Clone, Debug)]
pub enum CrossLock {
    /// `flock` on `bases/v2/<key>.lock` of the directory store.
    File(Files),
    /// A PostgreSQL session advisory lock on the shared database (an S3 store).
    Advisory(sqlx::PgPool),
    /// One process (an S3 store with SQLite): the in-process marks suffice.
    None,
}

/// Where the cache persists bases: the blob store, the runtime its calls block on, and the
/// lock between processes.
#[derive(Clone, Debug)]
pub struct Persist {
    pub blobs: Blobs,
    pub rt: tokio::runtime::Handle,
    pub lock: CrossLock,
    /// Most bytes of persisted bases kept in the blob store (`None`: no limit); see the
    /// module doc.
    pub disk_budget: Option<u64>,
}

impl Persist {
    /// The lock that fits `blobs`: a directory store's lock files; on S3, `pg`'s advisory locks
    /// when the store is PostgreSQL, else none (SQLite serves one process).
    pub fn new(blobs: Blobs, rt: tokio::runtime::Handle, pg: Option<sqlx::PgPool>) -> Persist {
        let lock = match (blobs.directory_files(), pg) {
            (Some(files), _) => CrossLock::File(files.clone()),
            (None, Some(pool)) => CrossLock::Advisory(pool),
            (None, None) => CrossLock::None,
        };
        Persist {
            blobs,
            rt,
            lock,
            disk_budget: None,
        }
    }

    /// With `--basis-disk-budget-bytes` (0: no limit).
    pub fn with_disk_budget(mut self, bytes: u64) -> Persist {
        self.disk_budget = (bytes > 0).then_some(bytes);
        self
    }
}

/// Remove the persisted bases (`bases/v2/*.bin`) of `blobs` beyond `budget` bytes, least
/// recently used (oldest modification time) first, never `keep` (the key of a basis just
/// written). Returns the keys removed and their sizes.
pub async fn evict_over_budget(
    blobs: &Blobs,
    budget: u64,
    keep: Option<&str>,
) -> Result<Vec<(String, u64)>, super::blobs::BlobError> {
    let mut bases: Vec<(String, u64, SystemTime)> = blobs
        .list(super::files::BASES)
        .await?
        .into_iter()
        .filter(|(k, _, _)| k.ends_with(".bin"))
        .collect();
    // Most recent first; the one just written ahead of all.
    bases.sort_by(|a, b| {
        let kept = |k: &str| Some(k) == keep;
        kept(&b.0)
            .cmp(&kept(&a.0))
            .then(b.2.cmp(&a.2))
            .then(a.0.cmp(&b.0))
    });
    // The most recent ones that fit; everything older than the first that does not is removed.
    let mut total = 0u64;
    let mut full = false;
    let mut removed = Vec::new();
    for (key, size, _) in bases {
        if Some(key.as_str()) == keep || (!full && total + size <= budget) {
            total += size;
            continue;
        }
        full = true;
        blobs.delete(&key).await?;
        tracing::info!(key = %key, bytes = size, budget, "evicted a persisted eigenbasis (--basis-disk-budget-bytes)");
        removed.push((key, size));
    }
    Ok(removed)
}

/// A lock held between processes, released on drop.
enum Held {
    File(#[allow(dead_code)] std::fs::File),
    Advisory {
        conn: Option<sqlx::pool::PoolConnection<sqlx::Postgres>>,
        id: i64,
        rt: tokio::runtime::Handle,
    },
}

impl Drop for Held {
    fn drop(&mut self) {
        if let Held::Advisory { conn, id, rt } = self
            && let Some(mut conn) = conn.take()
        {
            let id = *id;
            rt.spawn(async move {
                let r = sqlx::query_scalar::<_, bool>("SELECT pg_advisory_unlock($1)")
                    .bind(id)
                    .fetch_one(&mut *conn)
                    .await;
                if !matches!(r, Ok(true)) {
                    // Closing the session releases its locks.
                    tracing::warn!(
                        ?r,
                        "cannot release a basis advisory lock; closing its connection"
                    );
                    let _ = conn.close().await;
                }
            });
        }
    }
}

/// The advisory lock id of a basis: the first 8 bytes of a BLAKE3 of its name.
fn advisory_id(name: &str) -> i64 {
    let h = blake3::hash(format!("flowmatch-basis:{name}").as_bytes());
    let mut b = [0u8; 8];
    b.copy_from_slice(&h.as_bytes()[..8]);
    i64::from_le_bytes(b)
}

pub struct BasisCache {
    persist: Option<Persist>,
    budget: u64,
    inner: Mutex<Inner>,
    ready: Condvar,
    compute: Box<ComputeFn>,
    pub memory_hits: AtomicU64,
    pub disk_hits: AtomicU64,
    pub misses: AtomicU64,
    /// Persisted bases removed by the disk budget.
    pub disk_evictions: AtomicU64,
}

impl BasisCache {
    /// A cache using the crate's eigensolver with `threads` threads (the job's pool size,
    /// [`super::config::WorkerConfig::threads_per_job`]: a basis is computed on the pool of the
    /// job that needs it), persisted in `persist` when given. The basis's key does not depend on
    /// `threads`, its values only through rounding (`spectral::eigen` doc).
    pub fn new(persist: Option<Persist>, budget: u64, threads: usize) -> BasisCache {
        let opts = EigenOptions {
            threads,
            ..EigenOptions::default()
        };
        BasisCache::with_compute(
            persist,
            budget,
            Box::new(move |m, k, cancel| compute_eigenbasis(m, k, &opts, cancel)),
        )
    }

    pub fn with_compute(
        persist: Option<Persist>,
        budget: u64,
        compute: Box<ComputeFn>,
    ) -> BasisCache {
        BasisCache {
            persist,
            budget,
            inner: Mutex::new(Inner::default()),
            ready: Condvar::new(),
            compute,
            memory_hits: AtomicU64::new(0),
            disk_hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
            disk_evictions: AtomicU64::new(0),
        }
    }

    /// Bytes held in memory.
    pub fn bytes(&self) -> u64 {
        self.inner.lock().map(|g| g.bytes).unwrap_or(0)
    }

    pub fn entries(&self) -> usize {
        self.inner.lock().map(|g| g.entries.len()).unwrap_or(0)
    }

    /// The basis of `mesh` with `k` eigenpairs, and where it came from. `cancel` (the job's
    /// flag) ends the wait or the computation with [`SpectralError::Canceled`].
    pub fn get(
        &self,
        mesh: &Mesh,
        k: usize,
        cancel: &CancelToken,
    ) -> Result<(Arc<Eigenbasis>, Source), SpectralError> {
        let key = EigenbasisKey {
            mesh_hash: mesh.content_hash(),
            k,
            operator: OPERATOR_ID.to_string(),
        };
        {
            let mut g = self.lock();
            loop {
                g.tick += 1;
                let tick = g.tick;
                if let Some(e) = g.entries.get_mut(&key) {
                    e.last_used = tick;
                    self.memory_hits.fetch_add(1, Ordering::Relaxed);
                    let touch = e.touched.elapsed() >= TOUCH_EVERY;
                    if touch {
                        e.touched = Instant::now();
                    }
                    let basis = e.basis.clone();
                    drop(g);
                    if touch {
                        self.touch(&key);
                    }
                    return Ok((basis, Source::Memory));
                }
                cancel.check()?;
                if g.in_flight.contains(&key) {
                    g = self
                        .ready
                        .wait_timeout(g, CANCEL_POLL)
                        .unwrap_or_else(|p| p.into_inner())
                        .0;
                    continue;
                }
                g.in_flight.insert(key.clone());
                break;
            }
        }
        // This thread owns the key until it is removed from `in_flight`; `file_lock` holds the
        // key against other processes until the computed basis is on disk.
        let mut file_lock = None;
        let (result, source) = match self.load(&key, mesh.n_vertices()) {
            Some(b) => (Ok(b), Source::Disk),
            None => match self.lock_key(&key, cancel) {
                Err(e) => (Err(e), Source::Computed),
                Ok(lock) => {
                    file_lock = lock;
                    // Another process may have written it while this one waited for the lock.
                    match self.load(&key, mesh.n_vertices()) {
                        Some(b) => (Ok(b), Source::Disk),
                        None => {
                            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                                (self.compute)(mesh, k, cancel)
                            }))
                            .unwrap_or_else(|_| {
                                Err(SpectralError::NoConvergence(
                                    "the eigensolver panicked".into(),
                                ))
                            });
                            (r, Source::Computed)
                        }
                    }
                }
            },
        };
        let result = result.map(Arc::new);
        match (&result, source) {
            (Ok(b), Source::Computed) => self.store(&key, b),
            (Ok(_), Source::Disk) => self.touch(&key),
            _ => {}
        }
        drop(file_lock);
        {
            let mut g = self.lock();
            g.in_flight.remove(&key);
            if let Ok(b) = &result {
                self.insert(&mut g, key, b.clone());
            }
        }
        self.ready.notify_all();
        match (source, &result) {
            // A canceled solve computed nothing; a waiting job takes the key over.
            (_, Err(SpectralError::Canceled(_))) => {}
            (Source::Disk, _) => {
                self.disk_hits.fetch_add(1, Ordering::Relaxed);
            }
            _ => {
                self.misses.fetch_add(1, Ordering::Relaxed);
            }
        }
        result.map(|b| (b, source))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn insert(&self, g: &mut Inner, key: EigenbasisKey, basis: Arc<Eigenbasis>) {
        let bytes = basis_bytes(&basis);
        if bytes > self.budget {
            return;
        }
        g.tick += 1;
        let last_used = g.tick;
        if let Some(old) = g.entries.insert(
            key,
            Entry {
                basis,
                bytes,
                last_used,
                touched: Instant::now(),
            },
        ) {
            g.bytes -= old.bytes;
        }
        g.bytes += bytes;
        while g.bytes > self.budget {
            let Some(lru) = g
                .entries
                .iter()
                .min_by_key(|(_, e)| e.last_used)
                .map(|(k, _)| k.clone())
            else {
                break;
            };
            if let Some(e) = g.entries.remove(&lru) {
                g.bytes -= e.bytes;
            }
        }
    }

    /// The exclusive lock of `key` among the processes sharing the blob store, waited for while
    /// `cancel` is not raised (`Err(Canceled)` when it is). `Ok(None)` without persistence or a
    /// lock between processes, or when the lock cannot be used (logged; the basis is then
    /// computed without it, which is correct, only possibly twice).
    fn lock_key(
        &self,
        key: &EigenbasisKey,
        cancel: &CancelToken,
    ) -> Result<Option<Held>, SpectralError> {
        let Some(p) = &self.persist else {
            return Ok(None);
        };
        match &p.lock {
            CrossLock::None => Ok(None),
            CrossLock::File(files) => Self::lock_file(files, key, cancel),
            CrossLock::Advisory(pool) => Self::lock_advisory(pool, &p.rt, key, cancel),
        }
    }

    fn lock_file(
        files: &Files,
        key: &EigenbasisKey,
        cancel: &CancelToken,
    ) -> Result<Option<Held>, SpectralError> {
        let path = files.basis_lock_path(&Self::file_name(key));
        let file = match std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
        {
            Ok(f) => f,
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "cannot open the basis lock file");
                return Ok(None);
            }
        };
        loop {
            match file.try_lock() {
                Ok(()) => return Ok(Some(Held::File(file))),
                Err(std::fs::TryLockError::WouldBlock) => {
                    cancel.check()?;
                    std::thread::sleep(CANCEL_POLL);
                }
                Err(std::fs::TryLockError::Error(e)) => {
                    tracing::warn!(path = %path.display(), error = %e, "cannot lock the basis lock file");
                    return Ok(None);
                }
            }
        }
    }

    fn lock_advisory(
        pool: &sqlx::PgPool,
        rt: &tokio::runtime::Handle,
        key: &EigenbasisKey,
        cancel: &CancelToken,
    ) -> Result<Option<Held>, SpectralError> {
        let id = advisory_id(&Self::file_name(key));
        let mut conn = match rt.block_on(pool.acquire()) {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!(error = %e, "no database connection for the basis lock");
                return Ok(None);
            }
        };
        loop {
            let got = rt.block_on(
                sqlx::query_scalar::<_, bool>("SELECT pg_try_advisory_lock($1)")
                    .bind(id)
                    .fetch_one(&mut *conn),
            );
            match got {
                Ok(true) => {
                    return Ok(Some(Held::Advisory {
                        conn: Some(conn),
                        id,
                        rt: rt.clone(),
                    }));
                }
                Ok(false) => {
                    cancel.check()?;
                    std::thread::sleep(CANCEL_POLL);
                }
                Err(e) => {
                    tracing::warn!(error = %e, "cannot take the basis advisory lock");
                    return Ok(None);
                }
            }
        }
    }

    fn file_name(key: &EigenbasisKey) -> String {
        format!("{}-k{}-{}", key.mesh_hash, key.k, key.operator)
    }

    /// The persisted basis of `key`, if its object decodes to exactly that key and `n` vertices.
    fn load(&self, key: &EigenbasisKey, n: usize) -> Option<Eigenbasis> {
        let p = self.persist.as_ref()?;
        let name = basis_key(&Self::file_name(key));
        let bytes = match p.blobs.get_blocking(&p.rt, &name) {
            Ok(b) => b?,
            Err(e) => {
                tracing::warn!(error = %e, "cannot read a persisted eigenbasis; recomputing");
                return None;
            }
        };
        let why = match Eigenbasis::from_bytes(&bytes) {
            Ok(b) if b.n() == n && &b.key == key => return Some(b),
            Ok(_) => "persisted eigenbasis has another key; recomputing".to_string(),
            Err(e) => format!("persisted eigenbasis unreadable ({e}); recomputing"),
        };
        tracing::warn!(key = %name, "{why}");
        let _ = p.blobs.delete_blocking(&p.rt, &name);
        None
    }

    /// Persist a computed basis, then hold the persisted ones to the disk budget.
    fn store(&self, key: &EigenbasisKey, basis: &Eigenbasis) {
        if let Some(p) = &self.persist {
            let name = basis_key(&Self::file_name(key));
            if let Err(e) = p.blobs.put_blocking(&p.rt, &name, basis.to_bytes().into()) {
                tracing::warn!(error = %e, "cannot persist eigenbasis");
                return;
            }
            self.enforce_disk_budget(Some(&name));
        }
    }

    /// [`evict_over_budget`] with this cache's budget (nothing without one), from a thread
    /// outside the runtime; counted in [`BasisCache::disk_evictions`], failures logged.
    fn enforce_disk_budget(&self, keep: Option<&str>) {
        if let Some(p) = &self.persist
            && let Some(budget) = p.disk_budget
        {
            match p.rt.block_on(evict_over_budget(&p.blobs, budget, keep)) {
                Ok(removed) => {
                    self.disk_evictions
                        .fetch_add(removed.len() as u64, Ordering::Relaxed);
                }
                Err(e) => {
                    tracing::warn!(error = %e, "cannot hold the persisted eigenbases to their budget")
                }
            }
        }
    }

    /// The disk budget pass of the housekeeping (`serve`'s start-up and hourly pass): async,
    /// for the runtime's own tasks.
    pub async fn enforce_disk_budget_async(&self) -> Result<usize, super::blobs::BlobError> {
        let Some(p) = &self.persist else {
            return Ok(0);
        };
        let Some(budget) = p.disk_budget else {
            return Ok(0);
        };
        let removed = evict_over_budget(&p.blobs, budget, None).await?;
        self.disk_evictions
            .fetch_add(removed.len() as u64, Ordering::Relaxed);
        Ok(removed.len())
    }

    /// Mark the persisted basis of `key` as used now (its modification time), on a directory
    /// store; S3 objects keep their write time. Without a disk budget recency is not needed.
    fn touch(&self, key: &EigenbasisKey) {
        let Some(p) = &self.persist else {
            return;
        };
        let (Some(files), Some(_)) = (p.blobs.directory_files(), p.disk_budget) else {
            return;
        };
        let path = files.basis_path(&Self::file_name(key));
        let r = std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .and_then(|f| f.set_modified(SystemTime::now()));
        if let Err(e) = r
            && e.kind() != std::io::ErrorKind::NotFound
        {
            tracing::warn!(path = %path.display(), error = %e, "cannot mark a persisted eigenbasis as used");
        }
    }
}

/// Memory held by a basis (eigenvectors, eigenvalues, mass).
pub fn basis_bytes(b: &Eigenbasis) -> u64 {
    ((b.n() * b.k() + b.n() + b.k()) * 8) as u64
}

/// The [`BasisProvider`] handed to one job: the shared caches plus a tally of this job's hits
/// and misses (reported in the result's timings).
pub struct JobBases<'a> {
    pub cache: &'a BasisCache,
    /// The field-set cache ([`JobBases::with_fields`]; none: computed by every job).
    pub fields: Option<&'a FieldCache>,
    /// The job's cancel flag (the pipeline's).
    pub cancel: &'a CancelToken,
    pub hits: AtomicU64,
    pub misses: AtomicU64,
    pub field_hits: AtomicU64,
    pub field_misses: AtomicU64,
}

impl<'a> JobBases<'a> {
    pub fn new(cache: &'a BasisCache, cancel: &'a CancelToken) -> Self {
        JobBases {
            cache,
            fields: None,
            cancel,
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
            field_hits: AtomicU64::new(0),
            field_misses: AtomicU64::new(0),
        }
    }

    /// Field sets through `fields`.
    pub fn with_fields(mut self, fields: &'a FieldCache) -> Self {
        self.fields = Some(fields);
        self
    }
}

impl BasisProvider for JobBases<'_> {
    fn basis(&self, mesh: &Mesh, k: usize) -> Result<(Arc<Eigenbasis>, bool), SpectralError> {
        let (b, src) = self.cache.get(mesh, k, self.cancel)?;
        let hit = src != Source::Computed;
        if hit {
            self.hits.fetch_add(1, Ordering::Relaxed);
        } else {
            self.misses.fetch_add(1, Ordering::Relaxed);
        }
        Ok((b, hit))
    }

    fn field_set(
        &self,
        basis: &Eigenbasis,
        kind: FieldBasisKind,
        n: usize,
        compute: &dyn Fn() -> Result<FieldSet, PipelineError>,
    ) -> Result<(Arc<FieldSet>, bool), PipelineError> {
        let (set, hit) = match self.fields {
            Some(fc) => fc.get(field_key(basis, kind, n), self.cancel, compute)?,
            None => (Arc::new(compute()?), false),
        };
        let tally = if hit {
            &self.field_hits
        } else {
            &self.field_misses
        };
        tally.fetch_add(1, Ordering::Relaxed);
        Ok((set, hit))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cancel::Canceled;
    use crate::mesh::generate::icosphere;
    use std::sync::atomic::AtomicUsize;

    /// A runtime for the blob store's calls (the tests' threads are outside any runtime).
    pub(crate) fn test_rt() -> tokio::runtime::Handle {
        static RT: std::sync::OnceLock<tokio::runtime::Runtime> = std::sync::OnceLock::new();
        RT.get_or_init(|| tokio::runtime::Runtime::new().unwrap())
            .handle()
            .clone()
    }

    /// Persistence in the directory store `files` (lock files between "processes").
    fn on_dir(files: Files) -> Option<Persist> {
        let blobs = Blobs::open(None, &files).unwrap();
        Some(Persist::new(blobs, test_rt(), None))
    }

    fn counting_cache(files: Option<Persist>, budget: u64) -> (Arc<BasisCache>, Arc<AtomicUsize>) {
        counting_cache_blocking(files, budget, false)
    }

    /// A cache counting its solves; with `block_first` the first solve blocks until its token
    /// is raised (a long solve).
    fn counting_cache_blocking(
        files: Option<Persist>,
        budget: u64,
        block_first: bool,
    ) -> (Arc<BasisCache>, Arc<AtomicUsize>) {
        let count = Arc::new(AtomicUsize::new(0));
        let c = count.clone();
        let cache = BasisCache::with_compute(
            files,
            budget,
            Box::new(move |m, k, cancel| {
                let first = c.fetch_add(1, Ordering::SeqCst) == 0;
                // Slow enough that the other threads arrive while it is in flight.
                std::thread::sleep(std::time::Duration::from_millis(100));
                if block_first && first {
                    while !cancel.is_canceled() {
                        std::thread::sleep(std::time::Duration::from_millis(5));
                    }
                    return Err(Canceled.into());
                }
                compute_eigenbasis(m, k, &EigenOptions::default(), &CancelToken::never())
            }),
        );
        (Arc::new(cache), count)
    }

    #[test]
    fn concurrent_requests_compute_once_and_restart_reads_disk() {
        let dir = tempfile::tempdir().unwrap();
        let files = Files::open(dir.path()).unwrap();
        let mesh = Arc::new(icosphere(1)); // 42 vertices
        let (cache, count) = counting_cache(on_dir(files.clone()), 1 << 30);
        let handles: Vec<_> = (0..4)
            .map(|_| {
                let (c, m) = (cache.clone(), mesh.clone());
                std::thread::spawn(move || c.get(&m, 10, &CancelToken::never()).unwrap())
            })
            .collect();
        let got: Vec<_> = handles.into_iter().map(|h| h.join().unwrap()).collect();
        assert_eq!(count.load(Ordering::SeqCst), 1);
        assert_eq!(got.iter().filter(|g| g.1 == Source::Computed).count(), 1);
        assert_eq!(cache.misses.load(Ordering::SeqCst), 1);
        assert_eq!(cache.memory_hits.load(Ordering::SeqCst), 3);
        // Sphere: lambda_0 = 0 and the next three are equal (l = 1 multiplicity 3).
        let b = &got[0].0;
        assert!(b.evals[0].abs() < 1e-8);
        assert!((b.evals[1] - b.evals[3]).abs() < 1e-8 * b.evals[1]);
        // A "restarted" cache finds it on disk and does not compute.
        let (fresh, count2) = counting_cache(on_dir(files), 1 << 30);
        let (b2, src) = fresh.get(&mesh, 10, &CancelToken::never()).unwrap();
        assert_eq!(src, Source::Disk);
        assert_eq!(count2.load(Ordering::SeqCst), 0);
        assert_eq!(b2.evals, b.evals);
        assert_eq!(b2.evecs, b.evecs);
        assert_eq!(b2.mass, b.mass);
    }

    /// Caches `a` and `b` (two processes) ask for the same k = 10 basis at once: one solve over
    /// both, one read from disk (or the blob store).
    fn race_for_one_basis(
        caches: [(Arc<BasisCache>, Arc<AtomicUsize>); 2],
        mesh: &Arc<Mesh>,
    ) -> Vec<(Arc<Eigenbasis>, Source)> {
        let counts: Vec<_> = caches.iter().map(|(_, n)| n.clone()).collect();
        let handles: Vec<_> = caches
            .into_iter()
            .map(|(c, _)| {
                let m = mesh.clone();
                std::thread::spawn(move || c.get(&m, 10, &CancelToken::never()).unwrap())
            })
            .collect();
        let got: Vec<_> = handles.into_iter().map(|h| h.join().unwrap()).collect();
        assert_eq!(
            counts
                .iter()
                .map(|n| n.load(Ordering::SeqCst))
                .sum::<usize>(),
            1,
            "one solve over both processes"
        );
        let mut sources: Vec<_> = got.iter().map(|g| g.1).collect();
        sources.sort_by_key(|s| *s as u8);
        assert_eq!(sources, [Source::Disk, Source::Computed]);
        got
    }

    /// Two caches on one data directory stand for two processes (`flock` locks belong to open
    /// files, so they conflict within a process too): asked for the same basis at the same time,
    /// one computes it and the other reads it from disk.
    #[test]
    fn two_processes_on_one_data_directory_compute_a_basis_once() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = Arc::new(icosphere(1));
        let (a, count_a) = counting_cache(on_dir(Files::open(dir.path()).unwrap()), 1 << 30);
        let (b, count_b) = counting_cache(on_dir(Files::open(dir.path()).unwrap()), 1 << 30);
        let got = race_for_one_basis([(a, count_a), (b, count_b)], &mesh);
        assert_eq!(got[0].0.evals, got[1].0.evals);
        // A process waiting for another's lock stops waiting when its job is canceled.
        let (c, _) = counting_cache(on_dir(Files::open(dir.path()).unwrap()), 1 << 30);
        let key = EigenbasisKey {
            mesh_hash: mesh.content_hash(),
            k: 12,
            operator: OPERATOR_ID.to_string(),
        };
        let held = c.lock_key(&key, &CancelToken::never()).unwrap().unwrap();
        let flag = CancelToken::new();
        flag.cancel();
        let (d, count_d) = counting_cache(on_dir(Files::open(dir.path()).unwrap()), 1 << 30);
        assert!(matches!(
            d.get(&mesh, 12, &flag),
            Err(SpectralError::Canceled(_))
        ));
        assert_eq!(count_d.load(Ordering::SeqCst), 0);
        drop(held);
        assert_eq!(
            d.get(&mesh, 12, &CancelToken::never()).unwrap().1,
            Source::Computed
        );
    }

    /// On S3 (no lock files) two "processes", each with its own database pool, agree through a
    /// PostgreSQL advisory lock: one computes, the other reads the object; a waiter for a held
    /// lock stops when canceled; a lock is released when its holder finishes.
    #[test]
    fn two_processes_on_s3_compute_a_basis_once_under_an_advisory_lock() {
        use crate::service::blobs::s3test::S3Server;
        use crate::service::store::testdb::TestDb;
        let test = "two_processes_on_s3_compute_a_basis_once";
        let Some(db) = TestDb::create("cache_s3_lock") else {
            return;
        };
        let Some(s3) = S3Server::start(test, "fm-cache") else {
            return;
        };
        let rt = test_rt();
        let dir = tempfile::tempdir().unwrap();
        let files = Files::open(dir.path()).unwrap();
        let process = || {
            let blobs =
                Blobs::open_with_env(Some(&s3.url("bases-test")), &files, s3.env()).unwrap();
            let pool = rt.block_on(sqlx::PgPool::connect(&db.url)).unwrap();
            let p = Persist::new(blobs, rt.clone(), Some(pool));
            assert!(matches!(p.lock, CrossLock::Advisory(_)));
            counting_cache(Some(p), 1 << 30)
        };
        let mesh = Arc::new(icosphere(1));
        let ((a, count_a), (b, count_b)) = (process(), process());
        let got = race_for_one_basis([(a, count_a), (b, count_b)], &mesh);
        assert_eq!(got[0].0.evecs, got[1].0.evecs);
        // The object is in the bucket, under the prefix.
        let name = BasisCache::file_name(&got[0].0.key);
        assert!(
            s3.root
                .join("fm-cache/bases-test")
                .join(basis_key(&name))
                .is_file()
        );
        // A held lock: a canceled waiter gives up without computing; once released, it computes.
        let (c, _) = process();
        let key = EigenbasisKey {
            mesh_hash: mesh.content_hash(),
            k: 12,
            operator: OPERATOR_ID.to_string(),
        };
        let held = c.lock_key(&key, &CancelToken::never()).unwrap().unwrap();
        let (d, count_d) = process();
        let flag = CancelToken::new();
        flag.cancel();
        assert!(matches!(
            d.get(&mesh, 12, &flag),
            Err(SpectralError::Canceled(_))
        ));
        assert_eq!(count_d.load(Ordering::SeqCst), 0);
        drop(held);
        assert_eq!(
            d.get(&mesh, 12, &CancelToken::never()).unwrap().1,
            Source::Computed
        );
        assert_eq!(
            c.get(&mesh, 12, &CancelToken::never()).unwrap().1,
            Source::Disk
        );
    }

    #[test]
    fn cancel_ends_a_solve_or_a_wait_and_a_waiter_takes_over() {
        let mesh = Arc::new(icosphere(1));
        let (cache, count) = counting_cache_blocking(None, 1 << 30, true);
        // Job A computes (blocked until canceled); C waits for A's key and is canceled;
        // B waits and is never canceled.
        let (fa, fc) = (CancelToken::new(), CancelToken::new());
        let spawn = |flag: CancelToken| {
            let (c, m) = (cache.clone(), mesh.clone());
            std::thread::spawn(move || {
                let t0 = std::time::Instant::now();
                (c.get(&m, 10, &flag), t0.elapsed())
            })
        };
        let a = spawn(fa.clone());
        std::thread::sleep(Duration::from_millis(30));
        let b = spawn(CancelToken::never());
        let c = spawn(fc.clone());
        std::thread::sleep(Duration::from_millis(200));
        fc.cancel();
        let (rc, tc) = c.join().unwrap();
        assert_eq!(rc.unwrap_err(), SpectralError::Canceled(Canceled));
        assert!(
            tc < Duration::from_secs(2),
            "the waiter took {tc:?} to see its flag"
        );
        assert_eq!(
            count.load(Ordering::SeqCst),
            1,
            "only A has started a solve"
        );
        fa.cancel();
        assert_eq!(
            a.join().unwrap().0.unwrap_err(),
            SpectralError::Canceled(Canceled)
        );
        // B takes the key over and computes the basis itself.
        let (rb, _) = b.join().unwrap();
        let (basis, src) = rb.unwrap();
        assert_eq!(src, Source::Computed);
        assert!(basis.evals[0].abs() < 1e-8);
        assert_eq!(count.load(Ordering::SeqCst), 2);
        assert_eq!(
            cache.misses.load(Ordering::SeqCst),
            1,
            "a canceled solve is no miss"
        );
        assert_eq!(
            cache.get(&mesh, 10, &CancelToken::never()).unwrap().1,
            Source::Memory
        );
    }

    #[test]
    fn lru_evicts_least_recently_used_within_budget() {
        let a = icosphere(0); // 12 vertices
        let b = crate::mesh::generate::subdivide_midpoint(&a); // 42
        let one = ((12 * 5 + 12 + 5) * 8) as u64;
        let two = ((42 * 5 + 42 + 5) * 8) as u64;
        let (cache, count) = counting_cache(None, one + two);
        cache.get(&a, 5, &CancelToken::never()).unwrap();
        cache.get(&b, 5, &CancelToken::never()).unwrap();
        assert_eq!(cache.bytes(), one + two);
        cache.get(&a, 5, &CancelToken::never()).unwrap(); // a is now the most recent
        cache.get(&a, 6, &CancelToken::never()).unwrap(); // over budget: b is evicted
        assert_eq!(count.load(Ordering::SeqCst), 3);
        assert!(cache.bytes() <= one + two);
        cache.get(&a, 5, &CancelToken::never()).unwrap();
        assert_eq!(count.load(Ordering::SeqCst), 3, "a must still be cached");
        cache.get(&b, 5, &CancelToken::never()).unwrap();
        assert_eq!(count.load(Ordering::SeqCst), 4, "b must have been evicted");
    }

    /// `--basis-disk-budget-bytes`: the persisted bases beyond the budget are removed least
    /// recently used first, where a read from disk counts as a use (it refreshes the file's
    /// modification time), and the basis just written is kept.
    #[test]
    fn the_disk_budget_evicts_the_least_recently_used_persisted_bases() {
        let dir = tempfile::tempdir().unwrap();
        let files = Files::open(dir.path()).unwrap();
        let (m0, m1) = (icosphere(0), icosphere(1)); // 12 and 42 vertices
        let path = |m: &Mesh, k: usize| {
            files.basis_path(&BasisCache::file_name(&EigenbasisKey {
                mesh_hash: m.content_hash(),
                k,
                operator: OPERATOR_ID.to_string(),
            }))
        };
        let size = |p: &std::path::Path| std::fs::metadata(p).unwrap().len();
        let (pa, pb, pc) = (path(&m0, 5), path(&m1, 5), path(&m0, 6));
        // Without a budget (0) everything stays.
        let unlimited = on_dir(files.clone()).map(|p| p.with_disk_budget(0));
        assert!(unlimited.as_ref().unwrap().disk_budget.is_none());
        let (first, _) = counting_cache(unlimited, 1 << 30);
        for (m, k) in [(&m0, 5), (&m1, 5), (&m0, 6)] {
            first.get(m, k, &CancelToken::never()).unwrap();
        }
        assert!(pa.is_file() && pb.is_file() && pc.is_file());
        // Room for b and c (the larger pair), not for all three; c is computed again below.
        let budget = size(&pb) + size(&pc);
        assert!(size(&pa) < size(&pb));
        std::fs::remove_file(&pc).unwrap();
        // a was used before b.
        let now = SystemTime::now();
        for (p, ago) in [(&pa, 100), (&pb, 50)] {
            std::fs::File::options()
                .write(true)
                .open(p)
                .unwrap()
                .set_modified(now - Duration::from_secs(ago))
                .unwrap();
        }
        // A new process with the budget: reading a from disk makes it the most recent, so
        // writing c (over the budget) evicts b.
        let budgeted = || on_dir(files.clone()).map(|p| p.with_disk_budget(budget));
        let (cache, count) = counting_cache(budgeted(), 1 << 30);
        assert_eq!(
            cache.get(&m0, 5, &CancelToken::never()).unwrap().1,
            Source::Disk
        );
        assert_eq!(
            cache.get(&m0, 6, &CancelToken::never()).unwrap().1,
            Source::Computed
        );
        assert!(pa.is_file(), "a was read from disk after b was last used");
        assert!(!pb.is_file(), "b is the least recently used");
        assert!(pc.is_file(), "the basis just written is kept");
        assert_eq!(cache.disk_evictions.load(Ordering::SeqCst), 1);
        // b is recomputed when asked for again, and written; now a (older than c) goes.
        let (fresh, fresh_count) = counting_cache(budgeted(), 1 << 30);
        assert_eq!(
            fresh.get(&m1, 5, &CancelToken::never()).unwrap().1,
            Source::Computed
        );
        assert_eq!(fresh_count.load(Ordering::SeqCst), 1);
        assert!(pb.is_file() && pc.is_file() && !pa.is_file());
        assert_eq!(count.load(Ordering::SeqCst), 1);
        // The housekeeping pass with a smaller budget keeps the most recent only.
        let small = on_dir(files.clone()).unwrap().with_disk_budget(size(&pb));
        let (house, _) = counting_cache(Some(small), 1 << 30);
        let removed = test_rt()
            .block_on(house.enforce_disk_budget_async())
            .unwrap();
        assert_eq!(removed, 1);
        assert!(pb.is_file() && !pc.is_file());
        // The lock files are not bases: never counted or removed.
        assert!(
            files
                .basis_lock_path(&BasisCache::file_name(
                    &fresh.get(&m1, 5, &CancelToken::never()).unwrap().0.key
                ))
                .exists()
        );
    }

    #[test]
    fn old_or_corrupted_files_on_disk_are_recomputed_not_misread() {
        let dir = tempfile::tempdir().unwrap();
        let files = Files::open(dir.path()).unwrap();
        let mesh = icosphere(0);
        // A version-1 entry: another codec, another mesh hash, in `bases/`. Never looked at.
        let old = dir
            .path()
            .join("bases")
            .join("0123abcd-k4-cotan-lumped-v1.bin");
        std::fs::write(&old, b"FMEB0001 old codec bytes").unwrap();
        let (cache, count) = counting_cache(on_dir(files.clone()), 1 << 30);
        let (b, src) = cache.get(&mesh, 4, &CancelToken::never()).unwrap();
        assert_eq!(src, Source::Computed);
        assert_eq!(b.key.mesh_hash, mesh.content_hash());
        assert!(old.exists(), "version-1 files are left alone");
        // The persisted file is the checksummed codec, keyed by Mesh::content_hash.
        let path = files.basis_path(&BasisCache::file_name(&b.key));
        assert!(path.starts_with(dir.path().join("bases").join("v2")));
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(Eigenbasis::from_bytes(&bytes).unwrap(), *b);
        // Corrupt it: a fresh cache recomputes, rewrites it, and the next one reads it.
        let mut bad = bytes.clone();
        bad[40] ^= 1;
        std::fs::write(&path, &bad).unwrap();
        let (fresh, count2) = counting_cache(on_dir(files.clone()), 1 << 30);
        assert_eq!(
            fresh.get(&mesh, 4, &CancelToken::never()).unwrap().1,
            Source::Computed
        );
        assert_eq!(count2.load(Ordering::SeqCst), 1);
        let (again, count3) = counting_cache(on_dir(files), 1 << 30);
        let (b3, src3) = again.get(&mesh, 4, &CancelToken::never()).unwrap();
        assert_eq!((src3, count3.load(Ordering::SeqCst)), (Source::Disk, 0));
        assert_eq!(*b3, *b);
        assert_eq!(count.load(Ordering::SeqCst), 1);
    }
}
