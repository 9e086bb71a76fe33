//! What a resumed session may change: the budgets (by flags) and where the environments run;
//! any other difference from the run's config is refused, naming the keys.

use super::run::Run;
use crate::config::Config;
use crate::sac::checkpoint::checkpoint_dir;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// Keys that say where and on how many threads a session runs, not what it computes.
const PLACEMENT_KEYS: [&str; 3] = ["backend", "adapter", "train.threads"];

fn is_placement(key: &str) -> bool {
    PLACEMENT_KEYS.contains(&key)
}

/// Keys a resumed session may give values other than its run's: the budgets (extended by
/// flags) and its placement.
fn is_session_key(key: &str) -> bool {
    key.starts_with("train.budget_") || is_placement(key)
}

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
    refuse_changes(run, given, what, is_placement)
}

/// The run in `out` loaded from its latest checkpoint to continue under `config`, which may
/// differ from the run's only in its budgets and placement. The run's `config.toml` is a record of it: an
/// edit is refused too, its budgets excused where they are the run's or this session's (a
/// session writes the record as it starts).
pub fn resumed_run(out: &Path, config: &Config) -> Result<Run> {
    let dir = checkpoint_dir(&out.join("ckpt"), "latest")?
        .with_context(|| format!("--resume: {} has no checkpoint", out.display()))?;
    let mut r = Run::load(&dir, config)?;
    refuse_changes(&r.config, config, "the session's config", is_session_key)?;
    let saved_path = out.join("config.toml");
    if saved_path.exists() {
        let saved = Config::load(&saved_path).with_context(|| {
            format!(
                "--resume: {} is the run's record of its config",
                saved_path.display()
            )
        })?;
        let also_session = config.diff(&saved);
        let excused = |key: &str| match key {
            k if is_placement(k) => true,
            k if k.starts_with("train.budget_") => !also_session.iter().any(|d| d.key == k),
            _ => false,
        };
        refuse_changes(
            &r.config,
            &saved,
            &saved_path.display().to_string(),
            excused,
        )?;
    }
    // The checks above leave `config` equal to the run's but for the budgets and where it runs.
    r.config = config.clone();
    Ok(r)
}
