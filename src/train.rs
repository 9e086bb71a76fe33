//! `mavtrack train`: the training loop. Collect transitions from the batched environment,
//! store them, run SAC updates, log metrics, evaluate deterministically, checkpoint, resume.
//!
//! A run directory holds `config.toml` (resolved), `metrics.csv`, `ckpt/` (latest and best,
//! see [`crate::sac::checkpoint`]) and `policy.safetensors` / `policy_best.safetensors`.
//! Seeded CPU runs are bit-for-bit reproducible, across resumes too: every random draw comes
//! from a counter-based generator whose counter is checkpointed.

use crate::config::Config;
use crate::env::{
    BatchedEnv, CpuEnv, EnvSnapshot, EnvState, EpisodeParams, SimParams, StepOut, ACT_DIM,
    CRITIC_OBS_DIM,
};
use crate::rng::CounterRng;
use crate::rundir::RunLock;
use crate::sac::checkpoint::{
    checkpoint_dir, commit_checkpoint, load_sac, read_replay, remove_leftovers, sac_tensors,
    write_replay, LoadedTensors, Tensors,
};
use crate::sac::policy::{scale_actions, Policy};
use crate::sac::{Batch, ReplayBuffer, Sac, UpdateStats};
use crate::store::atomic_write;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Streams of the learner's generators.
mod stream {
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
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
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
    pub rng_act: Option<CounterRng>,
    /// Generator of replay indices.
    pub rng_replay: Option<CounterRng>,
    /// Generator of the update's noise.
    pub rng_update: Option<CounterRng>,
    /// Metrics accumulated since the last row.
    pub window: Window,
    /// Crate version that wrote the checkpoint.
    pub crate_version: String,
    /// One line per training session of this run: commit, starting update, command line.
    pub sessions: Vec<String>,
}

/// Running sums between two metrics rows.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Window {
    episodes: u64,
    ep_return: f64,
    ep_err: f64,
    ep_len: f64,
    collisions: u64,
    lost: u64,
    updates: u64,
    q_loss: f64,
    actor_loss: f64,
    smooth_loss: f64,
    alpha: f64,
    log_pi: f64,
    q_mean: f64,
    env_steps: u64,
    secs: f64,
}

/// What a deterministic evaluation measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EvalResult {
    /// Mean return of the episodes.
    pub mean_return: f64,
    /// Mean |e| over all steps of all episodes, m.
    pub mean_err: f64,
    /// Episodes ended by a collision.
    pub collisions: u64,
    /// Episodes ended by losing the target.
    pub lost: u64,
}

/// Run one episode per environment with deterministic actions `act` on fixed seeds.
pub fn evaluate(
    config: &Config,
    episodes: usize,
    seed: u32,
    mut act: impl FnMut(&[f32], &mut [f32]),
) -> Result<EvalResult> {
    let mut env = CpuEnv::new(config, episodes, None)?;
    let mut out = StepOut::new(episodes, env.sim());
    env.reset(seed, &mut out)?;
    let steps = env.sim().max_steps;
    let mut alive = vec![true; episodes];
    let mut actions = vec![0.0f32; episodes * ACT_DIM];
    let (mut err_sum, mut err_n, mut ret) = (0.0f64, 0u64, 0.0f64);
    let mut res = EvalResult::default();
    for _ in 0..steps {
        act(&out.actor_obs, &mut actions);
        env.step(&actions, &mut out)?;
        for (i, inf) in out.info.iter().enumerate() {
            if !alive[i] {
                continue;
            }
            err_sum += inf.track_err as f64;
            err_n += 1;
            ret += inf.reward as f64;
            if inf.done() {
                alive[i] = false;
                res.collisions += u64::from(inf.flags & crate::env::flags::COLLISION != 0);
                res.lost += u64::from(inf.flags & crate::env::flags::LOST != 0);
            }
        }
        if !alive.iter().any(|&a| a) {
            break;
        }
    }
    res.mean_return = ret / episodes as f64;
    res.mean_err = err_sum / err_n.max(1) as f64;
    Ok(res)
}

