//! Field-set cache: the target's vector-field basis and its operators `D_i`
//! ([`crate::pipeline::FieldSet`]) per (eigenbasis key, field basis kind, number of fields), in
//! memory with a byte budget (`--field-cache-bytes`, least recently used evicted first). The
//! field set is a deterministic function of the target mesh and its eigenbasis (whose key holds
//! the mesh's content hash and k), so a second job on the same target skips the stage
//! `vector_field_basis`. Not persisted: it is recomputed after a restart and by each process
//! (it costs about as much as one eigenbasis).
//!
//! Concurrent requests for one key compute it once: the first marks the key in flight, the
//! others wait (watching their cancel flag); when the computing job fails or is canceled, a
//! waiting job computes it.

use crate::cancel::CancelToken;
use crate::pipeline::{FieldBasisKind, FieldSet, PipelineError};
use crate::spectral::{Eigenbasis, EigenbasisKey};
use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// How often a waiting job looks at its cancel flag.
const CANCEL_POLL: Duration = Duration::from_millis(50);

/// What a field set is computed from.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct FieldKey {
    pub basis: EigenbasisKey,
    pub kind: FieldBasisKind,
    pub fields: usize,
}

struct Entry {
    set: Arc<FieldSet>,
    bytes: u64,
    last_used: u64,
}

#[derive(Default)]
struct Inner {
    entries: HashMap<FieldKey, Entry>,
    in_flight: HashSet<FieldKey>,
    tick: u64,
    bytes: u64,
}

/// The service's field-set cache (module doc).
pub struct FieldCache {
    budget: u64,
    inner: Mutex<Inner>,
    ready: Condvar,
    pub hits: AtomicU64,
    pub misses: AtomicU64,
}

impl FieldCache {
    pub fn new(budget: u64) -> FieldCache {
        FieldCache {
            budget,
            inner: Mutex::new(Inner::default()),
            ready: Condvar::new(),
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        }
    }

    /// Bytes held.
    pub fn bytes(&self) -> u64 {
        self.lock().bytes
    }

