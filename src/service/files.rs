//! Content-addressed files in the data directory, written atomically.
//!
//! Layout: `meshes/<blake3>` (uploaded bytes), `models/<blake3>` (model files),
//! `results/<blake3>.json` (result JSON), `bases/v2/<key>.bin` (eigenbases, [`BASES`]), `tmp/`
//! (uploads in progress). Every write goes
//! to a file in `tmp/`, is fsynced, then renamed into place (and the directory fsynced), so a
//! reader never sees a half-written file and a crash leaves at most a stray temporary file
//! (removed at start-up).

use std::io::Write;
use std::path::{Path, PathBuf};

/// Directory of the persisted eigenbases. `v2`: the checksummed `Eigenbasis::to_bytes` codec
/// keyed by `Mesh::content_hash`; version 1 (files directly in `bases/`) is never read.
pub const BASES: &str = "bases/v2";

/// A temporary file untouched for this long belongs to no running write (an upload's file is
/// written continuously; a stalled upload is cut off after `--read-timeout-s`).
pub const STALE_TMP: std::time::Duration = std::time::Duration::from_secs(3600);

#[derive(Clone, Debug)]
pub struct Files {
    root: PathBuf,
}

impl Files {
    /// Create the directory layout under `root` and remove stale temporary files: those not
    /// modified for [`STALE_TMP`] (the directory may be shared with running processes, whose
    /// writes in progress are younger).
    pub fn open(root: &Path) -> std::io::Result<Files> {
        for d in ["meshes", "models", "results", BASES, "tmp"] {
            std::fs::create_dir_all(root.join(d))?;
        }
        for e in std::fs::read_dir(root.join("tmp"))?.flatten() {
            let age = e
                .metadata()
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok());
            if age.is_none_or(|a| a >= STALE_TMP) {
                let _ = std::fs::remove_file(e.path());
            }
        }
        Ok(Files {
            root: root.to_path_buf(),
        })
    }

    /// The directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// A fresh temporary path (not created).
    pub fn tmp_path(&self) -> PathBuf {
        self.root
            .join("tmp")
            .join(format!("{}.tmp", uuid::Uuid::new_v4().simple()))
    }

    pub fn mesh_path(&self, hash: &str) -> PathBuf {
        self.root.join("meshes").join(safe(hash))
    }

    pub fn result_path(&self, hash: &str) -> PathBuf {
        self.root
            .join("results")
            .join(format!("{}.json", safe(hash)))
    }

    pub fn basis_path(&self, name: &str) -> PathBuf {
        self.root.join(BASES).join(format!("{}.bin", safe(name)))
    }

    /// The lock file of basis `name` (see `cache`): held while one process computes it.
    pub fn basis_lock_path(&self, name: &str) -> PathBuf {
        self.root.join(BASES).join(format!("{}.lock", safe(name)))
    }

    /// Readiness: the directory can be written and read back (a probe file in `tmp/`).
    pub fn probe(&self) -> std::io::Result<()> {
        let p = self.tmp_path();
        std::fs::write(&p, b"probe")?;
        let back = std::fs::read(&p);
        let _ = std::fs::remove_file(&p);
        if back? == b"probe" {
            Ok(())
        } else {
            Err(std::io::Error::other(
                "the probe file read back different bytes",
            ))
        }
    }

    /// Move the finished temporary file `tmp` to `dst` atomically (fsync, rename, fsync dir).
    /// When `dst` already exists (same content address) the temporary file is dropped.
    pub fn commit(&self, tmp: &Path, dst: &Path) -> std::io::Result<()> {
        if dst.exists() {
            std::fs::remove_file(tmp)?;
            // Written again: its modification time says so (the orphan sweep and retention
            // keep recently written objects, whose rows may be on their way).
            if let Ok(f) = std::fs::File::options().write(true).open(dst) {
                let _ = f.set_modified(std::time::SystemTime::now());
            }
            return Ok(());
        }
        std::fs::File::open(tmp)?.sync_all()?;
        std::fs::rename(tmp, dst)?;
        if let Some(dir) = dst.parent()
            && let Ok(d) = std::fs::File::open(dir)
        {
            let _ = d.sync_all();
        }
        Ok(())
    }

    /// [`Files::commit`] of a temporary file `tmp` that may be on another file system (the data
    /// directory's `tmp/` when this directory is another blob store): copied into this
    /// directory's `tmp/` first when it cannot be renamed.
    pub fn commit_from(&self, tmp: &Path, dst: &Path) -> std::io::Result<()> {
        match self.commit(tmp, dst) {
            Err(e) if e.kind() == std::io::ErrorKind::CrossesDevices => {
                let local = self.tmp_path();
                std::fs::copy(tmp, &local)?;
                std::fs::remove_file(tmp)?;
                self.commit(&local, dst)
            }
            r => r,
        }
    }

    /// Write `bytes` to `dst` atomically.
    pub fn write_atomic(&self, dst: &Path, bytes: &[u8]) -> std::io::Result<()> {
        let tmp = self.tmp_path();
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        drop(f);
        self.commit(&tmp, dst)
    }
}

