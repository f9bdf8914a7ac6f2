//! Writing files so that a crash or a full disk never leaves a half-written file under the
//! final name, and the run lock that keeps two processes off one run directory.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// Writes `bytes` to `path` through a temporary file in the same folder, synced and renamed.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    write_through(path, |tmp| {
        File::create(tmp)
            .and_then(|mut f| f.write_all(bytes))
            .with_context(|| format!("could not write {}", path.display()))
    })
}

/// Writes the file at `path` with `write`, which is given a temporary path in the same folder
/// with the same extension (encoders pick their format from it); the file is synced and
/// renamed to `path` once `write` succeeds. Until then `path` keeps what it held, and a
/// failed or interrupted write leaves no file under that name.
pub fn write_through(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = partial_path(path);
    let written = write(&tmp).and_then(|()| {
        File::open(&tmp)
            .and_then(|f| f.sync_all())
            .and_then(|()| std::fs::rename(&tmp, path))
            .with_context(|| format!("could not write {}", path.display()))
    });
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// `.NAME.partial.EXT` beside `path`, for `path` = `NAME.EXT`.
fn partial_path(path: &Path) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or("file".into(), |n| n.to_string_lossy().into_owned());
    let name = match path.extension() {
        Some(ext) => format!(".{stem}.partial.{}", ext.to_string_lossy()),
        None => format!(".{stem}.partial"),
    };
    path.with_file_name(name)
}

/// CRC-32 of a file's contents, to tell a damaged checkpoint file from a good one.
pub fn checksum(path: &Path) -> Result<u32> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .with_context(|| format!("could not read {}", path.display()))?;
    Ok(crc32fast::hash(&bytes))
}

/// An exclusive lock on a run directory, held while a process trains in it. The operating
/// system releases it when the process ends, however it ends, so a crash leaves no stale lock.
pub struct RunLock {
    _file: File,
    path: PathBuf,
}

/// The lock file of a run directory.
const RUN_LOCK: &str = ".lock";
/// The lock file of a sweep's directory, held while a sweep runs there or changes its manifest.
const SWEEP_LOCK: &str = ".sweep.lock";

impl RunLock {
    pub fn acquire(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("could not create the run directory {}", dir.display()))?;
        Self::acquire_file(&dir.join(RUN_LOCK), |holder| {
            format!(
                "{} is in use by another training process (pid {holder}): wait for it to finish \
                 or stop it, or write this run elsewhere with --out",
                dir.display()
            )
        })
    }

    /// The lock of a sweep's directory: one `sweep` at a time runs there or submits from it
    /// (`status` does not take it).
    pub fn acquire_sweep(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("could not create the sweep directory {}", dir.display()))?;
        Self::acquire_file(&dir.join(SWEEP_LOCK), |holder| {
            format!(
                "{} is in use by another sweep (pid {holder}): wait for it to finish or stop it \
                 (Ctrl-C), then run this one, or give this sweep another --out",
                dir.display()
            )
        })
    }

    /// Takes the lock of `path`, or fails with `busy(pid of the holder)`.
    fn acquire_file(path: &Path, busy: impl FnOnce(&str) -> String) -> Result<Self> {
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .with_context(|| format!("could not open {}", path.display()))?;
        // `status` takes the lock for an instant to tell whether a run is training
        // ([`RunLock::is_held`]): a process starting then waits for it rather than failing.
        let mut attempts = 0;
        let locked = loop {
            match file.try_lock() {
                Err(TryLockError::WouldBlock) if attempts < 10 => attempts += 1,
                other => break other,
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        };
        match locked {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                bail!(busy(holder.trim()));
            }
            Err(TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("could not lock {}", path.display()))
            }
        }
        file.set_len(0)?;
        write!(file, "{}", std::process::id())?;
        file.sync_all()?;
        Ok(Self {
            _file: file,
            path: path.to_path_buf(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether a process trains in `dir` now: its lock is held. Takes a shared lock for an
    /// instant to tell, and creates nothing.
    pub fn is_held(dir: &Path) -> Result<bool> {
        let path = dir.join(RUN_LOCK);
        let file = match File::open(&path) {
            Ok(file) => file,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
            Err(e) => return Err(e).with_context(|| format!("could not open {}", path.display())),
        };
        match file.try_lock_shared() {
            Ok(()) => Ok(false),
            Err(TryLockError::WouldBlock) => Ok(true),
            Err(TryLockError::Error(e)) => {
                Err(e).with_context(|| format!("could not test the lock {}", path.display()))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_interrupted_write_leaves_the_old_file_and_no_partial_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("report.md");
        let listing = || {
            let mut names: Vec<String> = std::fs::read_dir(dir.path())
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            names.sort();
            names
        };
        // Nothing there yet: a write that fails half way leaves nothing.
        let failed = write_through(&path, |tmp| {
            std::fs::write(tmp, b"half a rep")?;
            anyhow::bail!("interrupted")
        });
        assert!(failed.is_err());
        assert!(listing().is_empty(), "{:?}", listing());
        // A whole write, then a failed one: the whole one stays.
        write_atomically(&path, b"the report").unwrap();
        let failed = write_through(&path, |tmp| {
            assert_eq!(
                tmp.extension().unwrap(),
                "md",
                "encoders need the extension"
            );
            std::fs::write(tmp, b"the rep")?;
            anyhow::bail!("interrupted")
        });
        assert!(failed.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"the report");
        assert_eq!(listing(), vec!["report.md"]);
    }
}
