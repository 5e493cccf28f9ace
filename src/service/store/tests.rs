//! The queue and idempotency facts, checked on both backends (PostgreSQL when
//! `FLOWMATCH_TEST_DATABASE_URL` is set, each test in its own database).

use super::leases::{QueueStats, Reaped};
use super::testdb::TestDb;
use super::*;
use crate::service::config::WorkerConfig;
use crate::service::errors::Code;
use crate::service::queue::{Beat, Queue};
use std::time::Duration;

/// A queue on `store` as a worker process with this lease and attempt bound would hold it.
fn queue(store: &Store, lease_s: f64, max_attempts: i64) -> Queue {
    let mut c = WorkerConfig::with_data_dir(".".into());
    c.lease_s = Some(lease_s);
    c.max_attempts = Some(max_attempts);
    Queue::new(store.clone(), &c)
}

/// A mesh row `id` (file `h-<id>`, owner `owner`).
fn mesh_row(id: &str, owner: Option<&str>, size: i64) -> MeshRow {
    MeshRow {
        id: id.into(),
        created_at: String::new(),
        format: "off".into(),
        file_hash: format!("h-{id}"),
        file_size: size,
        content_hash: format!("c-{id}"),
        vertices: 4,
        faces: 4,
        report: "{}".into(),
        owner: owner.map(str::to_string),
    }
}

/// The store of `url` with the meshes `s` and `t` that the queue tests' jobs name (a job's
/// meshes must exist: the foreign keys of migration 0006).
async fn open_with_meshes(url: &str) -> Store {
    let store = Store::open(url).await.unwrap();
    for id in ["s", "t"] {
        store.insert_mesh(&mesh_row(id, None, 10)).await.unwrap();
    }
    store
}

/// `f(url)` on a fresh SQLite file, then on a fresh PostgreSQL database if one is configured.
async fn on_both<F, Fut>(test: &str, f: F)
where
    F: Fn(String) -> Fut,
    Fut: std::future::Future<Output = ()>,
{
    let dir = tempfile::tempdir().unwrap();
    f(format!("sqlite://{}", dir.path().join("t.db").display())).await;
    if let Some(db) = TestDb::create(test) {
        f(db.url.clone()).await;
    }
}