/// An exclusive lock on a data directory (`flowmatch.lock` in it, holding the holder's process
/// id), held while the value lives; the operating system releases it when the process ends,
/// however it ends.
#[derive(Debug)]
pub struct DirLock {
    _file: std::fs::File,
}

/// Name of the lock file in the data directory.
pub const LOCK_FILE: &str = "flowmatch.lock";

/// Take the exclusive lock of `root` (created if needed); `Err` names the holder when another
/// process has it.
pub fn lock_exclusive(root: &Path) -> Result<DirLock, String> {
    let path = root.join(LOCK_FILE);
    let io = |e: std::io::Error| format!("{}: {e}", path.display());
    std::fs::create_dir_all(root).map_err(io)?;
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io)?;
    match f.try_lock() {
        Ok(()) => {
            f.set_len(0).map_err(io)?;
            writeln!(f, "{}", std::process::id()).map_err(io)?;
            f.sync_all().map_err(io)?;
            Ok(DirLock { _file: f })
        }
        Err(std::fs::TryLockError::WouldBlock) => {
            let holder = std::fs::read_to_string(&path)
                .ok()
                .map(|t| t.trim().to_string())
                .filter(|t| !t.is_empty())
                .unwrap_or_else(|| "unknown".into());
            Err(format!(
                "data directory {} is in use by another flowmatch serve (process {holder}, \
                 lock {}); stop it, or give this one another --data-dir",
                root.display(),
                path.display()
            ))
        }
        Err(std::fs::TryLockError::Error(e)) => Err(io(e)),
    }
}

/// Keep only characters that are safe in a file name (hashes and keys are already hex/ascii).
pub(crate) fn safe(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect::<String>()
        .trim_start_matches('.')
        .to_string()
}

/// Blake3 hex digest of `bytes`.
pub fn hash_bytes(bytes: &[u8]) -> String {
    blake3::hash(bytes).to_hex().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_is_content_addressed_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let files = Files::open(dir.path()).unwrap();
        let bytes = b"{\"a\":1}";
        let h = hash_bytes(bytes);
        let p = files.result_path(&h);
        files.write_atomic(&p, bytes).unwrap();
        files.write_atomic(&p, bytes).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), bytes);
        assert_eq!(
            std::fs::read_dir(dir.path().join("tmp")).unwrap().count(),
            0
        );
        // Path components cannot escape the directory.
        assert!(
            files
                .mesh_path("../../etc/passwd")
                .starts_with(dir.path().join("meshes"))
        );
        // A stray temporary file is removed at the next open once it is stale; a fresh one may
        // be another process's write in progress and is kept.
        let fresh = files.tmp_path();
        std::fs::write(&fresh, b"partial").unwrap();
        let stale = files.tmp_path();
        std::fs::write(&stale, b"partial").unwrap();
        std::fs::File::options()
            .write(true)
            .open(&stale)
            .unwrap()
            .set_modified(std::time::SystemTime::now() - STALE_TMP * 2)
            .unwrap();
        let _ = Files::open(dir.path()).unwrap();
        assert!(fresh.exists() && !stale.exists());
        files.probe().unwrap();
    }
}
