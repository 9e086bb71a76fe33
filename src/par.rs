//! The learner's fork-join, which a session can switch to its calling thread alone.
//!
//! Every parallel step of an update (the two critics, the actor's half batches, the chunks of
//! Adam, Polyak and the long normal fills) forks through [`join`]. On the session's thread
//! [`set_serial`] makes both halves run there, one after the other: the same operations in
//! the same order on the same data, so the same bits, only the wall-clock differs. A shared
//! machine's second core is sometimes slower than none (each join waits on it);
//! `train::threads` measures both ways during a run and keeps the faster.

use std::cell::Cell;

thread_local! {
    static SERIAL: Cell<bool> = const { Cell::new(false) };
}

/// Run this thread's joins on this thread alone (`true`) or on the rayon pool (`false`).
pub fn set_serial(on: bool) {
    SERIAL.with(|s| s.set(on));
}

/// Whether this thread's joins run on it alone.
pub fn is_serial() -> bool {
    SERIAL.with(|s| s.get())
}

/// `(a(), b())`: on the current rayon pool, or one after the other after [`set_serial`].
pub fn join<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    if is_serial() {
        (a(), b())
    } else {
        rayon::join(a, b)
    }
}

/// Elements per task of the learner's element-wise loops (Adam, Polyak).
pub const ELEMENTS_PER_TASK: usize = 8192;

/// Where to split `len` items into two tasks of whole chunks of `chunk`, or `None` when
/// they fit one chunk.
pub fn split_point(len: usize, chunk: usize) -> Option<usize> {
    (len > chunk).then(|| len.div_ceil(chunk) / 2 * chunk)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_serial_join_runs_both_halves_on_the_calling_thread() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| {
            set_serial(true);
            let me = std::thread::current().id();
            for _ in 0..50 {
                let (a, b) = join(
                    || std::thread::current().id(),
                    || std::thread::current().id(),
                );
                assert_eq!((a, b), (me, me));
            }
            set_serial(false);
        });
    }

    #[test]
    fn the_split_keeps_whole_chunks_and_leaves_short_runs_alone() {
        assert_eq!(split_point(100, 100), None);
        assert_eq!(split_point(101, 100), Some(100));
        assert_eq!(split_point(350, 100), Some(200));
        assert_eq!(split_point(400, 100), Some(200));
    }
}
