//! Which way the learner runs now: forked over the session's pool, or on the session's
//! thread alone ([`crate::par`]), whichever updates faster. On a shared machine a second core
//! can be slower than none for minutes (every join waits on it); the run's results do not
//! depend on the choice, only its wall-clock.
//!
//! Every [`PERIOD`] metrics rows the update time of one row's updates in the current way is
//! compared with the next row's in the other way, and the faster is kept.

/// Metrics rows between two comparisons.
pub const PERIOD: u32 = 20;

/// The choice, and the update time measured since the last metrics row.
#[derive(Debug)]
pub struct ThreadChoice {
    /// The pool has more than one thread: there is a choice.
    enabled: bool,
    /// The learner runs on the session's thread alone.
    serial: bool,
    phase: Phase,
    /// Seconds of updates and their count since the last row.
    secs: f64,
    updates: u64,
    /// Rows whose updates ran on the session's thread alone, and all measured rows.
    serial_rows: u64,
    rows: u64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Rows since the last comparison.
    Steady(u32),
    /// This row measures the way in use.
    Reference,
    /// This row measures the other way; the reference's seconds per update.
    Probe(f64),
}

impl ThreadChoice {
    /// A choice on a pool of `threads` threads; the first comparison comes after two rows.
    pub fn new(threads: usize) -> Self {
        ThreadChoice {
            enabled: threads > 1,
            serial: false,
            phase: Phase::Steady(PERIOD - 2),
            secs: 0.0,
            updates: 0,
            serial_rows: 0,
            rows: 0,
        }
    }

    /// What the session chose, for its last line: `None` without a choice.
    pub fn summary(&self) -> Option<String> {
        (self.enabled && self.rows > 0).then(|| {
            format!(
                "learner: on one thread for {} of {} metrics rows (a probe every {PERIOD} rows, kept where faster), forked over the pool for the rest",
                self.serial_rows, self.rows
            )
        })
    }

    /// Whether the learner runs on the session's thread alone.
    pub fn serial(&self) -> bool {
        self.serial
    }

    /// One update took `secs`.
    pub fn record(&mut self, secs: f64) {
        self.secs += secs;
        self.updates += 1;
    }

    /// At a metrics row: advance the schedule and set the way for the next row's updates on
    /// this thread ([`crate::par::set_serial`]).
    pub fn at_row(&mut self) {
        let per_update = self.secs / self.updates.max(1) as f64;
        let measured = self.updates > 0;
        (self.secs, self.updates) = (0.0, 0);
        if !self.enabled || !measured {
            return;
        }
        self.rows += 1;
        self.serial_rows += u64::from(self.serial);
        self.phase = match self.phase {
            Phase::Steady(n) if n + 1 >= PERIOD => Phase::Reference,
            Phase::Steady(n) => Phase::Steady(n + 1),
            Phase::Reference => {
                self.serial = !self.serial;
                Phase::Probe(per_update)
            }
            Phase::Probe(reference) => {
                if per_update >= reference {
                    self.serial = !self.serial;
                }
                Phase::Steady(0)
            }
        };
        crate::par::set_serial(self.serial);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows of `per_update` seconds for each way (parallel, serial); returns the way after
    /// each row.
    fn drive(c: &mut ThreadChoice, rows: usize, cost: [f64; 2]) -> Vec<bool> {
        (0..rows)
            .map(|_| {
                c.record(cost[usize::from(c.serial())]);
                c.at_row();
                c.serial()
            })
            .collect()
    }

    #[test]
    fn the_faster_way_is_kept_and_the_slower_tried_once_a_period() {
        let mut c = ThreadChoice::new(2);
        // The serial way is slower: one probe row in it per period, then back.
        let ways = drive(&mut c, 3 * PERIOD as usize, [1.0, 2.0]);
        let serial_rows = ways.iter().filter(|&&s| s).count();
        assert_eq!(serial_rows, 3, "{ways:?}");
        assert!(
            c.summary().unwrap().contains("3 of 60"),
            "{:?}",
            c.summary()
        );
        assert!(!c.serial());
        // The machine changes: the serial way becomes faster, is chosen at the next
        // comparison and kept, the parallel way tried once a period.
        let ways = drive(&mut c, 3 * PERIOD as usize, [2.0, 1.0]);
        assert!(c.serial());
        let first = ways.iter().position(|&s| s).unwrap();
        assert!(first <= PERIOD as usize + 2, "{ways:?}");
        assert!(
            ways[first..].iter().filter(|&&s| !s).count() <= 3,
            "{ways:?}"
        );
        crate::par::set_serial(false);
    }

    #[test]
    fn one_thread_has_no_choice() {
        let mut c = ThreadChoice::new(1);
        let ways = drive(&mut c, 3 * PERIOD as usize, [2.0, 1.0]);
        assert!(ways.iter().all(|&s| !s));
        assert_eq!(c.summary(), None);
    }
}
