//! Refusing sizes that cannot fit: a batch, a replay buffer or a run whose buffers would
//! exceed the memory the machine has available is an error naming the size and the limit,
//! raised before anything is allocated (instead of an abort, or a swap storm hours in).

use anyhow::{bail, Result};

/// Bytes of memory available to a new allocation now (the operating system's estimate,
/// reclaimable caches included), or `None` where it cannot be read.
pub fn available_bytes() -> Option<u64> {
    let mut sys = sysinfo::System::new().ok()?;
    sys.refresh_memory();
    let b = sys.available_memory();
    (b > 0).then_some(b)
}

/// `bytes` in GiB, for messages.
pub fn gib(bytes: u128) -> String {
    format!("{:.2} GiB", bytes as f64 / (1u64 << 30) as f64)
}

/// Refuse `what` (e.g. "rollout --envs 1000000000") if it needs more than the available memory.
pub fn ensure_fits(what: &str, bytes: u128) -> Result<()> {
    ensure_fits_in(what, bytes, available_bytes())
}

/// [`ensure_fits`] against a given limit (`None`: unknown, nothing is refused).
pub fn ensure_fits_in(what: &str, bytes: u128, available: Option<u64>) -> Result<()> {
    if let Some(avail) = available {
        if bytes > avail as u128 {
            bail!(
                "{what} needs {} of memory, but {} is available: choose a smaller size",
                gib(bytes),
                gib(avail as u128)
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_beyond_the_limit_are_refused_naming_both() {
        let err = ensure_fits_in("rollout --envs 1000000000", 180 << 30, Some(20 << 30))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("rollout --envs 1000000000")
                && err.contains("180.00 GiB")
                && err.contains("20.00 GiB"),
            "{err}"
        );
        ensure_fits_in("small", 1 << 20, Some(20 << 30)).unwrap();
        ensure_fits_in("unknown limit", u128::MAX, None).unwrap();
        assert!(
            available_bytes().is_some_and(|b| b > 0),
            "this machine reports its memory"
        );
    }
}
