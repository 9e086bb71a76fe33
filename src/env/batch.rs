//! The batched environment API every consumer uses (learner, evaluator, benchmarks), and its
//! CPU reference implementation, which steps environments in parallel with rayon.
//!
//! Buffers are flat structure-of-arrays `f32` (row `i` is environment `i`), owned by the
//! caller in a [`StepOut`] so a step allocates nothing.

use super::kernel::{env_reset, env_step, EnvOut, EnvSlot};
use super::observe::CRITIC_OBS_DIM;
use super::params::SimParams;
use super::state::{EnvState, EpisodeParams, StepInfo};
use crate::config::Config;
use rayon::prelude::*;

/// Width of an action.
pub const ACT_DIM: usize = 4;

/// What a batched step can refuse. A refused step changes no state.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvError {
    /// The action buffer is not `num_envs * 4` long.
    #[error("action buffer has {got} values, expected num_envs x 4 = {expected}")]
    ActionLength {
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// An action value is NaN or infinite.
    #[error("action of environment {env}, channel {channel} is {value}: actions must be finite")]
    NonFiniteAction {
        /// Environment index.
        env: usize,
        /// Action channel 0..4.
        channel: usize,
        /// The value.
        value: f32,
    },
    /// The device failed (GPU backends).
    #[error("device error: {0}")]
    Device(String),
    /// The output buffers were made for another batch.
    #[error("StepOut was made for {got} environments, this batch has {expected}")]
    OutputShape {
        /// Batch size.
        expected: usize,
        /// Size of the buffers.
        got: usize,
    },
}

/// Outputs of a reset or step, one row per environment.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOut {
    /// Number of environments.
    pub num_envs: usize,
    /// Width of an actor observation, 3 H.
    pub actor_dim: usize,
    /// Actor observations after any auto-reset, `[N, 3H]`.
    pub actor_obs: Vec<f32>,
    /// Critic observations after any auto-reset, `[N, 9]`.
    pub critic_obs: Vec<f32>,
    /// Actor observations the step reached, before any reset, `[N, 3H]` (the transition's s').
    pub final_actor_obs: Vec<f32>,
    /// Critic observations the step reached, before any reset, `[N, 9]`.
    pub final_critic_obs: Vec<f32>,
    /// Reward, flags and metrics per environment (zeroed by a reset).
    pub info: Vec<StepInfo>,
}

impl StepOut {
    /// Zeroed buffers for `num_envs` environments of `sim`.
    pub fn new(num_envs: usize, sim: &SimParams) -> Self {
        let actor_dim = sim.actor_obs_dim();
        StepOut {
            num_envs,
            actor_dim,
            actor_obs: vec![0.0; num_envs * actor_dim],
            critic_obs: vec![0.0; num_envs * CRITIC_OBS_DIM],
            final_actor_obs: vec![0.0; num_envs * actor_dim],
            final_critic_obs: vec![0.0; num_envs * CRITIC_OBS_DIM],
            info: vec![StepInfo::default(); num_envs],
        }
    }

    /// Actor observation of environment `i`.
    pub fn actor(&self, i: usize) -> &[f32] {
        &self.actor_obs[i * self.actor_dim..(i + 1) * self.actor_dim]
    }

    /// Critic observation of environment `i`.
    pub fn critic(&self, i: usize) -> &[f32] {
        &self.critic_obs[i * CRITIC_OBS_DIM..(i + 1) * CRITIC_OBS_DIM]
    }
}

/// Everything a batch needs to continue exactly where it was (checkpoints).
#[derive(Clone, Debug, PartialEq)]
pub struct EnvSnapshot {
    /// Run seed of the draws.
    pub seed: u32,
    /// Per-environment state.
    pub states: Vec<EnvState>,
    /// Per-environment episode parameters.
    pub episodes: Vec<EpisodeParams>,
    /// History rings, `[N, 3H]`.
    pub history: Vec<f32>,
}

