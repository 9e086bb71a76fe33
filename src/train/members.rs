//! An ensemble run (`train.members = K > 1`): K members, each a complete run of its own in
//! `member<k>/` with seed `seed + MEMBER_SEED_STRIDE k` and the run's budgets, trained one after
//! the other; the run's `policy.safetensors` is their mean ([`Policy::mean_of`]), written once
//! every member has finished. A killed run resumes the member it was in (`--resume` on the run
//! directory) and skips the finished ones, so the ensemble is bit for bit the one an uncut run
//! writes. Member 0 is the single run of the same seed.

use super::{budget_fraction, train_single, TrainOptions, TrainSummary};
use crate::config::{Config, MEMBER_SEED_STRIDE};
use crate::rundir::RunLock;
use crate::sac::policy::Policy;
use crate::store::atomic_write;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// The directory of member `k` of the run in `out`.
pub fn member_dir(out: &Path, k: usize) -> PathBuf {
    out.join(format!("member{k}"))
}

/// Whether `out` holds an ensemble run (its first member's directory).
pub fn is_ensemble_run(out: &Path) -> bool {
    member_dir(out, 0).is_dir()
}

/// Member `k`'s config: the run's with its own seed, as a single run.
pub fn member_config(c: &Config, k: usize) -> Config {
    let mut m = c.clone();
    m.seed = c.seed + MEMBER_SEED_STRIDE * k as u32;
    m.train.members = 1;
    m
}

/// Train, or continue, the ensemble run in `opts.out` ([`super::train`] with
/// `train.members > 1`). The summary's counters are the members' sums.
pub fn train_ensemble(
    config: &Config,
    opts: &TrainOptions,
    stop: &AtomicBool,
) -> Result<TrainSummary> {
    let out = &opts.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let _lock = RunLock::acquire(out)?;
    if holds_checkpoint(out) {
        bail!(
            "{} holds a single run (train.members = 1): an ensemble run needs a directory of its own",
            out.display()
        );
    }
    if !opts.resume && is_ensemble_run(out) {
        bail!(
            "{} already holds a run: pass --resume to continue it, or choose another --out",
            out.display()
        );
    }
    atomic_write(
        &out.join("config.toml"),
        toml::to_string(config)?.as_bytes(),
    )?;
    let k_n = config.train.members;
    let mut summaries = Vec::with_capacity(k_n);
    for k in 0..k_n {
        let mc = member_config(config, k);
        let dir = member_dir(out, k);
        let resume = opts.resume && holds_checkpoint(&dir);
        let member_opts = TrainOptions {
            out: dir,
            resume,
            ..opts.clone()
        };
        if opts.progress {
            eprintln!("member {k} of {k_n}: seed {}", mc.seed);
        }
        let s = train_single(&mc, &member_opts, stop)?;
        let finished = budget_fraction(&mc, &s.progress) >= 1.0;
        summaries.push(s);
        if !finished || stop.load(Ordering::Relaxed) {
            // Cut: the member has checkpointed, and a later --resume goes on from it.
            return Ok(summed(summaries, out));
        }
    }
    let members = (0..k_n)
        .map(|k| Policy::load(&member_dir(out, k).join("policy.safetensors")))
        .collect::<Result<Vec<_>>>()?;
    let mut ensemble = Policy::mean_of(&members)?;
    if config.train.trim_policy {
        let sim = ensemble.fitted_sim(config)?;
        ensemble = ensemble.trimmed(&sim)?;
    }
    let total = summed(summaries, out);
    let p = &mut ensemble.meta.provenance;
    p.insert("seed".into(), config.seed.to_string());
    p.insert("env_steps".into(), total.progress.env_steps.to_string());
    p.insert("updates".into(), total.progress.updates.to_string());
    p.insert("config".into(), toml::to_string(config)?);
    let minutes = total.progress.wall_secs / 60.0;
    p.insert("wall_minutes".into(), format!("{minutes:.2}"));
    ensemble.save(&out.join("policy.safetensors"))?;
    Ok(total)
}

/// Whether `dir` holds a run's checkpoint (`ckpt/latest.json`).
fn holds_checkpoint(dir: &Path) -> bool {
    dir.join("ckpt").join("latest.json").exists()
}

/// The last member's summary with the counters summed over the members.
fn summed(summaries: Vec<TrainSummary>, out: &Path) -> TrainSummary {
    let mut total = summaries.last().expect("at least one member ran").clone();
    let p = &mut total.progress;
    p.env_steps = summaries.iter().map(|s| s.progress.env_steps).sum();
    p.updates = summaries.iter().map(|s| s.progress.updates).sum();
    p.episodes = summaries.iter().map(|s| s.progress.episodes).sum();
    p.wall_secs = summaries.iter().map(|s| s.progress.wall_secs).sum();
    total.out = out.to_path_buf();
    total
}