const METRICS_HEADER: &str = "env_steps,updates,episodes,wall_s,env_steps_per_s,updates_per_s,ep_return,ep_mean_err,ep_len,collisions,lost,q_loss,actor_loss,alpha,log_pi,q_mean,eval_return,eval_err,eval_collisions,peak_rss_mb,smooth_loss";

/// Peak resident set size of this process, MiB (Linux; 0 elsewhere).
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(0.0)
}

/// Keep only the metrics rows of updates <= `updates` (drops rows a killed session wrote
/// after its last checkpoint, so a resumed log has no duplicates), and only whole rows: a
/// line cut short by a kill (no newline, or too few columns) is dropped.
fn truncate_metrics(path: &Path, updates: u64) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let header = text.lines().next().unwrap_or("");
    anyhow::ensure!(
        header == METRICS_HEADER,
        "{}: its header is not this version's metrics header {METRICS_HEADER:?}",
        path.display()
    );
    let cols = METRICS_HEADER.split(',').count();
    let whole = text.rfind('\n').map_or("", |end| &text[..end]);
    let mut kept = format!("{METRICS_HEADER}\n");
    for line in whole.lines().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() == cols && fields[1].parse::<u64>().is_ok_and(|u| u <= updates) {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    atomic_write(path, kept.as_bytes())
}

/// `n` records of `T` from a checkpoint's byte tensor `name`, which must hold exactly that.
fn pod_records<T: bytemuck::Pod>(bytes: &[u8], n: usize, name: &str) -> Result<Vec<T>> {
    let size = std::mem::size_of::<T>();
    anyhow::ensure!(
        bytes.len() == n * size,
        "checkpoint tensor {name} holds {} bytes, expected {n} records of {size}",
        bytes.len()
    );
    Ok(bytemuck::allocation::pod_collect_to_vec(bytes))
}

struct Run {
    config: Config,
    sim: SimParams,
    env: Box<dyn BatchedEnv>,
    out: StepOut,
    sac: Sac,
    replay: ReplayBuffer,
    p: Progress,
}

impl Run {
    fn fresh(config: &Config) -> Result<Self> {
        let n = config.train.num_envs;
        let mut env = crate::gpu::make_env(config, n)?;
        let sim = *env.sim();
        let mut out = StepOut::new(n, &sim);
        env.reset(config.seed, &mut out)?;
        let sac = new_learner(config, &sim);
        let replay = ReplayBuffer::new(
            config.sac.buffer_size,
            sim.actor_obs_dim(),
            sim.command_obs_dim(),
            CRITIC_OBS_DIM,
        );
        let p = Progress {
            rng_act: Some(CounterRng::new(config.seed, stream::ACT)),
            rng_replay: Some(CounterRng::new(config.seed, stream::REPLAY)),
            rng_update: Some(CounterRng::new(config.seed, stream::UPDATE)),
            crate_version: env!("CARGO_PKG_VERSION").into(),
            ..Progress::default()
        };
        Ok(Run {
            config: config.clone(),
            sim,
            env,
            out,
            sac,
            replay,
            p,
        })
    }

    fn save(&self, dir: &Path, kind: &str, with_replay: bool) -> Result<PathBuf> {
        commit_checkpoint(dir, kind, self.p.updates, |d| {
            let mut t = Tensors::default();
            let mut meta = sac_tensors(&self.sac, &mut t);
            let snap = self.env.snapshot()?;
            t.add_bytes("env.states", bytemuck::cast_slice(&snap.states));
            t.add_bytes("env.episodes", bytemuck::cast_slice(&snap.episodes));
            t.add_f32("env.history", &[snap.history.len()], &snap.history);
            t.add_f32(
                "env.actor_obs",
                &[self.out.actor_obs.len()],
                &self.out.actor_obs,
            );
            t.add_f32(
                "env.critic_obs",
                &[self.out.critic_obs.len()],
                &self.out.critic_obs,
            );
            meta.insert(
                "checkpoint_format".into(),
                CHECKPOINT_FORMAT_VERSION.to_string(),
            );
            meta.insert("progress".into(), serde_json::to_string(&self.p)?);
            meta.insert("config".into(), toml::to_string(&self.config)?);
            meta.insert("env_seed".into(), self.sim.seed.to_string());
            t.write(&d.join("model.safetensors"), meta)?;
            if with_replay {
                write_replay(&d.join("replay.bin"), &self.replay)?;
            }
            Ok(())
        })
    }