/// A batch of environments stepped together.
pub trait BatchedEnv {
    /// Copy the batch's state out.
    fn snapshot(&self) -> Result<EnvSnapshot, EnvError>;
    /// Continue from a snapshot of a batch of the same size and config.
    fn restore(&mut self, snap: &EnvSnapshot) -> Result<(), EnvError>;
    /// Which backend this is, for logs.
    fn backend_name(&self) -> String;
    /// Number of environments.
    fn num_envs(&self) -> usize;
    /// The shared constants.
    fn sim(&self) -> &SimParams;
    /// Reset every environment to episode 0 of `seed`; writes the first observations.
    fn reset(&mut self, seed: u32, out: &mut StepOut) -> Result<(), EnvError>;
    /// Step every environment with `actions` (`[N, 4]`, normalised to `[-1, 1]`).
    fn step(&mut self, actions: &[f32], out: &mut StepOut) -> Result<(), EnvError>;
    /// The batch as `Any`, for a caller that can use a particular backend's buffers (the
    /// device learner with `gpu::GpuEnv`).
    fn as_any(&self) -> &dyn std::any::Any;
}

/// Check an action buffer before anything is changed.
pub fn check_actions(num_envs: usize, actions: &[f32]) -> Result<(), EnvError> {
    if actions.len() != num_envs * ACT_DIM {
        return Err(EnvError::ActionLength {
            expected: num_envs * ACT_DIM,
            got: actions.len(),
        });
    }
    if let Some(i) = actions.iter().position(|a| !a.is_finite()) {
        return Err(EnvError::NonFiniteAction {
            env: i / ACT_DIM,
            channel: i % ACT_DIM,
            value: actions[i],
        });
    }
    Ok(())
}

/// The CPU reference batch.
pub struct CpuEnv {
    sim: SimParams,
    /// Per-environment dynamic state.
    pub states: Vec<EnvState>,
    /// Per-environment episode parameters.
    pub episodes: Vec<EpisodeParams>,
    /// Per-environment noisy error history rings, `[N, 3H]` (`EnvState::hist_head` is the
    /// oldest slot; the actor observation is the ring unrolled).
    pub history: Vec<f32>,
    /// Own pool for an explicit thread count; `None` shares rayon's global pool (so the
    /// environments and the learner's threads do not compete for the same cores).
    pool: Option<rayon::ThreadPool>,
}

/// Host bytes one environment of `sim` takes: its state, episode and history in a batch, its
/// rows of a [`StepOut`] and of an action buffer.
pub fn bytes_per_env(sim: &SimParams) -> usize {
    std::mem::size_of::<EnvState>()
        + std::mem::size_of::<EpisodeParams>()
        + std::mem::size_of::<StepInfo>()
        + 4 * (sim.history_dim() + 2 * (sim.actor_obs_dim() + CRITIC_OBS_DIM) + ACT_DIM)
}

/// Refuse a batch of `num_envs` environments whose host buffers exceed the available memory.
pub fn ensure_batch_fits(num_envs: usize, sim: &SimParams) -> anyhow::Result<()> {
    crate::memory::ensure_fits(
        &format!("a batch of {num_envs} environments"),
        num_envs as u128 * bytes_per_env(sim) as u128,
    )
}

/// Environments per rayon task: enough to amortise scheduling.
const CHUNK: usize = 64;

impl CpuEnv {
    /// `num_envs` environments of a validated config, stepped on `threads` threads
    /// (`None`: all cores).
    pub fn new(config: &Config, num_envs: usize, threads: Option<usize>) -> anyhow::Result<Self> {
        anyhow::ensure!(num_envs >= 1, "num_envs = 0: must be at least 1");
        let sim = SimParams::from_config(config);
        ensure_batch_fits(num_envs, &sim)?;
        let pool = match threads {
            Some(t) => Some(rayon::ThreadPoolBuilder::new().num_threads(t).build()?),
            None => None,
        };
        let (s, e) = super::kernel::reset_env(&sim, 0, 0);
        Ok(CpuEnv {
            history: vec![0.0; num_envs * sim.history_dim()],
            states: vec![s; num_envs],
            episodes: vec![e; num_envs],
            sim,
            pool,
        })
    }

    /// Threads this batch steps on.
    pub fn threads(&self) -> usize {
        self.pool
            .as_ref()
            .map_or_else(rayon::current_num_threads, |p| p.current_num_threads())
    }

    fn install<R: Send>(pool: &Option<rayon::ThreadPool>, f: impl FnOnce() -> R + Send) -> R {
        match pool {
            Some(p) => p.install(f),
            None => f(),
        }
    }

