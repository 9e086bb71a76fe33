//! The updates of a training session on the device (`train.learner = "device"`): the host
//! keeps the environments (wherever `backend` puts them), the replay buffer (mirrored into a
//! device ring, `gpu::ring::GpuRing`, as it fills) and every generator; each update uploads
//! the minibatch indices and the noise the CPU path would draw, in the same order from the same
//! generators, gathers the minibatch on the device and runs `gpu::sac::GpuSac`. The host's `Sac` is
//! brought up to date only where the loop reads it: its live actor before acting, the whole
//! state before an evaluation, a selection measure or a checkpoint. A run on one adapter and
//! driver is deterministic and resumes bit for bit; against the CPU learner it differs by f32
//! rounding (sums in another order), which acting then carries into the data.

use crate::config::Config;
use crate::gpu::learner::{buffer, read_f32, run, LearnerKernels, Op};
use crate::gpu::ring::GpuRing;
use crate::gpu::sac::GpuSac;
use crate::gpu::GpuContext;
use crate::rng::CounterRng;
use crate::sac::agent::UpdateStats;
use crate::sac::{ReplayBuffer, Sac};
use anyhow::{Context, Result};

/// The device learner of a session and how far the host's copy lags behind it.
pub struct DeviceLearner {
    ctx: GpuContext,
    sac: GpuSac,
    ring: GpuRing,
    /// Minibatch indices (u32) of the next update, and the gathers that read them.
    idx: wgpu::Buffer,
    gather: Vec<Op>,
    idx_host: Vec<usize>,
    idx_words: Vec<u32>,
    /// Updates done on the device since the host's `Sac` was last brought up to date.
    pending: u64,
    /// Whether the host's live actor lags behind.
    actor_stale: bool,
    eps_next: Vec<f32>,
    eps_pi: Vec<f32>,
    smooth: Vec<f32>,
}

impl DeviceLearner {
    /// `sac` and `replay` uploaded to `config.adapter`'s device for minibatches of
    /// `sac.batch_size`.
    pub fn new(config: &Config, sac: &Sac, replay: &ReplayBuffer) -> Result<Self> {
        let adapter = (!config.adapter.is_empty()).then_some(config.adapter.as_str());
        let ctx = GpuContext::open(adapter).context("train.learner = \"device\"")?;
        let k = LearnerKernels::new(&ctx)?;
        let b = config.sac.batch_size;
        let sac = GpuSac::new(&ctx, &k, sac, b)?;
        let ring = GpuRing::new(&ctx, replay)?;
        let idx = buffer(&ctx, "minibatch indices", b);
        let gather = ring.gather_ops(&ctx, &k, &idx, &sac.inputs, b)?;
        let smooth = vec![0.0; sac.smooth_noise_len()];
        Ok(DeviceLearner {
            ctx,
            sac,
            ring,
            idx,
            gather,
            idx_host: vec![0; b],
            idx_words: vec![0; b],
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

    /// The `count` transitions the host just pushed, from slot `first` on, copied to the ring.
    pub fn mirror(&self, replay: &ReplayBuffer, first: usize, count: usize) {
        self.ring.mirror(&self.ctx, replay, first, count);
    }

    /// One update: the minibatch indices drawn from `rng_replay` as `ReplayBuffer::sample`
    /// draws them, gathered from the ring; the noise from `rng_update` as `Sac::update` draws
    /// it (u', the actor's u, the CAPS perturbation), so both generators' states match the
    /// CPU path's.
    pub fn update(
        &mut self,
        replay: &ReplayBuffer,
        rng_replay: &mut CounterRng,
        rng_update: &mut CounterRng,
    ) -> Result<UpdateStats> {
        anyhow::ensure!(replay.len > 0, "sampling an empty replay buffer");
        rng_replay.fill_index(replay.len, &mut self.idx_host);
        for (w, &i) in self.idx_words.iter_mut().zip(&self.idx_host) {
            *w = i as u32;
        }
        self.ctx
            .queue
            .write_buffer(&self.idx, 0, bytemuck::cast_slice(&self.idx_words));
        rng_update.fill_normal(&mut self.eps_next);
        rng_update.fill_normal(&mut self.eps_pi);
        rng_update.fill_normal(&mut self.smooth);
        self.sac
            .write_noise(&self.ctx, &self.eps_next, &self.eps_pi, &self.smooth);
        let mut ops: Vec<&Op> = self.gather.iter().collect();
        ops.extend(self.sac.update_ops());
        run(&self.ctx, &ops)?;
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
