//! The replay ring in device buffers: [`GpuRing`] holds `sac::ReplayBuffer`'s arrays in its
//! layout (the next observation stored as its newest error and extra values only; rewards and
//! terminations in one buffer), receives the rows the host pushed ([`GpuRing::mirror`]) or
//! the environment batch's rows pushed on the device ([`GpuRing::push_ops`]), gathers a
//! minibatch by indices into a [`GpuBatch`] on the device, the next observation rebuilt from
//! the stored one as `ReplayBuffer::gather` does ([`GpuRing::gather_ops`]), and is read back
//! for checkpoints ([`GpuRing::download`]).

use super::learner::{buffer, read_f32, LearnerKernels, Op};
use super::resident::{ParamOp, Push, ResidentKernels, ResidentParams};
use super::sac::GpuBatch;
use super::GpuContext;
use crate::sac::ReplayBuffer;
use anyhow::{bail, Result};

/// `ReplayBuffer`'s arrays on the device, capacity and widths fixed.
pub struct GpuRing {
    capacity: usize,
    obs_dim: usize,
    tail_dim: usize,
    critic_dim: usize,
    obs: wgpu::Buffer,
    next_tail: wgpu::Buffer,
    critic_obs: wgpu::Buffer,
    next_critic_obs: wgpu::Buffer,
    actions: wgpu::Buffer,
    /// Rewards `[capacity]`, then terminations as 0/1 `[capacity]`.
    outcome: wgpu::Buffer,
}

impl GpuRing {
    /// A ring of `host`'s capacity and widths holding `host`'s rows. Refused, with the largest
    /// capacity that fits, where its widest array exceeds the adapter's storage binding limit.
    pub fn new(ctx: &GpuContext, host: &ReplayBuffer) -> Result<Self> {
        let (cap, h, t, c) = (
            host.capacity,
            host.obs_dim,
            host.tail_dim(),
            host.critic_dim,
        );
        let limits = ctx.device.limits();
        let limit = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        let widest = 4 * h.max(c) as u64;
        if cap as u64 * widest > limit {
            bail!(
                "sac.buffer_size = {cap}: the device replay ring's observations need {} bytes, the adapter binds at most {limit}; the largest buffer that fits is {} transitions",
                cap as u64 * widest,
                limit / widest
            );
        }
        let ring = GpuRing {
            capacity: cap,
            obs_dim: h,
            tail_dim: t,
            critic_dim: c,
            obs: buffer(ctx, "ring o", cap * h),
            next_tail: buffer(ctx, "ring o' tail", cap * t),
            critic_obs: buffer(ctx, "ring o_c", cap * c),
            next_critic_obs: buffer(ctx, "ring o_c'", cap * c),
            actions: buffer(ctx, "ring u", cap * 4),
            outcome: buffer(ctx, "ring r, terminated", 2 * cap),
        };
        ring.mirror(ctx, host, 0, host.len);
        Ok(ring)
    }

    /// Copy `count` of `host`'s slots from `first` on (wrapping at the capacity) to the device.
    pub fn mirror(&self, ctx: &GpuContext, host: &ReplayBuffer, first: usize, count: usize) {
        let mut at = first % self.capacity.max(1);
        let mut left = count.min(self.capacity);
        while left > 0 {
            let n = left.min(self.capacity - at);
            let rows = at..at + n;
            let put = |buf: &wgpu::Buffer, data: &[f32], width: usize| {
                let part = &data[rows.start * width..rows.end * width];
                ctx.queue.write_buffer(
                    buf,
                    (4 * rows.start * width) as u64,
                    bytemuck::cast_slice(part),
                );
            };
            put(&self.obs, &host.obs, self.obs_dim);
            put(&self.next_tail, &host.next_tail, self.tail_dim);
            put(&self.critic_obs, &host.critic_obs, self.critic_dim);
            put(
                &self.next_critic_obs,
                &host.next_critic_obs,
                self.critic_dim,
            );
            put(&self.actions, &host.actions, 4);
            put(&self.outcome, &host.rewards, 1);
            let terminated: Vec<f32> = host.flags[rows.clone()]
                .iter()
                .map(|f| f32::from(f & 1))
                .collect();
            put_at(ctx, &self.outcome, self.capacity + rows.start, &terminated);
            left -= n;
            at = (at + n) % self.capacity;
        }
    }

