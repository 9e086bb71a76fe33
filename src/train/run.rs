//! A run's state in memory (environments, learner, replay, counters) and on disk: a fresh
//! start, a checkpoint written and read back, the config a checkpoint holds, and the policy a
//! checkpoint would ship (`mavtrack export`).

use super::provenance::{deployed_policy, session_commit, source_commit};
use super::{stream, Progress};
use crate::config::Config;
use crate::env::{
    BatchedEnv, EnvSnapshot, EnvState, EpisodeParams, SimParams, StepOut, CRITIC_OBS_DIM,
};
use crate::rng::CounterRng;
use crate::sac::checkpoint::{
    checkpoint_dir, commit_checkpoint, load_sac, read_replay, sac_tensors, write_replay,
    LoadedTensors, Tensors,
};
use crate::sac::policy::Policy;
use crate::sac::{ReplayBuffer, Sac};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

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

/// Everything a training session holds.
pub struct Run {
    /// The run's config.
    pub config: Config,
    /// Its environment parameters.
    pub sim: SimParams,
    /// The batched environments.
    pub env: Box<dyn BatchedEnv>,
    /// Their latest outputs.
    pub out: StepOut,
    /// The learner.
    pub sac: Sac,
    /// The replay buffer.
    pub replay: ReplayBuffer,
    /// Counters and generators.
    pub p: Progress,
}

impl Run {
    /// A fresh run of `config`: environments reset, a new learner, an empty buffer.
    pub fn fresh(config: &Config) -> Result<Self> {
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
            env_steps: 0,
            updates: 0,
            episodes: 0,
            wall_secs: 0.0,
            best_eval_return: None,
            rng_act: CounterRng::new(config.seed, stream::ACT),
            rng_replay: CounterRng::new(config.seed, stream::REPLAY),
            rng_update: CounterRng::new(config.seed, stream::UPDATE),
            window: Default::default(),
            crate_version: env!("CARGO_PKG_VERSION").into(),
            sessions: Vec::new(),
            best_select: None,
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

    /// Write a checkpoint of `kind` (`latest` with the replay buffer, `best` without).
    pub fn save(&self, dir: &Path, kind: &str, with_replay: bool) -> Result<PathBuf> {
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
    pub fn load(dir: &Path, current: &Config) -> Result<Self> {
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
    pub fn policy(&self) -> Policy {
        deployed_policy(&self.sac, &self.sim, &self.config, &self.p, source_commit())
    }
}

/// The learner of a fresh run: its initial weights are drawn from the run seed.
fn new_learner(config: &Config, sim: &SimParams) -> Sac {
    Sac::with_own_state(
        &config.sac,
        sim.actor_obs_dim(),
        sim.command_obs_dim(),
        &mut CounterRng::new(config.seed, stream::INIT),
    )
}

/// Version of the checkpoint format this build writes and reads (`checkpoint_format` in a
/// checkpoint's metadata).
pub const CHECKPOINT_FORMAT_VERSION: u32 = 2;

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

/// The config of the run in `out` as its latest checkpoint holds it: what `train --resume`
/// continues with (the budgets may then be extended).
pub fn run_config(out: &Path) -> Result<Config> {
    if super::members::is_ensemble_run(out) {
        // An ensemble's members hold the checkpoints; the run's own config is its record.
        let path = out.join("config.toml");
        return Config::load(&path)
            .with_context(|| format!("--resume: {} is the ensemble run's config", path.display()));
    }
    let dir = checkpoint_dir(&out.join("ckpt"), "latest")?
        .with_context(|| format!("--resume: {} has no checkpoint", out.display()))?;
    let t = LoadedTensors::read(&dir.join("model.safetensors"))?;
    Ok(checkpoint_meta(&t)?.0)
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
