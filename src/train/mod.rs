//! `mavtrack train`: the training loop. Collect transitions from the batched environment,
//! store them, run SAC updates, log metrics, evaluate deterministically, checkpoint, resume.
//!
//! A run directory holds `config.toml` (resolved), `metrics.csv` ([`metrics`]), `ckpt/`
//! (latest and best, [`run`] and [`crate::sac::checkpoint`]) and the policy files
//! ([`provenance`]): `policy.safetensors`, the run's policy (the one its selection cells chose,
//! [`select`], or the latest without them), `policy_latest.safetensors` and
//! `policy_best.safetensors` (the best training evaluation). Seeded CPU runs are
//! bit-for-bit reproducible, across resumes too: every random draw comes from a counter-based
//! generator whose counter is checkpointed.

mod device;
pub mod evaluate;
pub mod members;
pub mod metrics;
pub mod provenance;
mod resume;
mod run;
pub mod select;
mod threads;

pub use evaluate::{evaluate, EvalResult};
pub use metrics::peak_rss_mb;
pub use provenance::source_commit;
pub use resume::check_resume_config;
pub use run::{export_policy, run_config, CHECKPOINT_FORMAT_VERSION};

use crate::config::Config;
use crate::env::{ACT_DIM, CRITIC_OBS_DIM};
use crate::rng::CounterRng;
use crate::rundir::RunLock;
use crate::sac::checkpoint::remove_leftovers;
use crate::sac::policy::scale_actions;
use crate::sac::replay::NStep;
use crate::sac::Batch;
use crate::store::atomic_write;
use anyhow::{bail, Context, Result};
use metrics::Window;
use provenance::session_line;
use run::Run;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Streams of the learner's generators.
pub(crate) mod stream {
    pub const INIT: u32 = 1;
    pub const ACT: u32 = 2;
    pub const REPLAY: u32 = 3;
    pub const UPDATE: u32 = 4;
}

/// How to run a training session.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Run directory.
    pub out: PathBuf,
    /// Continue the run in `out` from its latest checkpoint.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Stop this session (with a checkpoint) after this many updates in it (tests, staged runs).
    pub session_updates: Option<u64>,
}

/// Counters and generator states saved with every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Environment steps taken (transitions collected).
    pub env_steps: u64,
    /// Gradient updates done.
    pub updates: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Training wall-clock seconds over all sessions.
    pub wall_secs: f64,
    /// Best evaluation return so far.
    pub best_eval_return: Option<f64>,
    /// Generator of exploration actions.
    pub rng_act: CounterRng,
    /// Generator of replay indices.
    pub rng_replay: CounterRng,
    /// Generator of the update's noise.
    pub rng_update: CounterRng,
    /// Metrics accumulated since the last row.
    pub window: Window,
    /// Crate version that wrote the checkpoint.
    pub crate_version: String,
    /// One line per training session of this run: commit, starting update, command line.
    pub sessions: Vec<String>,
    /// The selection cells' measure of the run's policy so far (`policy.safetensors`).
    pub best_select: Option<select::SelectScore>,
}

/// Summary of a finished session.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// Final counters.
    pub progress: Progress,
    /// Last evaluation, if any ran.
    pub last_eval: Option<EvalResult>,
    /// Run directory.
    pub out: PathBuf,
}

/// Fraction of the budget used, in [0, 1].
fn budget_fraction(c: &Config, p: &Progress) -> f64 {
    let t = &c.train;
    let mut f: f64 = 0.0;
    if t.budget_env_steps > 0 {
        f = f.max(p.env_steps as f64 / t.budget_env_steps as f64);
    }
    if t.budget_updates > 0 {
        f = f.max(p.updates as f64 / t.budget_updates as f64);
    }
    if t.budget_minutes > 0.0 {
        f = f.max(p.wall_secs / (60.0 * t.budget_minutes));
    }
    f.min(1.0)
}

