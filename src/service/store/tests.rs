//! The queue and idempotency facts, checked on both backends (PostgreSQL when
//! `FLOWMATCH_TEST_DATABASE_URL` is set, each test in its own database).

use super::testdb::TestDb;
use super::*;
use std::time::Duration;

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
        let store = Store::open(&url).await.unwrap();
        for i in 0..3 {
            let r = store
                .insert_job(&format!("j{i}"), "s", "t", "{}", "h", None)
                .await
                .unwrap();
            assert!(matches!(r, Inserted::New(_)));
        }
        // Idempotency: the same key returns the same job.
        let a = store
            .insert_job("k1", "s", "t", "{}", "h", Some("key"))
            .await
            .unwrap();
        let b = store
            .insert_job("k2", "s", "t", "{}", "h", Some("key"))
            .await
            .unwrap();
        match (a, b) {
            (Inserted::New(a), Inserted::Existing(b)) => assert_eq!(a.id, b.id),
            _ => panic!("idempotency key not honoured"),
        }
        let first = store.claim_next().await.unwrap().unwrap();
        assert_eq!(first.id, "j0");
        assert_eq!(first.status, JobStatus::Processing);
        assert!(first.started_at.is_some());
        let j1 = store.get_job("j1").await.unwrap().unwrap();
        assert_eq!(store.queue_position(j1.seq).await.unwrap(), 0);
        let j2 = store.get_job("j2").await.unwrap().unwrap();
        assert_eq!(store.queue_position(j2.seq).await.unwrap(), 1);
        // A "crash": reopen the database; the processing job is enqueued again, first in line.
        store.close().await;
        drop(store);
        let store = Store::open(&url).await.unwrap();
        assert_eq!(store.requeue_processing().await.unwrap(), 1);
        let again = store.claim_next().await.unwrap().unwrap();
        assert_eq!(again.id, "j0");
        assert_eq!(again.attempts, 2);
        store.finish_succeeded("j0", "abc", 3).await.unwrap();
        let done = store.get_job("j0").await.unwrap().unwrap();
        assert_eq!(done.status, JobStatus::Succeeded);
        assert!(done.duration_s.unwrap() >= 0.0);
        // RFC 3339 UTC with milliseconds on both backends.
        let t = done.finished_at.unwrap();
        assert_eq!(t.len(), "2026-01-01T00:00:00.000Z".len(), "{t}");
        assert!(t.ends_with('Z') && t.as_bytes()[10] == b'T' && t.as_bytes()[19] == b'.');
        // Finishing twice does not overwrite.
        store
            .finish_error("j0", JobStatus::Failed, Code::Internal, "x", None)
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
            .list_jobs(Some(JobStatus::Enqueued), 10, 0)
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
        let store = Store::open(&url).await.unwrap().with_key_ttl(0.3);
        let new_id = |r: Inserted| match r {
            Inserted::New(j) => Ok(j.id),
            Inserted::Existing(j) => Err(j.id),
        };
        let a = store
            .insert_job("a", "s", "t", "{}", "h", Some("k"))
            .await
            .unwrap();
        assert_eq!(new_id(a), Ok("a".to_string()));
        // Within the TTL: the same key finds job a.
        let b = store
            .insert_job("b", "s", "t", "{}", "h", Some("k"))
            .await
            .unwrap();
        assert_eq!(new_id(b), Err("a".to_string()));
        tokio::time::sleep(Duration::from_millis(400)).await;
        // Expired: not found, and the same key now makes a new job; job a keeps its data.
        assert!(store.job_by_key("k").await.unwrap().is_none());
        let c = store
            .insert_job("c", "s", "t", "{}", "other", Some("k"))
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
        };
        for (id, h) in [("m1", "h1"), ("m2", "h1"), ("m3", "h3")] {
            let row = store.insert_mesh(&mesh(id, h)).await.unwrap();
            assert_eq!(row.id, id);
            assert_eq!(row.vertices, 4);
            assert!(row.created_at.ends_with('Z'));
            // Distinct creation times keep the order unambiguous.
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let (page, total) = store.list_meshes(2, 1).await.unwrap();
        assert_eq!(total, 3);
        assert_eq!(
            page.iter().map(|m| m.id.as_str()).collect::<Vec<_>>(),
            ["m2", "m3"]
        );
        store
            .insert_job("j", "m3", "m1", "{}", "h", None)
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