    /// Load a checkpoint; the environments run where `current` says (backend, adapter).
    fn load(dir: &Path, current: &Config) -> Result<Self> {
        let t = LoadedTensors::read(&dir.join("model.safetensors"))?;
        let (mut config, progress) = checkpoint_meta(&t)?;
        config.backend = current.backend;
        config.adapter.clone_from(&current.adapter);
        let mut run = Run::fresh(&config)?;
        load_sac(&t, &mut run.sac)?;
        run.p = progress;
        let n = config.train.num_envs;
        let states: Vec<EnvState> = pod_records(t.bytes("env.states")?, n, "env.states")?;
        let episodes: Vec<EpisodeParams> =
            pod_records(t.bytes("env.episodes")?, n, "env.episodes")?;
        let history = t.f32("env.history", &[n * run.sim.history_dim()])?;
        run.env.restore(&EnvSnapshot {
            seed: run.sim.seed,
            states,
            episodes,
            history,
        })?;
        run.out.actor_obs = t.f32("env.actor_obs", &[run.out.actor_obs.len()])?;
        run.out.critic_obs = t.f32("env.critic_obs", &[run.out.critic_obs.len()])?;
        run.replay = read_replay(&dir.join("replay.bin"), &run.replay)?;
        Ok(run)
    }

    /// The deployed policy: the averaged actor with the run's action scale.
    fn policy(&self) -> Policy {
        deployed_policy(&self.sac, &self.sim, &self.config, &self.p, source_commit())
    }
}

/// The deployed policy of a learner: its averaged actor with the run's action scale, trimmed
/// when the recipe says so (`train.trim_policy`), and where it came from (`commit`: the
/// source it was trained with). What every policy file of a run holds, and what the
/// training-time evaluation runs.
fn deployed_policy(
    sac: &Sac,
    sim: &SimParams,
    config: &Config,
    p: &Progress,
    commit: String,
) -> Policy {
    let provenance = HashMap::from([
        ("seed".into(), config.seed.to_string()),
        ("env_steps".into(), p.env_steps.to_string()),
        ("updates".into(), p.updates.to_string()),
        ("wall_minutes".into(), format!("{:.2}", p.wall_secs / 60.0)),
        ("config".into(), toml::to_string(config).unwrap_or_default()),
        ("commit".into(), commit),
        ("sessions".into(), p.sessions.join("\n")),
    ]);
    let policy = Policy::new(
        sac.actor_avg.clone(),
        sim,
        config.sac.action_scale.map(|x| x as f32),
        provenance,
    );
    if config.train.trim_policy {
        policy
            .trimmed(sim)
            .expect("Config::validate refuses trim_policy for layouts that cannot be trimmed")
    } else {
        policy
    }
}

/// The learner of a fresh run: its initial weights are drawn from the run seed.
fn new_learner(config: &Config, sim: &SimParams) -> Sac {
    Sac::new(
        &config.sac,
        sim.actor_obs_dim(),
        &mut CounterRng::new(config.seed, stream::INIT),
    )
}

/// One line of `Progress::sessions`: the commit a session ran, the update it started from, its
/// command line. [`session_commit`] reads the commit back.
fn session_line(commit: &str, from_update: u64, argv: &[String]) -> String {
    format!(
        "commit {commit} from update {from_update}: {}",
        argv.join(" ")
    )
}

/// The commit of a [`session_line`].
fn session_commit(line: &str) -> Option<&str> {
    line.strip_prefix("commit ")?
        .split_once(' ')
        .map(|(c, _)| c)
}

/// Version of the checkpoint format this build writes and reads (`checkpoint_format` in a
/// checkpoint's metadata).
pub const CHECKPOINT_FORMAT_VERSION: u32 = 1;

/// The config a checkpoint was trained with, and its progress. A checkpoint of another format
/// version is refused.
fn checkpoint_meta(t: &LoadedTensors) -> Result<(Config, Progress)> {
    let version = t.meta.get("checkpoint_format").map_or(
        "none (a checkpoint from before format versions)",
        String::as_str,
    );
    if version != CHECKPOINT_FORMAT_VERSION.to_string() {
        bail!("checkpoint format version {version}; this build reads version {CHECKPOINT_FORMAT_VERSION}");
    }
    let config = Config::from_toml_str(t.meta.get("config").context("checkpoint has no config")?)?;
    let progress = serde_json::from_str(
        t.meta
            .get("progress")
            .context("checkpoint has no progress")?,
    )?;
    Ok((config, progress))
}

