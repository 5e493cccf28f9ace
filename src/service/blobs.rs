//! The blob store: meshes, results and eigenbases under content-addressed keys, shared by every
//! process of a deployment (the `object_store` crate).
//!
//! `--blob-store` selects it: absent, the data directory itself (today's layout: keys are the
//! paths of [`super::files`], `meshes/<blake3>`, `models/<blake3>`, `results/<blake3>.json`,
//! `bases/v2/<key>.bin`); `file:///DIR` another directory with that layout; `s3://BUCKET[/PREFIX]` an S3 bucket, or any
//! S3-compatible server, configured by the usual `AWS_*` variables (`AWS_ACCESS_KEY_ID`,
//! `AWS_SECRET_ACCESS_KEY`, `AWS_REGION`, `AWS_SESSION_TOKEN`, `AWS_ENDPOINT_URL` for another
//! server; an `http://` endpoint is allowed without `AWS_ALLOW_HTTP`).
//!
//! Keys are content addresses, so a put of a key that exists writes the same bytes and every
//! object is immutable; callers write an object before the database row that refers to it.
//! On a directory, writes go through [`Files`] (a temporary file, fsync, rename) so that a crash
//! leaves no half-written object; reads and deletes through `object_store`'s `LocalFileSystem`.
//! On S3 a put is atomic by itself (a multipart upload appears whole at its completion).

use super::files::Files;
use bytes::Bytes;
use object_store::aws::{AmazonS3Builder, AmazonS3ConfigKey};
use object_store::local::LocalFileSystem;
use object_store::path::Path as Key;
use object_store::prefix::PrefixStore;
use object_store::{ObjectStore, ObjectStoreExt, PutPayload, WriteMultipart};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Parts of a multipart upload to S3 (and the size above which an upload is multipart). S3's
/// minimum part size is 5 MiB.
pub const PART_BYTES: usize = 16 << 20;

/// Errors of the blob store, naming the key or the URL.
#[derive(Debug, thiserror::Error)]
pub enum BlobError {
    #[error("blob store URL {url:?}: {why}")]
    Url { url: String, why: String },
    #[error("blob store {store}: {key}: {source}")]
    Store {
        store: String,
        key: String,
        #[source]
        source: object_store::Error,
    },
    #[error("blob store {store}: {key}: {source}")]
    Io {
        store: String,
        key: String,
        #[source]
        source: std::io::Error,
    },
    #[error("blob store {store}: the probe object read back different bytes")]
    Probe { store: String },
}

/// Which kind of store [`Blobs`] is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A directory on this machine (shared with other processes through the file system).
    Directory(PathBuf),
    /// An S3 bucket (or an S3-compatible server).
    S3 { bucket: String, prefix: String },
}

#[derive(Clone, Debug)]
pub struct Blobs {
    store: Arc<dyn ObjectStore>,
    /// The directory's atomic writer when the store is a directory.
    dir: Option<Files>,
    kind: Kind,
    /// For messages: the URL, or the directory.
    name: String,
}

/// Key of an uploaded mesh file.
pub fn mesh_key(file_hash: &str) -> String {
    format!("meshes/{}", super::files::safe(file_hash))
}

/// Key of an uploaded model file (`crate::learn::model`).
pub fn model_key(file_hash: &str) -> String {
    format!("models/{}", super::files::safe(file_hash))
}

/// Key of a result JSON.
pub fn result_key(hash: &str) -> String {
    format!("results/{}.json", super::files::safe(hash))
}

/// Key of a persisted eigenbasis (`name`: mesh hash, k, operator).
pub fn basis_key(name: &str) -> String {
    format!("{}/{}.bin", super::files::BASES, super::files::safe(name))
}

impl Blobs {
    /// The store of `url` (see the module doc); `data_dir` is the default directory store. S3
    /// settings come from the process's `AWS_*` variables.
    pub fn open(url: Option<&str>, data_dir: &Files) -> Result<Blobs, BlobError> {
        Blobs::open_with_env(url, data_dir, std::env::vars())
    }

