//! The updates of a training session on the device (`train.learner = "device"`): the host
//! keeps the environments (wherever `backend` puts them), the replay buffer and every
//! generator; each update uploads its minibatch and the noise `Sac::update` would draw, in the
//! same order from the same generator, and runs `gpu::sac::GpuSac`. The host's `Sac` is
//! brought up to date only where the loop reads it: its live actor before acting, the whole
//! state before an evaluation, a selection measure or a checkpoint. A run on one adapter and
//! driver is deterministic and resumes bit for bit; against the CPU learner it differs by f32
//! rounding (sums in another order), which acting then carries into the data.

use crate::config::Config;
use crate::gpu::learner::{read_f32, run, LearnerKernels};
use crate::gpu::sac::GpuSac;
use crate::gpu::GpuContext;
use crate::rng::CounterRng;
use crate::sac::agent::UpdateStats;
use crate::sac::{Batch, Sac};
use anyhow::{Context, Result};

/// The device learner of a session and how far the host's copy lags behind it.
pub struct DeviceLearner {
    ctx: GpuContext,
    sac: GpuSac,
    /// Updates done on the device since the host's `Sac` was last brought up to date.
    pending: u64,
    /// Whether the host's live actor lags behind.
    actor_stale: bool,
    eps_next: Vec<f32>,
    eps_pi: Vec<f32>,
    smooth: Vec<f32>,
}

impl DeviceLearner {
    /// `sac` uploaded to `config.adapter`'s device for minibatches of `sac.batch_size`.
    pub fn new(config: &Config, sac: &Sac) -> Result<Self> {
        let adapter = (!config.adapter.is_empty()).then_some(config.adapter.as_str());
        let ctx = GpuContext::open(adapter).context("train.learner = \"device\"")?;
        let k = LearnerKernels::new(&ctx)?;
        let b = config.sac.batch_size;
        let sac = GpuSac::new(&ctx, &k, sac, b)?;
        let smooth = vec![0.0; sac.smooth_noise_len()];
        Ok(DeviceLearner {
            ctx,
            sac,
            pending: 0,
            actor_stale: false,
            eps_next: vec![0.0; b * 4],
            eps_pi: vec![0.0; b * 4],
            smooth,
        })
    }

    /// The adapter's name.
    pub fn adapter(&self) -> &str {
        &self.ctx.info.name
    }

    /// One update from `batch`, its noise drawn from `rng` as `Sac::update` draws it (u', the
    /// actor's u, the CAPS perturbation), so the generator's state matches the CPU path's.
    pub fn update(&mut self, batch: &Batch, rng: &mut CounterRng) -> Result<UpdateStats> {
        rng.fill_normal(&mut self.eps_next);
        rng.fill_normal(&mut self.eps_pi);
        rng.fill_normal(&mut self.smooth);
        self.sac.write_batch(&self.ctx, batch);
        self.sac
            .write_noise(&self.ctx, &self.eps_next, &self.eps_pi, &self.smooth);
        run(&self.ctx, &self.sac.update_ops())?;
        self.pending += 1;
        self.actor_stale = true;
        self.sac.stats(&self.ctx)
    }

    /// The host's live actor (what acting samples from) made the device's.
    pub fn sync_actor(&mut self, host: &mut Sac) -> Result<()> {
        if self.actor_stale {
            host.actor.params =
                read_f32(&self.ctx, self.sac.actor_params(), host.actor.params.len())?;
            self.actor_stale = false;
        }
        Ok(())
    }

    /// The whole host learner made the device's (networks, targets, averaged actor, moments,
    /// step counts, temperature).
    pub fn sync(&mut self, host: &mut Sac) -> Result<()> {
        if self.pending > 0 {
            self.sac.download(&self.ctx, host, self.pending)?;
            self.pending = 0;
            self.actor_stale = false;
        }
        Ok(())
    }
}