#[tokio::test]
async fn queue_claims_in_order_and_requeues_after_crash() {
    on_both("queue_claims_in_order", |url| async move {
        let store = open_with_meshes(&url).await;
        for i in 0..3 {
            let r = store
                .insert_job(&NewJob::new(&format!("j{i}"), "s", "t", "{}", "h", None))
                .await
                .unwrap();
            assert!(matches!(r, Inserted::New(_)));
        }
        // Idempotency: the same key returns the same job.
        let a = store
            .insert_job(&NewJob::new("k1", "s", "t", "{}", "h", Some("key")))
            .await
            .unwrap();
        let b = store
            .insert_job(&NewJob::new("k2", "s", "t", "{}", "h", Some("key")))
            .await
            .unwrap();
        match (a, b) {
            (Inserted::New(a), Inserted::Existing(b)) => assert_eq!(a.id, b.id),
            _ => panic!("idempotency key not honoured"),
        }
        let q = queue(&store, 0.3, 3);
        let first = q.claim().await.unwrap().unwrap();
        assert_eq!(first.id, "j0");
        assert_eq!(first.status, JobStatus::Processing);
        assert!(first.started_at.is_some());
        let j1 = store.get_job("j1").await.unwrap().unwrap();
        assert_eq!(store.queue_position(j1.seq).await.unwrap(), 0);
        let j2 = store.get_job("j2").await.unwrap().unwrap();
        assert_eq!(store.queue_position(j2.seq).await.unwrap(), 1);
        // A "crash" of the process running j0. SQLite: the next start-up re-enqueues it.
        // PostgreSQL: its lease expires and the next claim of another worker takes it back.
        let store = match store {
            Store::Sqlite(s) => {
                s.pool.close().await;
                let Store::Sqlite(s) = Store::open(&url).await.unwrap() else {
                    unreachable!()
                };
                assert_eq!(s.requeue_processing(3).await.unwrap(), (1, 0, 0));
                Store::Sqlite(s)
            }
            pg => {
                tokio::time::sleep(Duration::from_millis(400)).await;
                pg
            }
        };
        let q2 = queue(&store, 10.0, 3);
        let again = q2.claim().await.unwrap().unwrap();
        assert_eq!(again.id, "j0", "the interrupted job is first in line");
        assert_eq!(again.attempts, 2);
        if let Store::Postgres(_) = &store {
            // The first claimer lost its lease: it can neither renew it nor record an outcome.
            assert_eq!(q.heartbeat("j0", None).await.unwrap(), Beat::Lost);
            assert!(!q.succeed("j0", "zzz", 1).await.unwrap());
        }
        assert!(q2.succeed("j0", "abc", 3).await.unwrap());
        let done = store.get_job("j0").await.unwrap().unwrap();
        assert_eq!(done.status, JobStatus::Succeeded);
        assert!(done.duration_s.unwrap() >= 0.0);
        // RFC 3339 UTC with milliseconds on both backends.
        let t = done.finished_at.unwrap();
        assert_eq!(t.len(), "2026-01-01T00:00:00.000Z".len(), "{t}");
        assert!(t.ends_with('Z') && t.as_bytes()[10] == b'T' && t.as_bytes()[19] == b'.');
        assert_eq!(done.result_hash.as_deref(), Some("abc"));
        // Finishing twice does not overwrite.
        q2.fail("j0", JobStatus::Failed, Code::Internal, "x", None)
            .await
            .unwrap();
        assert_eq!(
            store.get_job("j0").await.unwrap().unwrap().status,
            JobStatus::Succeeded
        );
        assert!(store.cancel_enqueued("j1").await.unwrap());
        assert!(!store.cancel_enqueued("j1").await.unwrap());
        assert_eq!(store.count_status(JobStatus::Enqueued).await.unwrap(), 2);
        let (page, total) = store
            .list_jobs(None, Some(JobStatus::Enqueued), 10, 0)
            .await
            .unwrap();
        assert_eq!(total, 2);
        assert_eq!(
            page.iter().map(|j| j.id.as_str()).collect::<Vec<_>>(),
            ["j2", "k1"]
        );
        let mut counts = store.counts_by_status().await.unwrap();
        counts.sort_by_key(|c| c.0.as_str());
        assert_eq!(
            counts,
            [
                (JobStatus::Canceled, 1),
                (JobStatus::Enqueued, 2),
                (JobStatus::Succeeded, 1)
            ]
        );
        store.close().await;
    })
    .await;
}

#[tokio::test]
async fn idempotency_keys_expire_after_their_ttl() {
    on_both("idempotency_keys_expire", |url| async move {
        let store = open_with_meshes(&url).await.with_key_ttl(0.3);
        let new_id = |r: Inserted| match r {
            Inserted::New(j) => Ok(j.id),
            Inserted::Existing(j) => Err(j.id),
            Inserted::ModelMissing | Inserted::MeshMissing => panic!("no model was named"),
        };
        let a = store
            .insert_job(&NewJob::new("a", "s", "t", "{}", "h", Some("k")))
            .await
            .unwrap();
        assert_eq!(new_id(a), Ok("a".to_string()));
        // Within the TTL: the same key finds job a.
        let b = store
            .insert_job(&NewJob::new("b", "s", "t", "{}", "h", Some("k")))
            .await
            .unwrap();
        assert_eq!(new_id(b), Err("a".to_string()));
        tokio::time::sleep(Duration::from_millis(400)).await;
        // Expired: not found, and the same key now makes a new job; job a keeps its data.
        assert!(store.job_by_key("k").await.unwrap().is_none());
        let c = store
            .insert_job(&NewJob::new("c", "s", "t", "{}", "other", Some("k")))
            .await
            .unwrap();
        assert_eq!(new_id(c), Ok("c".to_string()));
        assert_eq!(store.job_by_key("k").await.unwrap().unwrap().id, "c");
        assert!(
            store
                .get_job("a")
                .await
                .unwrap()
                .unwrap()
                .idempotency_key
                .is_none()
        );
        // TTL 0: remembered forever.
        let forever = store.with_key_ttl(0.0);
        assert_eq!(forever.job_by_key("k").await.unwrap().unwrap().id, "c");
        forever.close().await;
    })
    .await;
}

