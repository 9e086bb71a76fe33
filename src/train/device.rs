//! The learner of a training session on the device (`train.learner = "device"`): the host
//! keeps the environments (wherever `backend` puts them), the replay buffer (mirrored into a
//! device ring, `gpu::ring::GpuRing`, as it fills) and every generator. Each update uploads
//! the minibatch indices and the noise the CPU path would draw, in the same order from the
//! same generators, gathers the minibatch on the device and runs `gpu::sac::GpuSac` without
//! waiting; acting runs on the device too (the live actor, the CPU path's noise), and the host
//! reads back the actions each step and the statistics at metrics rows. The host's `Sac` is
//! brought up to date only where the loop reads it: before an evaluation, a selection measure
//! or a checkpoint. A run on one adapter and driver is deterministic and resumes bit for bit;
//! against the CPU learner it differs by f32 rounding (sums in another order), which acting
//! then carries into the data.

use super::metrics::Window;
use crate::config::Config;
use crate::gpu::learner::{buffer, read_f32, LearnerKernels, Op};
use crate::gpu::ring::GpuRing;
use crate::gpu::sac::{GpuActing, GpuSac};
use crate::gpu::GpuContext;
use crate::rng::CounterRng;
use crate::sac::{ReplayBuffer, Sac};
use anyhow::{Context, Result};

/// Updates whose statistics wait on the device at most.
const MAX_STATS_HISTORY: usize = 1024;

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
    /// Updates whose statistics wait in the device's history.
    unread_stats: usize,
    acting: GpuActing,
    act_eps: Vec<f32>,
    eps_next: Vec<f32>,
    eps_pi: Vec<f32>,
    smooth: Vec<f32>,
}

impl DeviceLearner {
    /// `sac` and `replay` uploaded to `config.adapter`'s device for minibatches of
    /// `sac.batch_size`.
    pub fn new(config: &Config, host: &Sac, replay: &ReplayBuffer) -> Result<Self> {
        let adapter = (!config.adapter.is_empty()).then_some(config.adapter.as_str());
        let ctx = GpuContext::open(adapter).context("train.learner = \"device\"")?;
        let k = LearnerKernels::new(&ctx)?;
        let b = config.sac.batch_size;
        // Statistics stay on the device between metrics rows (and syncs), at most
        // MAX_STATS_HISTORY updates of them (one recorded copy each): then they are drained.
        let history = (config.train.log_every_updates as usize).clamp(1, MAX_STATS_HISTORY);
        let sac = GpuSac::with_history(&ctx, &k, host, b, history)?;
        let ring = GpuRing::new(&ctx, replay)?;
        let idx = buffer(&ctx, "minibatch indices", b);
        let gather = ring.gather_ops(&ctx, &k, &idx, &sac.inputs, b)?;
        let smooth = vec![0.0; sac.smooth_noise_len()];
        let acting = sac.acting(&ctx, &k, host, config.train.num_envs)?;
        Ok(DeviceLearner {
            ctx,
            sac,
            ring,
            idx,
            gather,
            idx_host: vec![0; b],
            idx_words: vec![0; b],
            pending: 0,
            unread_stats: 0,
            acting,
            act_eps: vec![0.0; config.train.num_envs * 4],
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
        window: &mut Window,
    ) -> Result<()> {
        anyhow::ensure!(replay.len > 0, "sampling an empty replay buffer");
        if self.unread_stats == self.sac.history_len() {
            self.drain_stats(window)?;
        }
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
        ops.push(self.sac.record_stats_op(self.unread_stats));
        submit(&self.ctx, &ops);
        self.unread_stats += 1;
        self.pending += 1;
        Ok(())
    }

    /// The statistics of the updates since the last drain, recorded into `window` in order
    /// (the CPU path records each as it happens: the same sums).
    pub fn drain_stats(&mut self, window: &mut Window) -> Result<()> {
        if self.unread_stats > 0 {
            for s in self.sac.stats_rows(&self.ctx, self.unread_stats)? {
                window.record_update(&s);
            }
            self.unread_stats = 0;
        }
        Ok(())
    }

    /// Stochastic actions of the live actor on the device for `obs` (one row per
    /// environment), the noise drawn from `rng` as `Sac::sample_actions` draws it.
    pub fn act(&mut self, obs: &[f32], rng: &mut CounterRng, actions: &mut [f32]) -> Result<()> {
        rng.fill_normal(&mut self.act_eps);
        let q = &self.ctx.queue;
        q.write_buffer(&self.acting.obs, 0, bytemuck::cast_slice(obs));
        q.write_buffer(&self.acting.eps, 0, bytemuck::cast_slice(&self.act_eps));
        submit(&self.ctx, &self.acting.ops());
        let a = read_f32(&self.ctx, &self.acting.actions, actions.len())?;
        actions.copy_from_slice(&a);
        Ok(())
    }

    /// The whole host learner made the device's (networks, targets, averaged actor, moments,
    /// step counts, temperature), and the statistics drained into `window`.
    pub fn sync(&mut self, host: &mut Sac, window: &mut Window) -> Result<()> {
        self.drain_stats(window)?;
        if self.pending > 0 {
            self.sac.download(&self.ctx, host, self.pending)?;
            self.pending = 0;
        }
        Ok(())
    }
}

/// Submit `ops` as one command buffer without waiting: the next read waits for them.
fn submit(ctx: &GpuContext, ops: &[&Op]) {
    let mut encoder = ctx
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("device update"),
        });
    crate::gpu::learner::encode(&mut encoder, ops);
    ctx.queue.submit([encoder.finish()]);
}
