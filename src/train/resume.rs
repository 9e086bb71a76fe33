//! What a resumed session may change: the budgets (by flags) and where the environments run;
//! any other difference from the run's config is refused, naming the keys.

use crate::config::Config;
use anyhow::{bail, Result};

/// Keys a resumed session may give values other than its run's: the budgets (extended by
/// flags) and where the environments run.
pub const SESSION_KEYS: [&str; 5] = [
    "train.budget_env_steps",
    "train.budget_updates",
    "train.budget_minutes",
    "backend",
    "adapter",
];

/// Refuse a resumed session whose `other` config (named `what`) differs from the run's `run`
/// in a key that `excused` does not excuse; the error names every such key with both values.
pub fn refuse_changes(
    run: &Config,
    other: &Config,
    what: &str,
    excused: impl Fn(&str) -> bool,
) -> Result<()> {
    let refused: Vec<String> = run
        .diff(other)
        .into_iter()
        .filter(|d| !excused(&d.key))
        .map(|d| format!("{} = {} in the run, {} in {what}", d.key, d.ours, d.theirs))
        .collect();
    if !refused.is_empty() {
        bail!(
            "--resume continues a run as it was configured (its latest checkpoint's config), but {}; \
             only the budgets may change, by --budget-updates, --budget-env-steps or --budget-minutes",
            refused.join("; ")
        );
    }
    Ok(())
}

/// Refuse a config given to a resumed run (`train --resume DIR --config C`, named `what`)
/// that differs from the run's in any key but where the environments run: a resumed run
/// continues as it was configured, and its budgets change by flags only.
pub fn check_resume_config(run: &Config, given: &Config, what: &str) -> Result<()> {
    refuse_changes(run, given, what, |key| key == "backend" || key == "adapter")
}