    /// The field set of `key`, computed by `compute` unless it is held (then `true`). A raised
    /// `cancel` ends a wait for another job's computation with [`PipelineError::Canceled`].
    pub fn get(
        &self,
        key: FieldKey,
        cancel: &CancelToken,
        compute: &dyn Fn() -> Result<FieldSet, PipelineError>,
    ) -> Result<(Arc<FieldSet>, bool), PipelineError> {
        {
            let mut g = self.lock();
            loop {
                g.tick += 1;
                let tick = g.tick;
                if let Some(e) = g.entries.get_mut(&key) {
                    e.last_used = tick;
                    self.hits.fetch_add(1, Ordering::Relaxed);
                    return Ok((e.set.clone(), true));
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
        // This thread owns the key until it leaves `in_flight` (also on a panic in `compute`).
        struct Release<'a>(&'a FieldCache, &'a FieldKey);
        impl Drop for Release<'_> {
            fn drop(&mut self) {
                self.0.lock().in_flight.remove(self.1);
                self.0.ready.notify_all();
            }
        }
        let release = Release(self, &key);
        let result = compute().map(Arc::new);
        if let Ok(set) = &result {
            self.misses.fetch_add(1, Ordering::Relaxed);
            let mut g = self.lock();
            self.insert(&mut g, key.clone(), set.clone());
        }
        drop(release);
        result.map(|s| (s, false))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn insert(&self, g: &mut Inner, key: FieldKey, set: Arc<FieldSet>) {
        let bytes = set.bytes();
        if bytes > self.budget {
            return;
        }
        g.tick += 1;
        let last_used = g.tick;
        if let Some(old) = g.entries.insert(
            key,
            Entry {
                set,
                bytes,
                last_used,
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
}

/// The key of the field set of the target whose eigenbasis is `basis`.
pub fn field_key(basis: &Eigenbasis, kind: FieldBasisKind, fields: usize) -> FieldKey {
    FieldKey {
        basis: basis.key.clone(),
        kind,
        fields,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cancel::CancelToken;
    use crate::mesh::MeshGeometry;
    use crate::mesh::generate::ellipsoid;
    use crate::spectral::{EigenOptions, compute_eigenbasis};
    use crate::vectorfield::{hodge::hodge_field_basis, operators};
    use std::sync::atomic::AtomicUsize;

    fn hodge_set(geom: &MeshGeometry<'_>, basis: &Eigenbasis, n: usize) -> FieldSet {
        let never = CancelToken::never();
        let fields = hodge_field_basis(geom, basis, n, &never).unwrap();
        let operators = operators(geom, basis, &fields, &never).unwrap();
        FieldSet { fields, operators }
    }

    #[test]
    fn a_second_request_reuses_the_set_and_it_equals_a_fresh_one() {
        let m = ellipsoid(3, [1.0, 0.8, 0.6]);
        let geom = MeshGeometry::new(&m);
        let never = CancelToken::never();
        let basis = compute_eigenbasis(&m, 30, &EigenOptions::default(), &never).unwrap();
        let cache = FieldCache::new(1 << 30);
        let computed = AtomicUsize::new(0);
        let compute = || {
            computed.fetch_add(1, Ordering::SeqCst);
            Ok(hodge_set(&geom, &basis, 12))
        };
        let key = field_key(&basis, FieldBasisKind::Hodge, 12);
        let (a, hit_a) = cache.get(key.clone(), &never, &compute).unwrap();
        let (b, hit_b) = cache.get(key.clone(), &never, &compute).unwrap();
        assert_eq!((hit_a, hit_b), (false, true));
        assert_eq!(computed.load(Ordering::SeqCst), 1);
        assert!(Arc::ptr_eq(&a, &b));
        assert_eq!(cache.bytes(), a.bytes());
        // the kept set is bit for bit the one a fresh computation gives
        let fresh = hodge_set(&geom, &basis, 12);
        assert_eq!(b.fields.fields, fresh.fields.fields);
        assert_eq!(b.fields.eigenvalues, fresh.fields.eigenvalues);
        assert_eq!(b.fields.coexact, fresh.fields.coexact);
        assert_eq!(b.operators, fresh.operators);
        // another kind or another field count is another key
        let (_, hit) = cache
            .get(
                field_key(&basis, FieldBasisKind::Hodge, 10),
                &never,
                &compute,
            )
            .unwrap();
        assert!(!hit);
        assert_eq!(computed.load(Ordering::SeqCst), 2);
        assert_eq!(cache.hits.load(Ordering::Relaxed), 1);
        assert_eq!(cache.misses.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn concurrent_requests_compute_once_and_failures_are_not_kept() {
        let m = ellipsoid(2, [1.0, 0.8, 0.6]);
        let geom = MeshGeometry::new(&m);
        let never = CancelToken::never();
        let basis = compute_eigenbasis(&m, 20, &EigenOptions::default(), &never).unwrap();
        let cache = FieldCache::new(1 << 30);
        let key = field_key(&basis, FieldBasisKind::Hodge, 8);
        let fail = || Err(PipelineError::InvalidInput("no".into()));
        assert!(cache.get(key.clone(), &never, &fail).is_err());
        assert_eq!(cache.bytes(), 0);
        let computed = AtomicUsize::new(0);
        let compute = || {
            computed.fetch_add(1, Ordering::SeqCst);
            std::thread::sleep(Duration::from_millis(100));
            Ok(hodge_set(&geom, &basis, 8))
        };
        let hits: Vec<bool> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..3)
                .map(|_| s.spawn(|| cache.get(key.clone(), &never, &compute).unwrap().1))
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert_eq!(computed.load(Ordering::SeqCst), 1);
        assert_eq!(hits.iter().filter(|&&h| h).count(), 2);
        // a budget smaller than the set keeps nothing
        let small = FieldCache::new(16);
        small.get(key.clone(), &never, &compute).unwrap();
        assert_eq!(small.bytes(), 0);
    }
}