/// Train, or continue training, in `opts.out`: one run, or with `train.members > 1` an
/// ensemble of runs ([`members`]). `stop` (Ctrl-C) ends the session with a checkpoint.
pub fn train(config: &Config, opts: &TrainOptions, stop: &AtomicBool) -> Result<TrainSummary> {
    config.validate()?;
    if config.train.members > 1 {
        members::train_ensemble(config, opts, stop)
    } else {
        train_single(config, opts, stop)
    }
}

/// One run in `opts.out` (`train.members = 1`, or one member of an ensemble).
fn train_single(config: &Config, opts: &TrainOptions, stop: &AtomicBool) -> Result<TrainSummary> {
    config.validate()?;
    let t = &config.train;
    if t.select_every_updates > 0 && t.select_seed == config.eval.seed {
        bail!(
            "train.select_seed = {}: must be any seed but eval.seed = {} (a run never chooses its policy on the test grid)",
            t.select_seed,
            config.eval.seed
        );
    }
    // The session runs on a pool of its own, so the learner's joins start on a worker of
    // that pool: a join from a thread outside it queues both halves on the pool and sleeps
    // until they are done: a sleep and a wake-up per join.
    let threads = match config.train.threads {
        0 => rayon::current_num_threads(),
        t => t,
    };
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?
        .install(|| train_session(config, opts, stop))
}

