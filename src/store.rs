//! Durable files: atomic replacement (write a temporary file, fsync it, rename it, fsync the
//! directory), the removal of a partial temporary file when a write fails, and write errors
//! that name the file and, when the disk is full, the space left on its file system.

use anyhow::{Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Suffix of the temporary files [`atomic_write`] renames into place. A file with it is never
/// read: a leftover one is a write that did not finish and may be deleted.
pub const TMP_SUFFIX: &str = ".tmp";

/// The temporary file [`atomic_write`] writes `path` through: `path` + [`TMP_SUFFIX`].
pub fn tmp_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(TMP_SUFFIX);
    PathBuf::from(s)
}

/// Write `bytes` to `path` atomically: either the old file or the whole new one is there after
/// a crash, never a part.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    atomic_write_with(path, |w| Ok(w.write_all(bytes)?))
}

/// Stream into `path` atomically through a writer. On any error the temporary file is
/// removed (so a full disk gets its space back) and the error names the file.
pub fn atomic_write_with(
    path: &Path,
    fill: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> Result<()>,
) -> Result<()> {
    let tmp = tmp_path(path);
    let written = (|| -> Result<()> {
        let f = std::fs::File::create(&tmp)?;
        let mut w = std::io::BufWriter::new(f);
        fill(&mut w)?;
        w.flush()?;
        w.get_ref().sync_all()?;
        Ok(())
    })();
    if let Err(e) = written {
        let size = std::fs::metadata(&tmp).map_or(0, |m| m.len());
        let _ = std::fs::remove_file(&tmp);
        return Err(write_error(e, &tmp, size));
    }
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))?;
    sync_dir(parent(path))
}

/// Make the entries of `dir` (files created, renamed or removed in it) durable.
pub fn sync_dir(dir: &Path) -> Result<()> {
    #[cfg(unix)]
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .with_context(|| format!("cannot sync directory {}", dir.display()))?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// The directory holding `path` (`.` for a bare file name).
pub fn parent(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Whether an error comes from a full disk (or an exceeded quota).
pub fn is_disk_full(e: &anyhow::Error) -> bool {
    e.chain()
        .filter_map(|c| c.downcast_ref::<std::io::Error>())
        .any(|io| {
            matches!(
                io.kind(),
                std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
            ) || io.raw_os_error() == Some(28)
        })
}

/// `e`, raised while writing `path` (of which `written` bytes had reached the disk, and were
/// then removed), with the file named and, for a full disk, the space its file system has left.
pub fn write_error(e: anyhow::Error, path: &Path, written: u64) -> anyhow::Error {
    if is_disk_full(&e) {
        let mib = |b: u64| format!("{:.1} MiB", b as f64 / (1 << 20) as f64);
        let free = fs4::available_space(parent(path)).map_or_else(|_| "unknown".to_string(), mib);
        e.context(format!(
            "cannot write {}: the disk is full after {} of it (the partial file was removed; {free} free on its file system now)",
            path.display(),
            mib(written)
        ))
    } else {
        e.context(format!("cannot write {}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mavtrack-store-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_write_that_fails_keeps_the_old_file_and_removes_the_partial_one() {
        let d = dir("fail");
        let path = d.join("data.bin");
        atomic_write(&path, b"old").unwrap();
        // A disk that fills up half-way through the write.
        let err = atomic_write_with(&path, |w| {
            w.write_all(&[7u8; 100_000])?;
            w.flush()?;
            Err(std::io::Error::from_raw_os_error(28).into())
        })
        .unwrap_err();
        let msg = format!("{err:#}");
        assert!(
            msg.contains(&tmp_path(&path).display().to_string()),
            "{msg}"
        );
        assert!(
            msg.contains("disk is full") && msg.contains("MiB free"),
            "{msg}"
        );
        assert!(!tmp_path(&path).exists(), "the partial file is removed");
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        // Any other failure names the file too, and a later write succeeds.
        let err = atomic_write_with(&path, |_| anyhow::bail!("encoder failed")).unwrap_err();
        assert!(
            format!("{err:#}").contains("cannot write")
                && !format!("{err:#}").contains("disk is full"),
            "{err:#}"
        );
        atomic_write(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
    }

    #[test]
    fn a_leftover_temporary_file_does_not_block_a_write() {
        let d = dir("leftover");
        let path = d.join("x.json");
        std::fs::write(tmp_path(&path), b"partial from a crash").unwrap();
        atomic_write(&path, b"{}").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"{}");
        assert!(!tmp_path(&path).exists());
    }
}
