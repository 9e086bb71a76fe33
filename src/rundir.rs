//! The lock on a run directory: one `mavtrack train` at a time per `--out`, so two processes
//! never interleave checkpoints or metrics rows.
//!
//! The lock is the operating system's advisory file lock (`flock` on Linux) on `DIR/train.lock`,
//! held for the whole session and released by the kernel when the process ends in any way,
//! `kill -9` included: a stale lock file never blocks a resume. The holder writes its pid into
//! the file only so that a refused process can name it.

use anyhow::{bail, Context, Result};
use std::io::{Read, Seek, Write};
use std::path::Path;

/// Name of the lock file inside a run directory.
pub const LOCK_FILE: &str = "train.lock";

/// A held lock on a run directory; dropping it releases the lock.
#[derive(Debug)]
pub struct RunLock {
    file: std::fs::File,
}

impl RunLock {
    /// Lock `dir` (which must exist) or refuse at once, naming the directory and the pid of the
    /// process that holds it.
    pub fn acquire(dir: &Path) -> Result<Self> {
        let path = dir.join(LOCK_FILE);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("cannot open the lock file {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let pid = holder
                    .trim()
                    .strip_prefix("pid ")
                    .unwrap_or("unknown")
                    .to_string();
                bail!(
                    "{} is in use by another mavtrack train (pid {pid}, holding {}): wait for it to end or stop it; \
                     two sessions on one run directory would interleave its checkpoints and metrics",
                    dir.display(),
                    path.display()
                );
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("cannot lock {}", path.display()))
            }
        }
        file.set_len(0)?;
        file.rewind()?;
        write!(file, "pid {}", std::process::id())?;
        file.flush()?;
        Ok(RunLock { file })
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = self.file.unlock();
    }
}