/// [`train`] on the current thread pool.
fn train_session(config: &Config, opts: &TrainOptions, stop: &AtomicBool) -> Result<TrainSummary> {
    let ckpt = opts.out.join("ckpt");
    let lock;
    let mut run = if opts.resume {
        anyhow::ensure!(
            opts.out.is_dir(),
            "--resume: {} is not a run directory",
            opts.out.display()
        );
        lock = RunLock::acquire(&opts.out)?;
        remove_leftovers(&opts.out)?;
        resume::resumed_run(&opts.out, config)?
    } else {
        std::fs::create_dir_all(&opts.out)
            .with_context(|| format!("cannot create {}", opts.out.display()))?;
        lock = RunLock::acquire(&opts.out)?;
        if ckpt.join("latest.json").exists() {
            bail!(
                "{} already holds a run: pass --resume to continue it, or choose another --out",
                opts.out.display()
            );
        }
        remove_leftovers(&opts.out)?;
        Run::fresh(config)?
    };
    let replay_bytes =
        run.config.sac.buffer_size as u128 * run.replay.bytes_per_transition() as u128;
    crate::memory::ensure_fits(
        &format!(
            "the replay buffer (sac.buffer_size = {} transitions)",
            run.config.sac.buffer_size
        ),
        replay_bytes,
    )?;
    let c = run.config.clone();
    atomic_write(
        &opts.out.join("config.toml"),
        toml::to_string(&c)?.as_bytes(),
    )?;
    let metrics_path = opts.out.join("metrics.csv");
    if opts.resume {
        metrics::truncate(&metrics_path, run.p.updates)?;
    } else {
        metrics::create(&metrics_path)?;
    }
    let mut metrics = std::fs::OpenOptions::new()
        .append(true)
        .open(&metrics_path)
        .with_context(|| format!("cannot open {}", metrics_path.display()))?;

    let n = c.train.num_envs;
    let mut host = HostStep::new(&c, &run.sim);
    let mut batch = Batch::default();
    let mut idx = Vec::new();
    // The environments push one transition each per step, in order: stride n (sac.n_step).
    let n_step = NStep {
        n: c.sac.n_step,
        stride: n,
        gamma: c.sac.gamma as f32,
    };
    let mut last_eval = None;
    let mut device = match c.train.learner {
        crate::config::Learner::Cpu => None,
        crate::config::Learner::Device => {
            let d = device::DeviceLearner::new(&c, &run)?;
            let place = if d.is_resident() {
                "environments, acting and updates"
            } else {
                "acting and updates"
            };
            eprintln!("train.learner = \"device\": {place} on {}", d.adapter());
            Some(d)
        }
    };

    // Position in permille of the budget; the message carries the rates and metrics.
    let bar = if opts.progress {
        let b = indicatif::ProgressBar::new(1000);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:25}] {percent:>3}% ETA {eta} {msg}",
            )?
            .progress_chars("=> "),
        );
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let argv: Vec<String> = std::env::args().collect();
    run.p
        .sessions
        .push(session_line(&source_commit(), run.p.updates, &argv));
    let session_start = Instant::now();
    let wall0 = run.p.wall_secs;
    let start_updates = run.p.updates;
    let mut window_t = Instant::now();
    // The update of this session's last checkpoint: the final one is not written twice.
    let mut saved_at = None;
    // The update of its last selection measure: the final policy is measured once.
    let mut selected_at = None;
    let mut ways = threads::ThreadChoice::new(rayon::current_num_threads());

    loop {
        run.p.wall_secs = wall0 + session_start.elapsed().as_secs_f64();
        let frac = budget_fraction(&c, &run.p);
        let session_done = opts
            .session_updates
            .is_some_and(|s| run.p.updates >= start_updates + s);
        if frac >= 1.0 || session_done || stop.load(Ordering::Relaxed) {
            break;
        }

        // Act (uniform random during warm-up, then the stochastic policy), step, store.
        let warmup = run.p.env_steps < c.train.warmup_steps;
        match device.as_mut().filter(|d| d.is_resident()) {
            // Recorded on the device, submitted every train.steps_per_submit steps.
            Some(d) => d.step_resident(warmup, &mut run.p, &mut run.replay)?,
            None => host.step(&mut run, device.as_mut(), warmup)?,
        }
        run.p.env_steps += n as u64;
        if run.p.env_steps < c.train.warmup_steps {
            if let Some(d) = &mut device {
                d.end_step();
            }
            continue;
        }

        for _ in 0..c.train.updates_per_step {
            if c.train.budget_updates > 0 && run.p.updates >= c.train.budget_updates {
                break; // the update budget is exact, whatever updates_per_step
            }
            match &mut device {
                // The device keeps the statistics until a metrics row or a sync reads them.
                Some(d) => d.update(
                    run.replay.len,
                    &mut run.p.rng_replay,
                    &mut run.p.rng_update,
                    &mut run.p.window,
                )?,
                None => {
                    if c.sac.learning_rate_final != 1.0 {
                        run.sac.set_learning_rate(learning_rate(&c, run.p.updates));
                    }
                    let t0 = Instant::now();
                    run.replay.sample_n(
                        c.sac.batch_size,
                        n_step,
                        &mut run.p.rng_replay,
                        &mut idx,
                        &mut batch,
                    );
                    let stats = run.sac.update(&batch, &mut run.p.rng_update);
                    ways.record(t0.elapsed().as_secs_f64());
                    run.p.window.record_update(&stats);
                }
            }
            run.p.updates += 1;
            let u = run.p.updates;
            let every = |period: u64| period > 0 && u % period == 0;
            let t = &c.train;
            if let Some(d) = &mut device {
                // The host's learner is read by evaluation, selection and checkpoints; the
                // statistics by metrics rows.
                let reads = [
                    t.eval_every_updates,
                    t.select_every_updates,
                    t.checkpoint_every_updates,
                ];
                if reads.into_iter().any(every) {
                    d.sync(&mut run)?;
                } else if every(t.log_every_updates) {
                    d.drain(&mut run)?;
                }
            }

            let mut eval = None;
            if c.train.eval_every_updates > 0 && u % c.train.eval_every_updates == 0 {
                // Evaluate the policy exactly as it would be shipped.
                let mut deployed = run.policy();
                let e = evaluate(&c, c.train.eval_episodes, c.train.eval_seed, |o, a| {
                    deployed.act(o, a)
                })?;
                if run.p.best_eval_return.is_none_or(|b| e.mean_return > b) {
                    run.p.best_eval_return = Some(e.mean_return);
                    run.save(&ckpt, "best", false)?;
                    deployed.save(&opts.out.join("policy_best.safetensors"))?;
                }
                eval = Some(e);
                last_eval = Some(e);
            }
            let every = c.train.select_every_updates;
            let select = if every > 0 && u % every == 0 {
                selected_at = Some(u);
                Some(choose(&mut run, &opts.out)?)
            } else {
                None
            };
            if u % c.train.log_every_updates == 0 || eval.is_some() || select.is_some() {
                let w = std::mem::take(&mut run.p.window);
                let secs = w.secs + window_t.elapsed().as_secs_f64();
                window_t = Instant::now();
                let p = &run.p;
                let row = w
                    .row(p.env_steps, u, p.episodes, p.wall_secs, secs, eval)
                    .with_select(select);
                metrics
                    .write_all(&metrics::line(&row)?)
                    .with_context(|| format!("cannot append to {}", metrics_path.display()))?;
                ways.at_row();
                bar.set_message(format!(
                    "{:.0} env-steps/s {:.0} upd/s{} | ep {} return {:.1} |e| {:.3} m | eval |e| {:.3}",
                    row.env_steps_per_s,
                    row.updates_per_s,
                    if ways.serial() { " (1 thread)" } else { "" },
                    p.episodes,
                    row.ep_return,
                    row.ep_mean_err,
                    last_eval.map_or(f64::NAN, |e: EvalResult| e.mean_err)
                ));
            }
            if c.train.checkpoint_every_updates > 0 && u % c.train.checkpoint_every_updates == 0 {
                run.p.window.secs += window_t.elapsed().as_secs_f64();
                window_t = Instant::now();
                if let Some(d) = &mut device {
                    d.sync_replay(&mut run.replay)?;
                }
                save_latest(&mut run, &ckpt, &opts.out)?;
                saved_at = Some(u);
            }
        }
        if let Some(d) = &mut device {
            d.end_step();
        }
        bar.set_position((budget_fraction(&c, &run.p) * 1000.0) as u64);
    }
    bar.finish_and_clear();
    crate::par::set_serial(false);
    if let Some(line) = ways.summary().filter(|_| opts.progress) {
        eprintln!("{line}");
    }
    if let Some(d) = &mut device {
        d.sync(&mut run)?;
    }
    // The policy at the end of the budget is a candidate too.
    let budget_spent = budget_fraction(&c, &run.p) >= 1.0;
    if c.train.select_every_updates > 0 && budget_spent && selected_at != Some(run.p.updates) {
        choose(&mut run, &opts.out)?;
    }
    run.p.wall_secs = wall0 + session_start.elapsed().as_secs_f64();
    run.p.window.secs += window_t.elapsed().as_secs_f64();
    if saved_at != Some(run.p.updates) {
        if let Some(d) = &mut device {
            d.sync_replay(&mut run.replay)?;
        }
        save_latest(&mut run, &ckpt, &opts.out)?;
    }
    drop(lock);
    Ok(TrainSummary {
        progress: run.p.clone(),
        last_eval,
        out: opts.out.clone(),
    })
}