/// The policy a checkpoint would have shipped: `mavtrack export`. `file` is a checkpoint's
/// `model.safetensors` (a copy of one will do); neither environments nor the replay buffer are
/// read. The provenance names the commit of the session that reached the checkpoint.
pub fn export_policy(file: &Path) -> Result<Policy> {
    let t = LoadedTensors::read(file)?;
    let (config, p) = checkpoint_meta(&t).with_context(|| format!("{} is not a training checkpoint of this build (runs/X/ckpt/latest-N/model.safetensors)", file.display()))?;
    let sim = SimParams::from_config(&config);
    let mut sac = new_learner(&config, &sim);
    load_sac(&t, &mut sac)?;
    // The last session reached it.
    let commit = p
        .sessions
        .last()
        .and_then(|l| session_commit(l))
        .unwrap_or("unknown")
        .to_string();
    let mut policy = deployed_policy(&sac, &sim, &config, &p, commit);
    policy
        .meta
        .provenance
        .insert("exported_from".into(), file.display().to_string());
    Ok(policy)
}

/// The source commit of the working directory (`git rev-parse`, "+dirty" with uncommitted
/// changes to tracked files), or "unknown" outside a git checkout. Asked of git once per
/// process: every checkpoint's provenance reuses it.
pub fn source_commit() -> String {
    static COMMIT: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    COMMIT
        .get_or_init(|| {
            let git = |args: &[&str]| {
                std::process::Command::new("git")
                    .args(args)
                    .output()
                    .ok()
                    .filter(|o| o.status.success())
                    .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
            };
            match git(&["rev-parse", "--short=12", "HEAD"]) {
                Some(c) => {
                    let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                        .is_some_and(|s| !s.is_empty());
                    if dirty {
                        format!("{c}+dirty")
                    } else {
                        c
                    }
                }
                None => "unknown".into(),
            }
        })
        .clone()
}

/// Keys a resumed session may give values other than its run's: the budgets (extended by
/// flags) and where the environments run.
const SESSION_KEYS: [&str; 5] = [
    "train.budget_env_steps",
    "train.budget_updates",
    "train.budget_minutes",
    "backend",
    "adapter",
];