    /// The gathers of `rows` slots named by `idx` (u32) into `batch`: o, o_c, u, r, terminated,
    /// o_c', and o' as o's history shifted by one entry followed by the stored tail.
    pub fn gather_ops(
        &self,
        ctx: &GpuContext,
        k: &LearnerKernels,
        idx: &wgpu::Buffer,
        batch: &GpuBatch,
        rows: usize,
    ) -> Result<Vec<Op>> {
        let (h, t, c) = (
            self.obs_dim as u32,
            self.tail_dim as u32,
            self.critic_dim as u32,
        );
        let r = rows as u32;
        let cap = self.capacity as u32;
        // (source, destination, columns, first source column, source stride, destination
        // stride, first destination column).
        let whole = |src, dst, w: u32| (src, dst, w, 0, w, w, 0);
        let parts = [
            whole(&self.obs, &batch.obs, h),
            whole(&self.critic_obs, &batch.critic_obs, c),
            whole(&self.actions, &batch.actions, 4),
            whole(&self.outcome, &batch.rewards, 1),
            (&self.outcome, &batch.terminated, 1, cap, 1, 1, 0),
            whole(&self.next_critic_obs, &batch.next_critic_obs, c),
            // o'[0..h - t] = o[3..h - t + 3] (the history shifted), o'[h - t..h] = the tail.
            (&self.obs, &batch.next_obs, h - t, 3, h, h, 0),
            (&self.next_tail, &batch.next_obs, t, 0, t, h, h - t),
        ];
        parts
            .into_iter()
            .map(
                |(src, dst, cols, src_col, src_stride, dst_stride, dst_col)| {
                    k.gather(
                        ctx,
                        (idx, src, dst),
                        r,
                        (cols, src_col, src_stride),
                        (dst_stride, dst_col),
                    )
                },
            )
            .collect()
    }
}

impl GpuRing {
    /// The ops that push one environment step into the ring, from the slot their
    /// [`ParamOp::set_head`] names: `(before, after)` the step. `obs` and `info` are the
    /// environment batch's observation and step-info buffers (`envs` rows), `actions` the
    /// policy's actions it steps with.
    pub fn push_ops(
        &self,
        ctx: &GpuContext,
        (lk, rk): (&LearnerKernels, &ResidentKernels),
        envs: usize,
        obs: &wgpu::Buffer,
        info: &wgpu::Buffer,
        actions: &wgpu::Buffer,
    ) -> Result<(ParamOp, ParamOp)> {
        let p = ResidentParams {
            envs: envs as u32,
            obs_dim: self.obs_dim as u32,
            tail_dim: self.tail_dim as u32,
            critic_dim: self.critic_dim as u32,
            capacity: self.capacity as u32,
            ..Default::default()
        };
        let before = rk.push(
            ctx,
            lk,
            (Push::BeforeStep, p),
            obs,
            actions,
            [&self.obs, &self.critic_obs, &self.actions],
        )?;
        let after = rk.push(
            ctx,
            lk,
            (Push::AfterStep, p),
            obs,
            info,
            [&self.next_tail, &self.next_critic_obs, &self.outcome],
        )?;
        Ok((before, after))
    }

    /// The ring's first `host.len` slots read into `host`'s arrays (its flags, which the ring
    /// does not hold beyond the terminations, are the host's).
    pub fn download(&self, ctx: &GpuContext, host: &mut ReplayBuffer) -> Result<()> {
        let n = host.len;
        host.obs = read_f32(ctx, &self.obs, n * self.obs_dim)?;
        host.next_tail = read_f32(ctx, &self.next_tail, n * self.tail_dim)?;
        host.critic_obs = read_f32(ctx, &self.critic_obs, n * self.critic_dim)?;
        host.next_critic_obs = read_f32(ctx, &self.next_critic_obs, n * self.critic_dim)?;
        host.actions = read_f32(ctx, &self.actions, n * 4)?;
        host.rewards = read_f32(ctx, &self.outcome, n)?;
        anyhow::ensure!(
            host.flags.len() == n,
            "the host's replay flags hold {} slots, the ring {n}",
            host.flags.len()
        );
        Ok(())
    }
}

/// Write `data` at element `at` of `buf`.
fn put_at(ctx: &GpuContext, buf: &wgpu::Buffer, at: usize, data: &[f32]) {
    ctx.queue
        .write_buffer(buf, (4 * at) as u64, bytemuck::cast_slice(data));
}