/// One batched environment step on the host's side: its buffers of actions and of the
/// observations the step starts from.
struct HostStep {
    /// Actions in policy units (tanh's range: replay, critics) and in environment units.
    actions: Vec<f32>,
    env_actions: Vec<f32>,
    action_scale: [f32; ACT_DIM],
    prev_obs: Vec<f32>,
    prev_critic: Vec<f32>,
}

impl HostStep {
    fn new(c: &Config, sim: &crate::env::SimParams) -> Self {
        let n = c.train.num_envs;
        HostStep {
            actions: vec![0.0; n * ACT_DIM],
            env_actions: vec![0.0; n * ACT_DIM],
            action_scale: c.sac.action_scale.map(|x| x as f32),
            prev_obs: vec![0.0; n * sim.actor_obs_dim()],
            prev_critic: vec![0.0; n * CRITIC_OBS_DIM],
        }
    }

    /// Act (uniform random while `warmup`, else the stochastic policy: the device's when there
    /// is one), step the environments, push the transitions (mirrored to the device ring).
    fn step(
        &mut self,
        run: &mut Run,
        mut device: Option<&mut device::DeviceLearner>,
        warmup: bool,
    ) -> Result<()> {
        let n = run.config.train.num_envs;
        let (h, cd) = (run.sim.actor_obs_dim(), CRITIC_OBS_DIM);
        let actions = &mut self.actions;
        if warmup {
            run.p.rng_act.fill_uniform(actions);
            actions.iter_mut().for_each(|a| *a = 2.0 * *a - 1.0);
        } else if let Some(d) = device.as_deref_mut() {
            d.act(&run.out.actor_obs, &mut run.p.rng_act, actions)?;
        } else {
            run.sac
                .sample_actions(&run.out.actor_obs, &mut run.p.rng_act, actions);
        }
        self.prev_obs.copy_from_slice(&run.out.actor_obs);
        self.prev_critic.copy_from_slice(&run.out.critic_obs);
        self.env_actions.copy_from_slice(actions);
        scale_actions(&mut self.env_actions, self.action_scale);
        run.env.step(&self.env_actions, &mut run.out)?;
        let first_slot = run.replay.head;
        for i in 0..n {
            let inf = run.out.info[i];
            run.p.window.record_step(&inf);
            run.replay.push(
                &self.prev_obs[i * h..(i + 1) * h],
                &self.prev_critic[i * cd..(i + 1) * cd],
                &actions[i * ACT_DIM..(i + 1) * ACT_DIM],
                inf.reward,
                inf.terminated(),
                inf.truncated(),
                &run.out.final_actor_obs[i * h..(i + 1) * h],
                &run.out.final_critic_obs[i * cd..(i + 1) * cd],
            );
            run.p.episodes += u64::from(inf.done());
        }
        if let Some(d) = device {
            d.mirror(&run.replay, first_slot, n);
        }
        Ok(())
    }
}

