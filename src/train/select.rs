//! The run's own choice of policy: every `train.select_every_updates` updates the deployed
//! policy flies the selection cells (`train.select_alphas` x `train.select_delays`, the test
//! conditions of `eval` under `train.select_seed`; and `train.select_fast_alphas` x
//! `train.select_fast_delays` with the stress suite's fast targets), and the best measured so
//! far is the run's `policy.safetensors`. The score is the geometric mean over the cells of the
//! cell's median-run error: each cell's relative gain counts alike, so the hard cells do not
//! drown the nominal ones, and a diverging run moves a cell's median by one rank while a cell
//! where most runs fail moves it a lot. `train.select_rule` says what is better: the smaller
//! score, the smaller geometric mean of the cells' mean errors (the test's metric), or fewer
//! diverging runs first and then the smaller score.

use crate::config::{Config, SelectRule};
use crate::eval::suite::{block_config, Block};
use crate::eval::{run_grid, CellResult, Controller};
use crate::sac::policy::Policy;
use anyhow::Result;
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
    /// Geometric mean over the cells of the cell's median-run |e|, cm: the score.
    pub geo_median_cm: f64,
}

impl SelectScore {
    /// Whether `self` is a better choice than `other` under `rule` (a tie keeps the earlier
    /// policy).
    pub fn better_than(&self, other: &SelectScore, rule: SelectRule) -> bool {
        match rule {
            SelectRule::Median => self.geo_median_cm < other.geo_median_cm,
            SelectRule::Mean => self.geo_mean_cm < other.geo_mean_cm,
            SelectRule::FewestDivergences => {
                (self.diverged, self.geo_median_cm) < (other.diverged, other.geo_median_cm)
            }
        }
    }
}

/// The selection cells of `config`'s run, flown by `policy` taken at update `updates`: the
/// evaluation grid ([`run_grid`], parallel over cells) on the selection cells, runs and seed.
pub fn select_score(config: &Config, policy: &Policy, updates: u64) -> Result<SelectScore> {
    let t = &config.train;
    let mut base = config.clone();
    base.eval.seed = t.select_seed;
    base.eval.runs = t.select_runs;
    base.eval.alphas.clone_from(&t.select_alphas);
    base.eval.delays.clone_from(&t.select_delays);
    let ctrl = [Controller::Policy(Box::new(policy.clone()))];
    let mut results = run_grid(&base, &ctrl, false)?;
    if !t.select_fast_alphas.is_empty() {
        let fast = Block {
            name: "select_fast",
            alphas: t.select_fast_alphas.clone(),
            delays: t.select_fast_delays.clone(),
            fast_targets: true,
            spawn_std: None,
        };
        results.extend(run_grid(&block_config(&base, &fast), &ctrl, false)?);
    }
    // Geometric means; a cell's errors are positive (a cell whose runs all diverged at the
    // first step has no steps: its mean is 0 and its median infinite).
    let geo = |f: fn(&CellResult) -> f64| {
        let log_sum: f64 = results.iter().map(|r| f(r).max(1e-3).ln()).sum();
        (log_sum / results.len() as f64).exp()
    };
    Ok(SelectScore {
        updates,
        diverged: results.iter().map(|r| r.diverged).sum(),
        collisions: results.iter().map(|r| r.collisions).sum(),
        geo_mean_cm: geo(|r| r.mean_cm),
        geo_median_cm: geo(|r| r.median_run_cm),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn score(diverged: usize, geo_median_cm: f64) -> SelectScore {
        SelectScore {
            updates: 0,
            diverged,
            collisions: 0,
            geo_mean_cm: 1e3 * diverged as f64,
            geo_median_cm,
        }
    }

    #[test]
    fn the_median_run_error_decides_and_a_tie_keeps_the_earlier() {
        let rule = SelectRule::Median;
        assert!(score(1, 2.0).better_than(&score(0, 9.0), rule));
        assert!(score(1, 2.0).better_than(&score(1, 3.0), rule));
        assert!(
            !score(1, 3.0).better_than(&score(0, 3.0), rule),
            "a tie keeps the earlier"
        );
    }

    #[test]
    fn the_mean_rule_compares_the_cells_mean_errors() {
        // score(d, m): geo_mean_cm = 1000 d, so the fewer divergences win here.
        assert!(score(0, 9.0).better_than(&score(1, 2.0), SelectRule::Mean));
        let (mut a, b) = (score(1, 2.0), score(1, 9.0));
        a.geo_mean_cm = 999.0;
        assert!(a.better_than(&b, SelectRule::Mean) && !b.better_than(&a, SelectRule::Mean));
    }

    #[test]
    fn fewer_divergences_decide_first_then_the_median_run_error() {
        let rule = SelectRule::FewestDivergences;
        assert!(score(0, 9.0).better_than(&score(1, 2.0), rule));
        assert!(!score(1, 2.0).better_than(&score(0, 9.0), rule));
        assert!(score(1, 2.0).better_than(&score(1, 3.0), rule));
        assert!(
            !score(0, 3.0).better_than(&score(0, 3.0), rule),
            "a tie keeps the earlier"
        );
    }
}
