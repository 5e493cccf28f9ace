use super::s3test::S3Server;
use super::*;

async fn exercise(blobs: &Blobs, scratch: &Path) {
    // Absent keys read as None and delete without error.
    assert_eq!(blobs.get("results/none.json").await.unwrap(), None);
    blobs.delete("results/none.json").await.unwrap();
    // put / get; a second put of the same content address is harmless.
    let bytes = Bytes::from_static(b"{\"a\":1}");
    let key = result_key(&super::super::files::hash_bytes(&bytes));
    blobs.put(&key, bytes.clone()).await.unwrap();
    blobs.put(&key, bytes.clone()).await.unwrap();
    assert_eq!(blobs.get(&key).await.unwrap(), Some(bytes));
    // put_file of a file larger than one part (a multipart upload on S3), with a pattern that
    // a misplaced part would break.
    let big: Vec<u8> = (0..PART_BYTES + 3 * (1 << 20) + 17)
        .map(|i| (i % 251) as u8)
        .collect();
    let tmp = scratch.join("upload.tmp");
    std::fs::write(&tmp, &big).unwrap();
    let mkey = mesh_key(&super::super::files::hash_bytes(&big));
    blobs.put_file(&mkey, &tmp).await.unwrap();
    assert!(!tmp.exists(), "the temporary file is consumed");
    assert_eq!(blobs.get(&mkey).await.unwrap().unwrap().as_ref(), &big[..]);
    // A small file is one put.
    std::fs::write(&tmp, b"OFF small").unwrap();
    blobs.put_file(&mesh_key("small"), &tmp).await.unwrap();
    assert_eq!(
        blobs
            .get(&mesh_key("small"))
            .await
            .unwrap()
            .unwrap()
            .as_ref(),
        b"OFF small"
    );
    blobs.delete(&mkey).await.unwrap();
    assert_eq!(blobs.get(&mkey).await.unwrap(), None);
    blobs.probe().await.unwrap();
}

#[tokio::test]
async fn directory_store_keeps_the_data_directory_layout() {
    let dir = tempfile::tempdir().unwrap();
    let files = Files::open(dir.path()).unwrap();
    let blobs = Blobs::open(None, &files).unwrap();
    assert_eq!(blobs.kind(), &Kind::Directory(dir.path().to_path_buf()));
    let scratch = tempfile::tempdir().unwrap();
    exercise(&blobs, scratch.path()).await;
    // Keys are the paths of `Files`: today's data directory is read as it is.
    std::fs::write(files.mesh_path("abc"), b"old upload").unwrap();
    assert_eq!(
        blobs.get(&mesh_key("abc")).await.unwrap().unwrap().as_ref(),
        b"old upload"
    );
    blobs
        .put(&basis_key("k1"), Bytes::from_static(b"basis"))
        .await
        .unwrap();
    assert_eq!(std::fs::read(files.basis_path("k1")).unwrap(), b"basis");
    // No temporary files are left behind (the probe's included).
    assert_eq!(
        std::fs::read_dir(dir.path().join("tmp")).unwrap().count(),
        0
    );
    // Another directory by URL; relative and unknown URLs are refused, naming the URL.
    let other = tempfile::tempdir().unwrap();
    let url = format!("file://{}", other.path().display());
    let b2 = Blobs::open(Some(&url), &files).unwrap();
    exercise(&b2, scratch.path()).await;
    assert!(other.path().join("meshes").join("small").exists());
    for bad in ["file://rel/dir", "gs://bucket", "s3://", "/srv/blobs"] {
        let e = Blobs::open(Some(bad), &files).unwrap_err().to_string();
        assert!(e.contains(bad), "{e}");
    }
}

#[tokio::test]
async fn s3_store_against_an_s3_protocol_server() {
    let Some(server) = S3Server::start("s3_store_against_an_s3_protocol_server", "fm-test") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let files = Files::open(dir.path()).unwrap();
    let blobs = Blobs::open_with_env(Some(&server.url("deploy/a")), &files, server.env()).unwrap();
    assert_eq!(
        blobs.kind(),
        &Kind::S3 {
            bucket: "fm-test".into(),
            prefix: "deploy/a".into()
        }
    );
    exercise(&blobs, dir.path()).await;
    // The objects are where the server keeps bucket/prefix/key.
    let on_server = server
        .root
        .join("fm-test")
        .join("deploy/a")
        .join(mesh_key("small"));
    assert_eq!(std::fs::read(on_server).unwrap(), b"OFF small");
    // Wrong credentials: the probe fails with the store's error, not a panic.
    let mut env = server.env();
    env[1].1 = "wrong".into();
    let bad = Blobs::open_with_env(Some(&server.url("")), &files, env).unwrap();
    let e = bad.probe().await.unwrap_err().to_string();
    assert!(e.contains("s3://fm-test"), "{e}");
}
