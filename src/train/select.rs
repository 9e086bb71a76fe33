//! The run's own choice of policy: every `train.select_every_updates` updates the deployed
//! policy flies the selection cells (`train.select_alphas` x `train.select_delays`, the test
//! conditions of `eval` under `train.select_seed`), and the best measured so far is the run's
//! `policy.safetensors`. Better means fewer diverging runs, then a smaller geometric mean over
//! the cells of the cell's mean error: each cell's relative gain counts alike, so the hard
//! cells do not drown the nominal ones.

use crate::config::Config;
use crate::eval::{cell_config, run_cell, Controller};
use crate::sac::policy::Policy;
use anyhow::Result;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// What the selection cells measured of one policy.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelectScore {
    /// The update the policy was taken at.
    pub updates: u64,
    /// Diverging runs over all cells.
    pub diverged: usize,
    /// Runs with a collision over all cells.
    pub collisions: usize,
    /// Geometric mean over the cells of the cell's mean |e|, cm.
    pub geo_mean_cm: f64,
}

impl SelectScore {
    /// Whether `self` is a better choice than `other`: fewer diverging runs, then the smaller
    /// geometric mean (a tie keeps the earlier policy).
    pub fn better_than(&self, other: &SelectScore) -> bool {
        (self.diverged, self.geo_mean_cm) < (other.diverged, other.geo_mean_cm)
    }
}

/// The selection cells of `config`'s run, flown by `policy` taken at update `updates`; in
/// parallel over cells (the numbers do not depend on the thread count).
pub fn select_score(config: &Config, policy: &Policy, updates: u64) -> Result<SelectScore> {
    let t = &config.train;
    let mut base = config.clone();
    base.eval.seed = t.select_seed;
    let ctrl = Controller::Policy(Box::new(policy.clone()));
    let cells: Vec<(f64, f64)> = t
        .select_delays
        .iter()
        .flat_map(|&d| t.select_alphas.iter().map(move |&a| (a, d)))
        .collect();
    let results = cells
        .par_iter()
        .map(|&(a, d)| run_cell(&cell_config(&base, a, d), &ctrl, t.select_runs, None).map(|r| r.0))
        .collect::<Result<Vec<_>>>()?;
    // A cell's mean is finite and positive but for a cell of runs that all diverged at once.
    let log_sum: f64 = results.iter().map(|r| r.mean_cm.max(1e-3).ln()).sum();
    Ok(SelectScore {
        updates,
        diverged: results.iter().map(|r| r.diverged).sum(),
        collisions: results.iter().map(|r| r.collisions).sum(),
        geo_mean_cm: (log_sum / results.len() as f64).exp(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn score(diverged: usize, geo_mean_cm: f64) -> SelectScore {
        SelectScore {
            updates: 0,
            diverged,
            collisions: 0,
            geo_mean_cm,
        }
    }

    #[test]
    fn fewer_divergences_win_before_precision() {
        assert!(score(0, 9.0).better_than(&score(1, 2.0)));
        assert!(score(1, 2.0).better_than(&score(1, 3.0)));
        assert!(
            !score(1, 3.0).better_than(&score(1, 3.0)),
            "a tie keeps the earlier"
        );
    }
}