    fn check_out(&self, out: &StepOut) -> Result<(), EnvError> {
        if out.num_envs != self.num_envs() || out.actor_dim != self.sim.actor_obs_dim() {
            return Err(EnvError::OutputShape {
                expected: self.num_envs(),
                got: out.num_envs,
            });
        }
        Ok(())
    }
}

impl BatchedEnv for CpuEnv {
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }

    fn snapshot(&self) -> Result<EnvSnapshot, EnvError> {
        Ok(EnvSnapshot {
            seed: self.sim.seed,
            states: self.states.clone(),
            episodes: self.episodes.clone(),
            history: self.history.clone(),
        })
    }

    fn restore(&mut self, snap: &EnvSnapshot) -> Result<(), EnvError> {
        if snap.states.len() != self.num_envs() || snap.history.len() != self.history.len() {
            return Err(EnvError::OutputShape {
                expected: self.num_envs(),
                got: snap.states.len(),
            });
        }
        self.sim.seed = snap.seed;
        self.states.clone_from(&snap.states);
        self.episodes.clone_from(&snap.episodes);
        self.history.clone_from(&snap.history);
        Ok(())
    }

    fn backend_name(&self) -> String {
        format!("cpu reference ({} threads)", self.threads())
    }

    fn num_envs(&self) -> usize {
        self.states.len()
    }

    fn sim(&self) -> &SimParams {
        &self.sim
    }

    fn reset(&mut self, seed: u32, out: &mut StepOut) -> Result<(), EnvError> {
        self.check_out(out)?;
        self.sim.seed = seed;
        let sim = self.sim;
        let (hd, h) = (sim.history_dim(), sim.actor_obs_dim());
        let CpuEnv {
            states,
            episodes,
            history,
            pool,
            ..
        } = self;
        Self::install(pool, || {
            (
                states.par_iter_mut(),
                episodes.par_iter_mut(),
                history.par_chunks_mut(hd),
                out.actor_obs.par_chunks_mut(h),
                out.critic_obs.par_chunks_mut(CRITIC_OBS_DIM),
            )
                .into_par_iter()
                .with_min_len(CHUNK)
                .enumerate()
                .for_each(|(i, (state, ep, hist, a, c))| {
                    env_reset(&sim, i as u32, 0, &mut EnvSlot { state, ep, hist }, a, c)
                });
        });
        out.final_actor_obs.copy_from_slice(&out.actor_obs);
        out.final_critic_obs.copy_from_slice(&out.critic_obs);
        out.info.fill(StepInfo::default());
        Ok(())
    }

    fn step(&mut self, actions: &[f32], out: &mut StepOut) -> Result<(), EnvError> {
        self.check_out(out)?;
        check_actions(self.num_envs(), actions)?;
        let sim = self.sim;
        let (hd, h) = (sim.history_dim(), sim.actor_obs_dim());
        let CpuEnv {
            states,
            episodes,
            history,
            pool,
            ..
        } = self;
        let StepOut {
            actor_obs,
            critic_obs,
            final_actor_obs,
            final_critic_obs,
            info,
            ..
        } = out;
        Self::install(pool, || {
            (
                states.par_iter_mut(),
                episodes.par_iter_mut(),
                history.par_chunks_mut(hd),
                actions.par_chunks(ACT_DIM),
                actor_obs.par_chunks_mut(h),
                critic_obs.par_chunks_mut(CRITIC_OBS_DIM),
                final_actor_obs.par_chunks_mut(h),
                final_critic_obs.par_chunks_mut(CRITIC_OBS_DIM),
                info.par_iter_mut(),
            )
                .into_par_iter()
                .with_min_len(CHUNK)
                .enumerate()
                .for_each(|(i, (state, ep, hist, a, ao, co, fao, fco, inf))| {
                    let out = EnvOut {
                        actor_obs: ao,
                        critic_obs: co,
                        final_actor_obs: fao,
                        final_critic_obs: fco,
                        info: inf,
                    };
                    env_step(
                        &sim,
                        i as u32,
                        EnvSlot { state, ep, hist },
                        [a[0], a[1], a[2], a[3]],
                        out,
                    );
                });
        });
        Ok(())
    }
}