/// Refuse a resumed session whose `other` config (named `what`) differs from the run's `run`
/// in a key that `excused` does not excuse; the error names every such key with both values.
fn refuse_changes(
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

/// The config of the run in `out` as its latest checkpoint holds it: what `train --resume`
/// continues with (the budgets may then be extended).
pub fn run_config(out: &Path) -> Result<Config> {
    let dir = checkpoint_dir(&out.join("ckpt"), "latest")?
        .with_context(|| format!("--resume: {} has no checkpoint", out.display()))?;
    let t = LoadedTensors::read(&dir.join("model.safetensors"))?;
    Ok(checkpoint_meta(&t)?.0)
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

/// Train, or continue training, in `opts.out`. `stop` (Ctrl-C) ends the session with a
/// checkpoint.
pub fn train(config: &Config, opts: &TrainOptions, stop: &AtomicBool) -> Result<TrainSummary> {
    config.validate()?;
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
        let dir = checkpoint_dir(&ckpt, "latest")?
            .with_context(|| format!("--resume: {} has no checkpoint", opts.out.display()))?;
        let mut r = Run::load(&dir, config)?;
        refuse_changes(&r.config, config, "the session's config", |key| {
            SESSION_KEYS.contains(&key)
        })?;
        // The run's config.toml is a record of it: an edit is refused, not silently ignored.
        // Its budgets may be the run's or this session's (a session writes it as it starts).
        let mut extended = r.config.clone();
        extended.train.budget_env_steps = config.train.budget_env_steps;
        extended.train.budget_updates = config.train.budget_updates;
        extended.train.budget_minutes = config.train.budget_minutes;
        let saved_path = opts.out.join("config.toml");
        if saved_path.exists() {
            let saved = Config::load(&saved_path).with_context(|| {
                format!(
                    "--resume: {} is the run's record of its config",
                    saved_path.display()
                )
            })?;
            let also_session = extended.diff(&saved);
            let excused = |key: &str| match key {
                "backend" | "adapter" => true,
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
        // The caller may extend the budget of a resumed run; nothing else changes.
        r.config = extended;
        r.config.validate()?;
        r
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
        truncate_metrics(&metrics_path, run.p.updates)?;
    } else {
        atomic_write(&metrics_path, format!("{METRICS_HEADER}\n").as_bytes())?;
    }
    let mut metrics = std::fs::OpenOptions::new()
        .append(true)
        .open(&metrics_path)
        .with_context(|| format!("cannot open {}", metrics_path.display()))?;

    let n = c.train.num_envs;
    let (h, cd) = (run.sim.actor_obs_dim(), CRITIC_OBS_DIM);
    // Actions in policy units (tanh's range: replay, critics) and in environment units.
    let mut actions = vec![0.0f32; n * ACT_DIM];
    let mut env_actions = vec![0.0f32; n * ACT_DIM];
    let action_scale = c.sac.action_scale.map(|x| x as f32);
    let mut prev_obs = vec![0.0f32; n * h];
    let mut prev_critic = vec![0.0f32; n * cd];
    let mut batch = Batch::default();
    let mut idx = Vec::new();
    let mut rng_act = run.p.rng_act.take().context("checkpoint lacks rng_act")?;
    let mut rng_replay = run
        .p
        .rng_replay
        .take()
        .context("checkpoint lacks rng_replay")?;
    let mut rng_update = run
        .p
        .rng_update
        .take()
        .context("checkpoint lacks rng_update")?;
    let mut last_eval = None;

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

    loop {
        run.p.wall_secs = wall0 + session_start.elapsed().as_secs_f64();
        let frac = budget_fraction(&c, &run.p);
        let session_done = opts
            .session_updates
            .is_some_and(|s| run.p.updates >= start_updates + s);
        if frac >= 1.0 || session_done || stop.load(Ordering::Relaxed) {
            break;
        }

        // Act: uniform random during warm-up, then the stochastic policy.
        if run.p.env_steps < c.train.warmup_steps {
            rng_act.fill_uniform(&mut actions);
            actions.iter_mut().for_each(|a| *a = 2.0 * *a - 1.0);
        } else {
            run.sac
                .sample_actions(&run.out.actor_obs, &mut rng_act, &mut actions);
        }
        prev_obs.copy_from_slice(&run.out.actor_obs);
        prev_critic.copy_from_slice(&run.out.critic_obs);
        env_actions.copy_from_slice(&actions);
        scale_actions(&mut env_actions, action_scale);
        run.env.step(&env_actions, &mut run.out)?;
        for i in 0..n {
            let inf = run.out.info[i];
            run.replay.push(
                &prev_obs[i * h..(i + 1) * h],
                &prev_critic[i * cd..(i + 1) * cd],
                &actions[i * ACT_DIM..(i + 1) * ACT_DIM],
                inf.reward,
                inf.terminated(),
                inf.truncated(),
                &run.out.final_actor_obs[i * h..(i + 1) * h],
                &run.out.final_critic_obs[i * cd..(i + 1) * cd],
            );
            if inf.done() {
                let w = &mut run.p.window;
                run.p.episodes += 1;
                w.episodes += 1;
                w.ep_return += inf.ep_return as f64;
                w.ep_err += inf.ep_mean_err as f64;
                w.ep_len += inf.ep_len as f64;
                w.collisions += u64::from(inf.flags & crate::env::flags::COLLISION != 0);
                w.lost += u64::from(inf.flags & crate::env::flags::LOST != 0);
            }
        }
        run.p.env_steps += n as u64;
        run.p.window.env_steps += n as u64;
        if run.p.env_steps < c.train.warmup_steps {
            continue;
        }

        for _ in 0..c.train.updates_per_step {
            if c.train.budget_updates > 0 && run.p.updates >= c.train.budget_updates {
                break; // the update budget is exact, whatever updates_per_step
            }
            run.replay
                .sample(c.sac.batch_size, &mut rng_replay, &mut idx, &mut batch);
            let stats: UpdateStats = run.sac.update(&batch, &mut rng_update);
            run.p.updates += 1;
            let w = &mut run.p.window;
            w.updates += 1;
            w.q_loss += 0.5 * (stats.q1_loss + stats.q2_loss) as f64;
            w.actor_loss += stats.actor_loss as f64;
            w.smooth_loss += stats.smooth_loss as f64;
            w.alpha += stats.alpha as f64;
            w.log_pi += stats.log_pi as f64;
            w.q_mean += stats.q_mean as f64;
            let u = run.p.updates;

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
            if u % c.train.log_every_updates == 0 || eval.is_some() {
                let w = std::mem::take(&mut run.p.window);
                let secs = w.secs + window_t.elapsed().as_secs_f64();
                window_t = Instant::now();
                let per = |x: f64, k: u64| if k > 0 { x / k as f64 } else { f64::NAN };
                let (er, ee, ec) = eval.map_or((f64::NAN, f64::NAN, f64::NAN), |e| {
                    (e.mean_return, e.mean_err, e.collisions as f64)
                });
                let row = format!(
                    "{},{},{},{:.1},{:.1},{:.2},{:.4},{:.5},{:.1},{},{},{:.5},{:.5},{:.5},{:.4},{:.4},{:.4},{:.5},{},{:.0},{:.5}\n",
                    run.p.env_steps, u, run.p.episodes, run.p.wall_secs, w.env_steps as f64 / secs, w.updates as f64 / secs,
                    per(w.ep_return, w.episodes), per(w.ep_err, w.episodes), per(w.ep_len, w.episodes), w.collisions, w.lost,
                    per(w.q_loss, w.updates), per(w.actor_loss, w.updates), per(w.alpha, w.updates), per(w.log_pi, w.updates), per(w.q_mean, w.updates),
                    er, ee, ec, peak_rss_mb(), per(w.smooth_loss, w.updates)
                );
                // One write per row, so a kill leaves whole rows and at most one cut-off line.
                metrics
                    .write_all(row.as_bytes())
                    .with_context(|| format!("cannot append to {}", metrics_path.display()))?;
                bar.set_message(format!(
                    "{:.0} env-steps/s {:.0} upd/s | ep {} return {:.1} |e| {:.3} m | eval |e| {:.3}",
                    w.env_steps as f64 / secs, w.updates as f64 / secs, run.p.episodes, per(w.ep_return, w.episodes), per(w.ep_err, w.episodes),
                    last_eval.map_or(f64::NAN, |e| e.mean_err)
                ));
            }
            if c.train.checkpoint_every_updates > 0 && u % c.train.checkpoint_every_updates == 0 {
                run.p.window.secs += window_t.elapsed().as_secs_f64();
                window_t = Instant::now();
                save_latest(
                    &mut run,
                    &ckpt,
                    &opts.out,
                    &rng_act,
                    &rng_replay,
                    &rng_update,
                )?;
                saved_at = Some(u);
            }
        }
        bar.set_position((budget_fraction(&c, &run.p) * 1000.0) as u64);
    }
    bar.finish_and_clear();
    run.p.wall_secs = wall0 + session_start.elapsed().as_secs_f64();
    run.p.window.secs += window_t.elapsed().as_secs_f64();
    if saved_at != Some(run.p.updates) {
        save_latest(
            &mut run,
            &ckpt,
            &opts.out,
            &rng_act,
            &rng_replay,
            &rng_update,
        )?;
    }
    drop(lock);
    Ok(TrainSummary {
        progress: run.p.clone(),
        last_eval,
        out: opts.out.clone(),
    })
}

fn save_latest(
    run: &mut Run,
    ckpt: &Path,
    out: &Path,
    a: &CounterRng,
    r: &CounterRng,
    u: &CounterRng,
) -> Result<()> {
    run.p.rng_act = Some(*a);
    run.p.rng_replay = Some(*r);
    run.p.rng_update = Some(*u);
    run.save(ckpt, "latest", true)?;
    run.p.rng_act = None;
    run.p.rng_replay = None;
    run.p.rng_update = None;
    run.policy().save(&out.join("policy.safetensors"))
}