    /// [`Blobs::open`] with the `AWS_*` settings taken from `env` (name, value) instead.
    pub fn open_with_env(
        url: Option<&str>,
        data_dir: &Files,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Blobs, BlobError> {
        let bad = |why: &str| BlobError::Url {
            url: url.unwrap_or_default().to_string(),
            why: why.to_string(),
        };
        let url = match url.map(str::trim) {
            None | Some("") => return Blobs::directory(data_dir.clone()),
            Some(u) => u,
        };
        if let Some(path) = url.strip_prefix("file://") {
            if !path.starts_with('/') {
                return Err(bad("a file:// URL needs an absolute path (file:///DIR)"));
            }
            let files = Files::open(Path::new(path)).map_err(|e| BlobError::Io {
                store: url.to_string(),
                key: String::new(),
                source: e,
            })?;
            return Blobs::directory(files);
        }
        let Some(rest) = url.strip_prefix("s3://") else {
            return Err(bad(
                "expected s3://BUCKET[/PREFIX] or file:///DIR (or no --blob-store: the data directory)",
            ));
        };
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        let prefix = prefix.trim_matches('/').to_string();
        if bucket.is_empty() {
            return Err(bad("no bucket name"));
        }
        // TLS of the S3 client (reqwest on rustls): ring, installed once per process. (rustls
        // deprecates it for lacking post-quantum key exchange; aws-lc-rs has it but builds a
        // large C library.)
        #[allow(deprecated)]
        let _ = rustls::crypto::ring::default_provider().install_default();
        let mut builder = AmazonS3Builder::new();
        for (name, value) in env {
            if name.starts_with("AWS_")
                && let Ok(key) = name.to_ascii_lowercase().parse::<AmazonS3ConfigKey>()
            {
                builder = builder.with_config(key, value);
            }
        }
        let mut builder = builder.with_bucket_name(bucket);
        if builder
            .get_config_value(&AmazonS3ConfigKey::Endpoint)
            .is_some_and(|e| e.starts_with("http://"))
        {
            builder = builder.with_allow_http(true);
        }
        let s3 = builder.build().map_err(|e| bad(&e.to_string()))?;
        let store: Arc<dyn ObjectStore> = if prefix.is_empty() {
            Arc::new(s3)
        } else {
            Arc::new(PrefixStore::new(s3, prefix.as_str()))
        };
        Ok(Blobs {
            store,
            dir: None,
            kind: Kind::S3 {
                bucket: bucket.to_string(),
                prefix,
            },
            name: url.to_string(),
        })
    }

    fn directory(files: Files) -> Result<Blobs, BlobError> {
        let root = files.root().to_path_buf();
        let name = root.display().to_string();
        let local = LocalFileSystem::new_with_prefix(&root).map_err(|source| BlobError::Store {
            store: name.clone(),
            key: String::new(),
            source,
        })?;
        Ok(Blobs {
            store: Arc::new(local),
            dir: Some(files),
            kind: Kind::Directory(root),
            name,
        })
    }

    pub fn kind(&self) -> &Kind {
        &self.kind
    }

    /// The directory's [`Files`] when the store is a directory (its lock files serve the
    /// eigenbasis cache across processes).
    pub fn directory_files(&self) -> Option<&Files> {
        self.dir.as_ref()
    }

    /// The URL or directory, for logs and messages.
    pub fn name(&self) -> &str {
        &self.name
    }

    fn store_err(&self, key: &str, source: object_store::Error) -> BlobError {
        BlobError::Store {
            store: self.name.clone(),
            key: key.to_string(),
            source,
        }
    }

    fn io_err(&self, key: &str, source: std::io::Error) -> BlobError {
        BlobError::Io {
            store: self.name.clone(),
            key: key.to_string(),
            source,
        }
    }

    fn key(&self, key: &str) -> Result<Key, BlobError> {
        Key::parse(key).map_err(|e| self.store_err(key, e.into()))
    }

    /// Write `bytes` under `key` (whole or not at all).
    pub async fn put(&self, key: &str, bytes: Bytes) -> Result<(), BlobError> {
        if let Some(files) = &self.dir {
            let (files, dst) = (files.clone(), files.root().join(key));
            return tokio::task::spawn_blocking(move || files.write_atomic(&dst, &bytes))
                .await
                .map_err(|e| self.io_err(key, std::io::Error::other(e)))?
                .map_err(|e| self.io_err(key, e));
        }
        let k = self.key(key)?;
        self.store
            .put(&k, PutPayload::from_bytes(bytes))
            .await
            .map(|_| ())
            .map_err(|e| self.store_err(key, e))
    }

    /// Move the finished file `tmp` (of the data directory's `tmp/`) to `key`: renamed into a
    /// directory store, uploaded to S3 (in [`PART_BYTES`] parts when larger) and removed.
    pub async fn put_file(&self, key: &str, tmp: &Path) -> Result<(), BlobError> {
        if let Some(files) = &self.dir {
            let (files, tmp, dst) = (files.clone(), tmp.to_path_buf(), files.root().join(key));
            return tokio::task::spawn_blocking(move || files.commit_from(&tmp, &dst))
                .await
                .map_err(|e| self.io_err(key, std::io::Error::other(e)))?
                .map_err(|e| self.io_err(key, e));
        }
        let k = self.key(key)?;
        let size = tokio::fs::metadata(tmp)
            .await
            .map_err(|e| self.io_err(key, e))?
            .len();
        if size <= PART_BYTES as u64 {
            let bytes = tokio::fs::read(tmp)
                .await
                .map_err(|e| self.io_err(key, e))?;
            self.put(key, Bytes::from(bytes)).await?;
        } else {
            use tokio::io::AsyncReadExt;
            let upload = self
                .store
                .put_multipart(&k)
                .await
                .map_err(|e| self.store_err(key, e))?;
            let mut w = WriteMultipart::new_with_chunk_size(upload, PART_BYTES);
            let mut f = tokio::fs::File::open(tmp)
                .await
                .map_err(|e| self.io_err(key, e))?;
            let mut buf = vec![0u8; 1 << 20];
            loop {
                let n = match f.read(&mut buf).await {
                    Ok(n) => n,
                    Err(e) => {
                        let _ = w.abort().await;
                        return Err(self.io_err(key, e));
                    }
                };
                if n == 0 {
                    break;
                }
                if let Err(e) = w.wait_for_capacity(4).await {
                    return Err(self.store_err(key, e));
                }
                w.write(&buf[..n]);
            }
            w.finish().await.map_err(|e| self.store_err(key, e))?;
        }
        let _ = tokio::fs::remove_file(tmp).await;
        Ok(())
    }

    /// The object of `key`, `None` when there is none.
    pub async fn get(&self, key: &str) -> Result<Option<Bytes>, BlobError> {
        let k = self.key(key)?;
        let got = match self.store.get(&k).await {
            Ok(g) => g,
            Err(object_store::Error::NotFound { .. }) => return Ok(None),
            Err(e) => return Err(self.store_err(key, e)),
        };
        match got.bytes().await {
            Ok(b) => Ok(Some(b)),
            // Deleted between the request and the read.
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(self.store_err(key, e)),
        }
    }

    /// Every object under `prefix`: (key, size, last modification).
    pub async fn list(
        &self,
        prefix: &str,
    ) -> Result<Vec<(String, u64, std::time::SystemTime)>, BlobError> {
        use futures_util::TryStreamExt;
        let p = self.key(prefix)?;
        let metas: Vec<object_store::ObjectMeta> = self
            .store
            .list(Some(&p))
            .try_collect()
            .await
            .map_err(|e| self.store_err(prefix, e))?;
        Ok(metas
            .into_iter()
            .map(|m| {
                (
                    m.location.to_string(),
                    m.size,
                    std::time::SystemTime::from(m.last_modified),
                )
            })
            .collect())
    }

    /// When `key` was last written, `None` when it does not exist.
    pub async fn modified(&self, key: &str) -> Result<Option<std::time::SystemTime>, BlobError> {
        let k = self.key(key)?;
        match self.store.head(&k).await {
            Ok(m) => Ok(Some(std::time::SystemTime::from(m.last_modified))),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(self.store_err(key, e)),
        }
    }

    /// Remove `key` (no error when it is absent).
    pub async fn delete(&self, key: &str) -> Result<(), BlobError> {
        let k = self.key(key)?;
        match self.store.delete(&k).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(self.store_err(key, e)),
        }
    }