#[tokio::test]
async fn meshes_list_in_creation_order_and_delete_refuses_while_used() {
    on_both("meshes_list_and_delete", |url| async move {
        let store = Store::open(&url).await.unwrap();
        let mesh = |id: &str, hash: &str| MeshRow {
            id: id.into(),
            created_at: String::new(),
            format: "off".into(),
            file_hash: hash.into(),
            file_size: 10,
            content_hash: "c".into(),
            vertices: 4,
            faces: 4,
            report: "{}".into(),
            owner: (id == "m2").then(|| "alice".to_string()),
        };
        for (id, h) in [("m1", "h1"), ("m2", "h1"), ("m3", "h3")] {
            let row = store.insert_mesh(&mesh(id, h)).await.unwrap();
            assert_eq!(row.id, id);
            assert_eq!(row.vertices, 4);
            assert!(row.created_at.ends_with('Z'));
            // Distinct creation times keep the order unambiguous.
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        // Scoped to an owner: only that owner's rows, and their count.
        let (mine, total) = store.list_meshes(Some("alice"), 10, 0).await.unwrap();
        assert_eq!(total, 1);
        assert_eq!(mine[0].id, "m2");
        assert_eq!(mine[0].owner.as_deref(), Some("alice"));
        assert_eq!(store.list_meshes(Some("bob"), 10, 0).await.unwrap().1, 0);
        let (page, total) = store.list_meshes(None, 2, 1).await.unwrap();
        assert_eq!(total, 3);
        assert_eq!(
            page.iter().map(|m| m.id.as_str()).collect::<Vec<_>>(),
            ["m2", "m3"]
        );
        store
            .insert_job(&NewJob::new("j", "m3", "m1", "{}", "h", None))
            .await
            .unwrap();
        assert_eq!(store.delete_mesh("m3").await.unwrap(), Err(()));
        // m1 is in use as the target; m2 shares its file with m1, so the file stays.
        assert_eq!(store.delete_mesh("m2").await.unwrap(), Ok(Some(None)));
        assert_eq!(store.delete_mesh("m2").await.unwrap(), Ok(None));
        store.cancel_enqueued("j").await.unwrap();
        assert_eq!(
            store.delete_mesh("m1").await.unwrap(),
            Ok(Some(Some("h1".to_string())))
        );
        assert!(store.get_mesh("m1").await.unwrap().is_none());
        store.close().await;
    })
    .await;
}

/// Models: a job names one; it cannot be deleted while the job is unfinished; a job naming a
/// missing model is not inserted; the file is reported unreferenced with its last row.
#[tokio::test]
async fn models_in_use_are_kept_and_missing_models_are_not_named() {
    on_both("models_in_use", |url| async move {
        let store = open_with_meshes(&url).await;
        let model = |id: &str, hash: &str| ModelRow {
            id: id.into(),
            created_at: String::new(),
            file_hash: hash.into(),
            file_size: 10,
            k: 20,
            p: 10,
            summary: "{}".into(),
            owner: Some(id.to_string()),
        };
        for (id, h) in [("a", "h1"), ("b", "h1")] {
            let row = store.insert_model(&model(id, h)).await.unwrap();
            assert_eq!((row.id.as_str(), row.k, row.p), (id, 20, 10));
            assert!(row.created_at.ends_with('Z'));
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let (page, total) = store.list_models(None, 10, 0).await.unwrap();
        assert_eq!(total, 2);
        assert_eq!(page[0].id, "a");
        let (page, total) = store.list_models(Some("b"), 10, 0).await.unwrap();
        assert_eq!((total, page[0].id.as_str()), (1, "b"));
        let named = NewJob {
            model_id: Some("a"),
            ..NewJob::new("j", "s", "t", "{}", "h", None)
        };
        let Inserted::New(j) = store.insert_job(&named).await.unwrap() else {
            panic!("job not inserted")
        };
        assert_eq!(j.model_id.as_deref(), Some("a"));
        let missing = NewJob {
            model_id: Some("zz"),
            ..NewJob::new("j2", "s", "t", "{}", "h", None)
        };
        assert!(matches!(
            store.insert_job(&missing).await.unwrap(),
            Inserted::ModelMissing
        ));
        assert!(store.get_job("j2").await.unwrap().is_none());
        assert_eq!(store.delete_model("a").await.unwrap(), Deleted::InUse);
        // Migration 0007: the database itself refuses it (bypassing delete_model's check).
        let raw = match &store {
            Store::Sqlite(s) => sqlx::query("DELETE FROM models WHERE id = ?")
                .bind("a")
                .execute(&s.pool)
                .await
                .map(|r| r.rows_affected()),
            Store::Postgres(p) => sqlx::query("DELETE FROM models WHERE id = $1")
                .bind("a")
                .execute(&p.pool)
                .await
                .map(|r| r.rows_affected()),
        };
        assert!(is_fk_violation(&raw.unwrap_err()));
        // b shares a's file: deleting it leaves the file referenced.
        assert_eq!(store.delete_model("b").await.unwrap(), Deleted::Done(None));
        assert_eq!(store.delete_model("b").await.unwrap(), Deleted::NotFound);
        store.cancel_enqueued("j").await.unwrap();
        assert_eq!(
            store.delete_model("a").await.unwrap(),
            Deleted::Done(Some("h1".into()))
        );
        assert!(store.get_model("a").await.unwrap().is_none());
        assert_eq!(
            store
                .get_job("j")
                .await
                .unwrap()
                .unwrap()
                .model_id
                .as_deref(),
            Some("a")
        );
        store.close().await;
    })
    .await;
}

/// A cancel requested while a job is processing is stored: read back by `cancel_requested`,
/// and honoured when its process stops before recording an outcome (SQLite: at the next
/// start-up; PostgreSQL: when the expired lease is reaped), the job then `canceled` by the API.
#[tokio::test]
async fn cancel_requests_are_kept_and_honoured_after_a_crash() {
    on_both("cancel_requests_kept", |url| async move {
        let store = open_with_meshes(&url).await;
        for id in ["c", "d"] {
            store
                .insert_job(&NewJob::new(id, "s", "t", "{}", "h", None))
                .await
                .unwrap();
        }
        let q = queue(&store, 0.3, 3);
        assert!(
            !store.request_cancel("c").await.unwrap(),
            "not processing yet"
        );
        let c = q.claim().await.unwrap().unwrap();
        assert_eq!(c.id, "c");
        assert!(!store.cancel_requested("c").await.unwrap());
        assert!(store.request_cancel("c").await.unwrap());
        assert!(store.cancel_requested("c").await.unwrap());
        assert!(!store.cancel_requested("d").await.unwrap());
        let store = match store {
            Store::Sqlite(s) => {
                s.pool.close().await;
                let Store::Sqlite(s) = Store::open(&url).await.unwrap() else {
                    unreachable!()
                };
                assert_eq!(s.requeue_processing(3).await.unwrap(), (0, 0, 1));
                Store::Sqlite(s)
            }
            pg => {
                tokio::time::sleep(Duration::from_millis(400)).await;
                pg
            }
        };
        // The next claim is the other job: the canceled one is not run again.
        let next = queue(&store, 10.0, 3).claim().await.unwrap().unwrap();
        assert_eq!(next.id, "d");
        let c = store.get_job("c").await.unwrap().unwrap();
        assert_eq!(c.status, JobStatus::Canceled);
        assert_eq!(c.canceled_by, Some(CanceledBy::Api));
        assert_eq!(c.error_code.as_deref(), Some("canceled"));
        store.close().await;
    })
    .await;
}

/// API keys: stored by hash, found by hash, listed, revoked once; jobs are listed per owner.
#[tokio::test]
async fn keys_are_found_by_hash_and_revoked_and_jobs_listed_per_owner() {
    on_both("keys_and_owners", |url| async move {
        let store = open_with_meshes(&url).await;
        let a = store
            .insert_key("ka", "alice", "hash-a", false)
            .await
            .unwrap();
        assert_eq!((a.name.as_str(), a.admin), ("alice", false));
        assert!(a.revoked_at.is_none() && a.created_at.ends_with('Z'));
        store
            .insert_key("kb", "root", "hash-b", true)
            .await
            .unwrap();
        assert!(
            store
                .insert_key("kc", "dup", "hash-a", false)
                .await
                .is_err()
        );
        let found = store.key_by_hash("hash-b").await.unwrap().unwrap();
        assert_eq!((found.id.as_str(), found.admin), ("kb", true));
        assert!(store.key_by_hash("nope").await.unwrap().is_none());
        assert!(store.revoke_key("ka").await.unwrap());
        assert!(!store.revoke_key("ka").await.unwrap());
        assert!(!store.revoke_key("zz").await.unwrap());
        let keys = store.list_keys().await.unwrap();
        assert_eq!(keys.len(), 2);
        let ka = keys.iter().find(|k| k.id == "ka").unwrap();
        assert!(ka.revoked_at.as_deref().is_some_and(|t| t.ends_with('Z')));
        for (id, owner) in [("j1", Some("ka")), ("j2", Some("kb")), ("j3", None)] {
            let j = NewJob {
                owner,
                ..NewJob::new(id, "s", "t", "{}", "h", None)
            };
            store.insert_job(&j).await.unwrap();
        }
        let (rows, total) = store.list_jobs(Some("ka"), None, 10, 0).await.unwrap();
        assert_eq!((total, rows[0].id.as_str()), (1, "j1"));
        assert_eq!(rows[0].owner.as_deref(), Some("ka"));
        let (_, total) = store
            .list_jobs(Some("kb"), Some(JobStatus::Enqueued), 10, 0)
            .await
            .unwrap();
        assert_eq!(total, 1);
        assert_eq!(store.list_jobs(None, None, 10, 0).await.unwrap().1, 3);
        store.close().await;
    })
    .await;
}

/// PostgreSQL leases: progress and cancel requests travel through heartbeats, a graceful hand-back
/// re-enqueues, expired leases re-enqueue until `max_attempts`, then fail with
/// `too_many_attempts`; a canceled job whose worker died is recorded canceled.
#[tokio::test]
async fn leases_carry_progress_and_cancel_and_expire_into_retries_then_failure() {
    let Some(db) = TestDb::create("leases_expire") else {
        return;
    };
    let store = open_with_meshes(&db.url).await;
    let Store::Postgres(pg) = &store else {
        unreachable!()
    };
    for id in ["a", "b"] {
        store
            .insert_job(&NewJob::new(id, "s", "t", "{}", "h", None))
            .await
            .unwrap();
    }
    let w1 = queue(&store, 0.3, 2);
    let w2 = queue(&store, 0.3, 2);
    assert_ne!(w1.worker, w2.worker);
    // Two claimers take different jobs.
    let (a, b) = (
        w1.claim().await.unwrap().unwrap(),
        w2.claim().await.unwrap().unwrap(),
    );
    assert_eq!((a.id.as_str(), b.id.as_str()), ("a", "b"));
    assert!(w1.claim().await.unwrap().is_none());
    // Progress reaches the row; a cancel request reaches the heartbeat.
    let beat = w1
        .heartbeat("a", Some((crate::pipeline::Stage::Flow, 0.25)))
        .await
        .unwrap();
    assert_eq!(
        beat,
        Beat::Held {
            cancel_requested: false
        }
    );
    let row = store.get_job("a").await.unwrap().unwrap();
    assert_eq!(row.stage.as_deref(), Some("flow"));
    assert_eq!(row.progress, Some(0.25));
    assert!(pg.request_cancel("a").await.unwrap());
    assert_eq!(
        w1.heartbeat("a", None).await.unwrap(),
        Beat::Held {
            cancel_requested: true
        }
    );
    assert_eq!(
        w2.heartbeat("a", None).await.unwrap(),
        Beat::Lost,
        "not w2's lease"
    );
    // Graceful hand-back of b: enqueued again, attempts kept.
    assert!(w2.hand_back("b").await.unwrap());
    let b = store.get_job("b").await.unwrap().unwrap();
    assert_eq!((b.status, b.attempts), (JobStatus::Enqueued, 1));
    let stats = pg.queue_stats().await.unwrap();
    assert_eq!(stats.running_by_worker, vec![(w1.worker.clone(), 1)]);
    assert!(stats.oldest_enqueued_s >= 0.0);
    // w1 "dies" holding a (cancel requested); w2 claims b (attempt 2), and dies too.
    assert_eq!(w2.claim().await.unwrap().unwrap().id, "b");
    tokio::time::sleep(Duration::from_millis(400)).await;
    let reaped = pg.reap_expired(2).await.unwrap();
    assert_eq!(
        reaped,
        Reaped {
            requeued: 0,
            failed: 1,
            canceled: 1
        }
    );
    let a = store.get_job("a").await.unwrap().unwrap();
    assert_eq!(a.status, JobStatus::Canceled);
    assert_eq!(a.canceled_by, Some(CanceledBy::Api));
    let b = store.get_job("b").await.unwrap().unwrap();
    assert_eq!(b.status, JobStatus::Failed);
    assert_eq!(b.error_code.as_deref(), Some("too_many_attempts"));
    assert!(b.finished_at.is_some() && b.stage.is_none());
    // A job that expires below the bound goes back to the queue.
    store
        .insert_job(&NewJob::new("c", "s", "t", "{}", "h", None))
        .await
        .unwrap();
    assert_eq!(w1.claim().await.unwrap().unwrap().id, "c");
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert_eq!(
        pg.reap_expired(2).await.unwrap(),
        Reaped {
            requeued: 1,
            failed: 0,
            canceled: 0
        }
    );
    let c = store.get_job("c").await.unwrap().unwrap();
    assert_eq!((c.status, c.started_at), (JobStatus::Enqueued, None));
    let QueueStats {
        oldest_enqueued_s,
        running_by_worker,
        lease_expiries,
    } = pg.queue_stats().await.unwrap();
    // c was enqueued about 0.4 s ago (it waited through its expired lease).
    assert!(
        (0.35..30.0).contains(&oldest_enqueued_s),
        "{oldest_enqueued_s}"
    );
    assert!(running_by_worker.is_empty());
    assert_eq!(lease_expiries, 3);
    store.close().await;
}

/// Foreign keys of migration 0006: a job naming a missing mesh is not inserted
/// (`MeshMissing`), the database itself refuses to delete a mesh an unfinished job holds (even
/// bypassing `delete_mesh`'s check), and a finished job holds none (its ids stay readable).
#[tokio::test]
async fn jobs_hold_their_meshes_by_foreign_key_until_they_finish() {
    on_both("job_mesh_keys", |url| async move {
        let store = open_with_meshes(&url).await;
        let r = store
            .insert_job(&NewJob::new("x", "s", "gone", "{}", "h", None))
            .await
            .unwrap();
        assert!(matches!(r, Inserted::MeshMissing));
        assert!(store.get_job("x").await.unwrap().is_none());
        store
            .insert_job(&NewJob::new("j", "s", "t", "{}", "h", None))
            .await
            .unwrap();
        let raw_delete = |id: &'static str| {
            let store = store.clone();
            async move {
                match &store {
                    Store::Sqlite(s) => sqlx::query("DELETE FROM meshes WHERE id = ?")
                        .bind(id)
                        .execute(&s.pool)
                        .await
                        .map(|r| r.rows_affected()),
                    Store::Postgres(p) => sqlx::query("DELETE FROM meshes WHERE id = $1")
                        .bind(id)
                        .execute(&p.pool)
                        .await
                        .map(|r| r.rows_affected()),
                }
            }
        };
        let e = raw_delete("t").await.unwrap_err();
        assert!(is_fk_violation(&e), "{e}");
        assert_eq!(store.delete_mesh("t").await.unwrap(), Err(()));
        // Claimed (processing): still held.
        let q = queue(&store, 0.3, 3);
        let j = q.claim().await.unwrap().unwrap();
        assert!(is_fk_violation(&raw_delete("s").await.unwrap_err()));
        q.fail(&j.id, JobStatus::Failed, Code::Internal, "x", None)
            .await
            .unwrap();
        assert_eq!(raw_delete("t").await.unwrap(), 1);
        let j = store.get_job("j").await.unwrap().unwrap();
        assert_eq!((j.source_id.as_str(), j.target_id.as_str()), ("s", "t"));
        store.close().await;
    })
    .await;
}

/// Quotas read `usage` per owner (`None` is the `--auth off` owner); retention deletes the
/// jobs finished before the cutoff and reports the result hashes no other job refers to; the
/// orphan sweep's reference sets hold every row's content addresses.
#[tokio::test]
async fn usage_is_per_owner_and_retention_prunes_finished_jobs() {
    on_both("usage_and_retention", |url| async move {
        let store = Store::open(&url).await.unwrap();
        store
            .insert_mesh(&mesh_row("a1", Some("alice"), 100))
            .await
            .unwrap();
        store
            .insert_mesh(&mesh_row("a2", Some("alice"), 50))
            .await
            .unwrap();
        store.insert_mesh(&mesh_row("n1", None, 7)).await.unwrap();
        for (id, owner) in [("j1", Some("alice")), ("j2", Some("alice")), ("j3", None)] {
            store
                .insert_job(&NewJob {
                    owner,
                    ..NewJob::new(
                        id,
                        if owner.is_some() { "a1" } else { "n1" },
                        "a2",
                        "{}",
                        "h",
                        None,
                    )
                })
                .await
                .unwrap();
        }
        let u = store.usage(Some("alice")).await.unwrap();
        assert_eq!(
            u,
            Usage {
                bytes: 150,
                meshes: 2,
                jobs_in_flight: 2
            }
        );
        let u = store.usage(None).await.unwrap();
        assert_eq!((u.bytes, u.meshes, u.jobs_in_flight), (7, 1, 1));
        assert_eq!(store.usage(Some("bob")).await.unwrap(), Usage::default());
        // j1 and j2 succeed with the same result, j3 is canceled.
        let q = queue(&store, 0.3, 3);
        for _ in 0..3 {
            let j = q.claim().await.unwrap().unwrap();
            if j.id == "j3" {
                q.fail(&j.id, JobStatus::Canceled, Code::Canceled, "x", None)
                    .await
                    .unwrap();
            } else {
                q.succeed(&j.id, "r1", 30).await.unwrap();
            }
        }
        let u = store.usage(Some("alice")).await.unwrap();
        assert_eq!((u.bytes, u.jobs_in_flight), (150 + 60, 0));
        let refs = store.referenced_blobs().await.unwrap();
        assert!(refs.results.contains("r1") && refs.mesh_files.contains("h-a1"));
        assert!(refs.mesh_contents.contains("c-n1") && refs.model_files.is_empty());
        // Nothing finished an hour ago.
        assert_eq!(store.prune_finished(3600.0).await.unwrap(), (0, vec![]));
        tokio::time::sleep(Duration::from_millis(300)).await;
        let (n, unreferenced) = store.prune_finished(0.1).await.unwrap();
        assert_eq!(n, 3);
        assert_eq!(unreferenced, vec!["r1".to_string()]);
        assert!(store.get_job("j1").await.unwrap().is_none());
        assert!(
            store.get_mesh("a1").await.unwrap().is_some(),
            "meshes are kept"
        );
        assert!(store.referenced_blobs().await.unwrap().results.is_empty());
        store.close().await;
    })
    .await;
}