/// The learning rate of update `u` (counted from 0): linear from `sac.learning_rate` at 0 to
/// `sac.learning_rate_final` times it at `train.budget_updates`.
pub fn learning_rate(c: &Config, u: u64) -> f32 {
    let f = u as f64 / c.train.budget_updates.max(1) as f64;
    (c.sac.learning_rate * (1.0 - (1.0 - c.sac.learning_rate_final) * f.min(1.0))) as f32
}

/// The latest checkpoint, then the deployable policy it holds (the run's policy too when the
/// run does not choose among its policies).
fn save_latest(run: &mut Run, ckpt: &Path, out: &Path) -> Result<()> {
    run.save(ckpt, "latest", true)?;
    let policy = run.policy();
    policy.save(&out.join("policy_latest.safetensors"))?;
    if run.config.train.select_every_updates == 0 {
        policy.save(&out.join("policy.safetensors"))?;
    }
    Ok(())
}

/// Fly the deployed policy on the selection cells; the best so far becomes the run's
/// `policy.safetensors`, its measure in the provenance.
fn choose(run: &mut Run, out: &Path) -> Result<select::SelectScore> {
    let mut policy = run.policy();
    let s = select::select_score(&run.config, &policy, run.p.updates)?;
    if run
        .p
        .best_select
        .is_none_or(|b| s.better_than(&b, run.config.train.select_rule))
    {
        run.p.best_select = Some(s);
        policy.meta.provenance.insert(
            "selected".into(),
            format!(
                "the best of the run's policies on its selection cells (train.select_*) at update {}: geometric mean of the median-run errors {:.3} cm (of the means {:.3} cm), {} diverging runs, {} with a collision",
                s.updates, s.geo_median_cm, s.geo_mean_cm, s.diverged, s.collisions
            ),
        );
        policy.save(&out.join("policy.safetensors"))?;
    }
    Ok(s)
}