    /// Readiness: an object written, read back and deleted (`probe/<random>`; on a directory
    /// store, in its `tmp/`).
    pub async fn probe(&self) -> Result<(), BlobError> {
        let id = uuid::Uuid::new_v4().simple().to_string();
        let key = match &self.dir {
            Some(_) => format!("tmp/probe-{id}"),
            None => format!("probe/{id}"),
        };
        self.put(&key, Bytes::from_static(b"probe")).await?;
        let back = self.get(&key).await;
        let _ = self.delete(&key).await;
        match back? {
            Some(b) if b.as_ref() == b"probe" => Ok(()),
            _ => Err(BlobError::Probe {
                store: self.name.clone(),
            }),
        }
    }

    /// [`Blobs::get`] from a thread outside the runtime (a job's rayon thread).
    pub fn get_blocking(
        &self,
        rt: &tokio::runtime::Handle,
        key: &str,
    ) -> Result<Option<Bytes>, BlobError> {
        rt.block_on(self.get(key))
    }

    /// [`Blobs::put`] from a thread outside the runtime.
    pub fn put_blocking(
        &self,
        rt: &tokio::runtime::Handle,
        key: &str,
        bytes: Bytes,
    ) -> Result<(), BlobError> {
        rt.block_on(self.put(key, bytes))
    }

    /// [`Blobs::delete`] from a thread outside the runtime.
    pub fn delete_blocking(&self, rt: &tokio::runtime::Handle, key: &str) -> Result<(), BlobError> {
        rt.block_on(self.delete(key))
    }
}

pub mod s3test;
#[cfg(test)]
mod tests;
