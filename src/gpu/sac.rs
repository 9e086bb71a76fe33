//! The whole SAC update on the device: [`GpuSac`] holds the learner's state (actor, averaged
//! actor, twin critics and their targets, log alpha, every Adam moment and step count) in
//! device buffers and records [`crate::sac::Sac::update`] as one sequence of dispatches over a
//! minibatch in device buffers, in the CPU update's order and with its equations:
//!
//! 1. u' ~ pi(. | o'), y = r + gamma (1 - terminated) (min_k Q'_k(o_c', u') - alpha log pi(u' | o'));
//! 2. one Adam step per critic on mean (Q_k(o_c, u) - y)^2;
//! 3. the actor loss mean(alpha log pi(u | o) - min_k Q_k(o_c, u)) + L_T + L_S through the
//!    updated critics' action inputs, one Adam step;
//! 4. the temperature: L_alpha = -log(alpha) mean(log pi + target_entropy), one Adam step;
//! 5. Polyak averages of the target critics and of the deployed actor.
//!
//! The noise the update draws (u', the actor's reparameterisation, the CAPS perturbation) is
//! read from [`GpuNoise`]; the statistics of [`crate::sac::agent::UpdateStats`] land in a
//! small buffer that a caller reads when it wants them. `tests/integration/gpu_learner.rs`
//! checks one and several updates against `Sac::update` from the same weights, minibatch and noise.

use super::learner::{
    buffer, buffer_from, read_f32, GpuMlp, LearnerKernels, Op, PassOptions, SquashBuffers,
};
use super::GpuContext;
use crate::env::CRITIC_OBS_DIM;
use crate::nn::Adam;
use crate::sac::agent::{Sac, UpdateStats};
use crate::sac::squash::ACT;
use anyhow::{ensure, Result};
use bytemuck::{Pod, Zeroable};

crate::gpu_shared! {
    /// One step of `shaders/sac.wgsl`: sizes, strides and the scalars it needs.
    #[repr(C)]
    #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
    pub struct SacParams {
        /// Rows of the job (`smooth_main`: the CAPS rows n).
        pub rows: u32,
        /// Invocations per row of the 2-D dispatch grid.
        pub row_width: u32,
        /// `copy_cols_main`: columns copied.
        pub cols: u32,
        /// `copy_cols_main`: row stride of the source, elements.
        pub src_stride: u32,
        /// `copy_cols_main`: first source column.
        pub src_col: u32,
        /// `copy_cols_main`: row stride of the destination.
        pub dst_stride: u32,
        /// `copy_cols_main`: first destination column (a multiple of the stride skips rows).
        pub dst_col: u32,
        /// `copy_cols_main`: 1 adds; `reduce_main`: 1 sums squared differences.
        pub mode: u32,
        /// `reduce_main`: the output element.
        pub slot: u32,
        /// `smooth_main`: the minibatch rows B before the CAPS rows.
        pub batch_rows: u32,
        /// `smooth_main`: the CAPS temporal weight lambda_T.
        pub lambda_t: f32,
        /// `smooth_main`: the CAPS spatial weight lambda_S.
        pub lambda_s: f32,
        /// Discount gamma.
        pub gamma: f32,
        /// A factor: the copy's, -1 / B for `min_q_grad_main`, the reduction's.
        pub scale: f32,
        /// `reduce_main`: added after scaling.
        pub offset: f32,
        /// The minibatch size B, as f32.
        pub batch: f32,
    }
}

/// Where `shaders/sac.wgsl` and [`GpuSac::stats`] keep each statistic of an update.
pub mod stat {
    /// Mean squared TD error of Q1.
    pub const Q1_LOSS: u32 = 0;
    /// Mean squared TD error of Q2.
    pub const Q2_LOSS: u32 = 1;
    /// Mean Q1(o_c, u).
    pub const Q_MEAN: u32 = 2;
    /// mean(alpha log pi - min Q).
    pub const ACTOR: u32 = 3;
    /// L_T + L_S.
    pub const SMOOTH: u32 = 4;
    /// The temperature the update used.
    pub const ALPHA: u32 = 5;
    /// Mean log pi of the fresh actions.
    pub const LOG_PI: u32 = 6;
    /// Slots.
    pub const LEN: usize = 8;
}

/// `UpdateStats` from the slots of [`stat`].
fn unpack_stats(v: &[f32]) -> UpdateStats {
    let at = |i: u32| v[i as usize];
    UpdateStats {
        q1_loss: at(stat::Q1_LOSS),
        q2_loss: at(stat::Q2_LOSS),
        q_mean: at(stat::Q_MEAN),
        actor_loss: at(stat::ACTOR) + at(stat::SMOOTH),
        smooth_loss: at(stat::SMOOTH),
        alpha: at(stat::ALPHA),
        log_pi: at(stat::LOG_PI),
    }
}

/// The update's kernels: the shared declarations, then `shaders/sac.wgsl`.
pub const SAC_WGSL: &str = kernel_source!("sac.wgsl");

/// The minibatch in device buffers, in [`crate::sac::replay::Batch`]'s layouts.
pub struct GpuBatch {
    /// o, `[B, D]`.
    pub obs: wgpu::Buffer,
    /// o_c, `[B, 9]`.
    pub critic_obs: wgpu::Buffer,
    /// u, `[B, 4]`.
    pub actions: wgpu::Buffer,
    /// r, `[B]`.
    pub rewards: wgpu::Buffer,
    /// 1 where terminated, `[B]`.
    pub terminated: wgpu::Buffer,
    /// o', `[B, D]`.
    pub next_obs: wgpu::Buffer,
    /// o_c', `[B, 9]`.
    pub next_critic_obs: wgpu::Buffer,
}

/// The standard normal draws of one update, in the order `Sac::update` draws them.
pub struct GpuNoise {
    /// For u' ~ pi(. | o'), `[B, 4]`.
    pub next: wgpu::Buffer,
    /// For the actor loss's u ~ pi(. | o), `[B, 4]`.
    pub pi: wgpu::Buffer,
    /// For the CAPS perturbation o + sigma_S n, `[n, D]` (n: the smoothness rows).
    pub smooth: wgpu::Buffer,
}

/// One network's trainable state on the device: parameters, gradient, Adam moments and step count.
struct Trained {
    params: wgpu::Buffer,
    grad: wgpu::Buffer,
    m: wgpu::Buffer,
    v: wgpu::Buffer,
    step: wgpu::Buffer,
    len: usize,
}

impl Trained {
    fn new(ctx: &GpuContext, k: &LearnerKernels, params: &[f32], opt: &Adam) -> Result<Self> {
        Ok(Trained {
            params: buffer_from(ctx, "sac params", params),
            grad: buffer(ctx, "sac grad", params.len()),
            m: buffer_from(ctx, "adam m", &opt.m),
            v: buffer_from(ctx, "adam v", &opt.v),
            step: k.adam_step_count(ctx, opt)?,
            len: params.len(),
        })
    }

    /// The Adam step count advanced, then the step.
    fn step_ops(&self, ctx: &GpuContext, k: &LearnerKernels, opt: &Adam) -> Result<[Op; 2]> {
        Ok([
            k.adam_tick(ctx, &self.step),
            k.adam(
                ctx,
                opt,
                (&self.params, &self.grad),
                (&self.m, &self.v),
                &self.step,
                self.len as u32,
            )?,
        ])
    }

    /// Parameters and moments read back into `params` and `opt` (its step count advanced by `steps`).
    fn download(
        &self,
        ctx: &GpuContext,
        params: &mut Vec<f32>,
        opt: &mut Adam,
        steps: u64,
    ) -> Result<()> {
        *params = read_f32(ctx, &self.params, self.len)?;
        opt.m = read_f32(ctx, &self.m, self.len)?;
        opt.v = read_f32(ctx, &self.v, self.len)?;
        opt.t += steps;
        Ok(())
    }
}

/// One critic: the network, its target, and its three passes (the target on the next
/// inputs, the TD step on the minibatch, the actor loss's on the fresh actions).
struct GpuCritic {
    net: Trained,
    target: wgpu::Buffer,
    next: GpuMlp,
    td: GpuMlp,
    pi: GpuMlp,
}

/// Acting on the device: the live actor's stochastic actions for `rows` observations, as
/// `Sac::sample_actions` (forward, then the squashed sample with the given noise).
pub struct GpuActing {
    /// Rows (environments).
    pub rows: usize,
    /// The observations `[rows, D]`: write them before [`Self::ops`].
    pub obs: wgpu::Buffer,
    /// The standard normal noise `[rows, 4]`: write it before [`Self::ops`].
    pub eps: wgpu::Buffer,
    /// The actions `[rows, 4]` after [`Self::ops`].
    pub actions: wgpu::Buffer,
    ops: Vec<Op>,
}

impl GpuActing {
    /// The forward pass and the sample.
    pub fn ops(&self) -> Vec<&Op> {
        self.ops.iter().collect()
    }
}

/// The SAC learner's state and its update, recorded once for a minibatch of `batch` rows.
pub struct GpuSac {
    /// Minibatch rows B.
    pub batch: usize,
    /// The minibatch the update reads: write it before running [`Self::update_ops`].
    pub inputs: GpuBatch,
    /// The update's noise: write it (or draw it on the device) before each update.
    pub noise: GpuNoise,
    actor: Trained,
    actor_avg: wgpu::Buffer,
    log_alpha: Trained,
    q1: GpuCritic,
    q2: GpuCritic,
    stats: wgpu::Buffer,
    history: wgpu::Buffer,
    record: Vec<Op>,
    ops: Vec<Op>,
    obs_dim: usize,
    smooth_rows: usize,
}

/// The columns `[o_c, o[d - extra..d], u]` of a critic's input assembled from their buffers.
#[allow(clippy::too_many_arguments)]
fn critic_input_ops(
    ctx: &GpuContext,
    s: &SacKernels,
    (critic_obs, obs, actions): (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer),
    dst: &wgpu::Buffer,
    rows: usize,
    obs_dim: usize,
    extra: usize,
) -> Result<Vec<Op>> {
    let width = CRITIC_OBS_DIM + extra + ACT;
    let mut ops = vec![s.copy(
        ctx,
        (critic_obs, dst),
        rows,
        (CRITIC_OBS_DIM, 0, CRITIC_OBS_DIM),
        (width, 0),
        false,
        1.0,
    )?];
    if extra > 0 {
        ops.push(s.copy(
            ctx,
            (obs, dst),
            rows,
            (extra, obs_dim - extra, obs_dim),
            (width, CRITIC_OBS_DIM),
            false,
            1.0,
        )?);
    }
    ops.push(s.copy(
        ctx,
        (actions, dst),
        rows,
        (ACT, 0, ACT),
        (width, CRITIC_OBS_DIM + extra),
        false,
        1.0,
    )?);
    Ok(ops)
}

/// The compiled kernels of `shaders/sac.wgsl`.
struct SacKernels<'a> {
    k: &'a LearnerKernels,
    copy_cols: super::learner::Kernel,
    td_target: super::learner::Kernel,
    td_grad: super::learner::Kernel,
    min_q_grad: super::learner::Kernel,
    smooth: super::learner::Kernel,
    reduce: super::learner::Kernel,
}

impl<'a> SacKernels<'a> {
    fn new(ctx: &GpuContext, k: &'a LearnerKernels) -> Result<Self> {
        let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let c = |entry: &str, n: usize| {
            super::learner::compile(&ctx.device, SAC_WGSL, entry, &vec![false; n])
        };
        let s = SacKernels {
            k,
            copy_cols: c("copy_cols_main", 2),
            td_target: c("td_target_main", 8),
            td_grad: c("td_grad_main", 3),
            min_q_grad: c("min_q_grad_main", 8),
            smooth: c("smooth_main", 3),
            reduce: c("reduce_main", 3),
        };
        if let Some(e) = pollster::block_on(scope.pop()) {
            anyhow::bail!(
                "compiling the SAC kernels on {} failed: {e:?}",
                ctx.info.name
            );
        }
        Ok(s)
    }

    /// An op of `n` invocations on the 2-D grid.
    fn op(
        &self,
        ctx: &GpuContext,
        kernel: &super::learner::Kernel,
        n: usize,
        p: SacParams,
        bufs: &[&wgpu::Buffer],
    ) -> Result<Op> {
        let (groups, row_width) = self.k.grid(n as u32)?;
        let p = SacParams { row_width, ..p };
        Ok(self.k.op(ctx, kernel, bytemuck::bytes_of(&p), bufs, groups))
    }

    /// `dst[r, dst_col + j] (+)= scale src[r, src_col + j]`, `src_cols = (cols, src_col,
    /// src_stride)`, `dst_at = (dst_stride, dst_col)`.
    #[allow(clippy::too_many_arguments)]
    fn copy(
        &self,
        ctx: &GpuContext,
        (src, dst): (&wgpu::Buffer, &wgpu::Buffer),
        rows: usize,
        (cols, src_col, src_stride): (usize, usize, usize),
        (dst_stride, dst_col): (usize, usize),
        add: bool,
        scale: f32,
    ) -> Result<Op> {
        let p = SacParams {
            rows: rows as u32,
            cols: cols as u32,
            src_stride: src_stride as u32,
            src_col: src_col as u32,
            dst_stride: dst_stride as u32,
            dst_col: dst_col as u32,
            mode: u32::from(add),
            scale,
            ..Default::default()
        };
        self.op(ctx, &self.copy_cols, rows * cols, p, &[src, dst])
    }

    /// `out[slot] = scale sum_i f_i + offset` over `rows` (f = (a - b)^2 with `squared`, else a).
    #[allow(clippy::too_many_arguments)]
    fn reduce(
        &self,
        ctx: &GpuContext,
        (a, b, out): (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer),
        rows: usize,
        squared: bool,
        slot: u32,
        scale: f32,
        offset: f32,
    ) -> Op {
        let p = SacParams {
            rows: rows as u32,
            mode: u32::from(squared),
            slot,
            scale,
            offset,
            ..Default::default()
        };
        self.k.op(
            ctx,
            &self.reduce,
            bytemuck::bytes_of(&p),
            &[a, b, out],
            (1, 1),
        )
    }
}

impl GpuSac {
    /// `sac`'s state uploaded and its update recorded for minibatches of `batch` rows.
    pub fn new(ctx: &GpuContext, k: &LearnerKernels, sac: &Sac, batch: usize) -> Result<Self> {
        Self::with_history(ctx, k, sac, batch, 1)
    }

    /// [`Self::new`] with room on the device for the statistics of `history` updates
    /// ([`Self::record_stats_op`], [`Self::stats_rows`]): updates can run without a read each.
    pub fn with_history(
        ctx: &GpuContext,
        k: &LearnerKernels,
        sac: &Sac,
        batch: usize,
        history: usize,
    ) -> Result<Self> {
        ensure!(history > 0, "a statistics history needs at least one row");
        let s = SacKernels::new(ctx, k)?;
        let h = sac.hyper;
        let d = sac.actor.input_dim();
        let extra = h.critic_extra;
        ensure!(batch > 0, "a minibatch needs at least one row");
        let n = if h.smooth.is_on() {
            h.smooth.rows.min(batch)
        } else {
            0
        };
        let b = batch;
        let inputs = GpuBatch {
            obs: buffer(ctx, "o", b * d),
            critic_obs: buffer(ctx, "o_c", b * CRITIC_OBS_DIM),
            actions: buffer(ctx, "u", b * ACT),
            rewards: buffer(ctx, "r", b),
            terminated: buffer(ctx, "terminated", b),
            next_obs: buffer(ctx, "o'", b * d),
            next_critic_obs: buffer(ctx, "o_c'", b * CRITIC_OBS_DIM),
        };
        let noise = GpuNoise {
            next: buffer(ctx, "eps'", b * ACT),
            pi: buffer(ctx, "eps", b * ACT),
            smooth: buffer(ctx, "caps noise", n.max(1) * d),
        };
        let actor = Trained::new(ctx, k, &sac.actor.params, &sac.actor_opt)?;
        let actor_avg = buffer_from(ctx, "averaged actor", &sac.actor_avg.params);
        let log_alpha = Trained::new(ctx, k, &[sac.log_alpha], &sac.alpha_opt)?;
        let stats = buffer(ctx, "update stats", stat::LEN);
        let no_grad = PassOptions::default();
        let with_grad = PassOptions {
            param_grad: true,
            input_grad: false,
        };
        let input_grad = PassOptions {
            param_grad: false,
            input_grad: true,
        };
        let critic_width = sac.q1.net.input_dim();
        let (next_in, td_in, pi_in) = (
            buffer(ctx, "critic input o'", b * critic_width),
            buffer(ctx, "critic input", b * critic_width),
            buffer(ctx, "critic input pi", b * critic_width),
        );
        let critic = |c: &crate::sac::agent::Critic| -> Result<GpuCritic> {
            let net = Trained::new(ctx, k, &c.net.params, &c.opt)?;
            let target = buffer_from(ctx, "target critic", &c.target.params);
            let next = GpuMlp::over(
                ctx,
                k,
                &c.net,
                (target.clone(), net.grad.clone()),
                Some(&next_in),
                b,
                no_grad,
            )?;
            let td = GpuMlp::over(
                ctx,
                k,
                &c.net,
                (net.params.clone(), net.grad.clone()),
                Some(&td_in),
                b,
                with_grad,
            )?;
            let pi = GpuMlp::over(
                ctx,
                k,
                &c.net,
                (net.params.clone(), net.grad.clone()),
                Some(&pi_in),
                b,
                input_grad,
            )?;
            Ok(GpuCritic {
                net,
                target,
                next,
                td,
                pi,
            })
        };
        let (q1, q2) = (critic(&sac.q1)?, critic(&sac.q2)?);
        let actor_pair = (actor.params.clone(), actor.grad.clone());
        let actor_next = GpuMlp::over(
            ctx,
            k,
            &sac.actor,
            actor_pair.clone(),
            Some(&inputs.next_obs),
            b,
            no_grad,
        )?;
        let actor_pi = GpuMlp::over(ctx, k, &sac.actor, actor_pair, None, b + 2 * n, with_grad)?;
        // The squashed heads: u' on the next observations, u on the first B rows of the actor pass.
        let (a_next, logpi_next) = (buffer(ctx, "u'", b * ACT), buffer(ctx, "log pi'", b));
        let (a_pi, logpi_pi) = (buffer(ctx, "u", b * ACT), buffer(ctx, "log pi", b));
        let (d_a, d_log_pi) = (buffer(ctx, "dL/du", b * ACT), buffer(ctx, "dL/dlog pi", b));
        let next_sample = k.squash_sample(
            ctx,
            &actor_next.out,
            &noise.next,
            &a_next,
            &logpi_next,
            b as u32,
            h.log_std_range,
        )?;
        let (pi_sample, pi_backward) = k.squash(
            ctx,
            &SquashBuffers {
                head: &actor_pi.out,
                eps: &noise.pi,
                a: &a_pi,
                log_pi: &logpi_pi,
                d_a: &d_a,
                d_log_pi: &d_log_pi,
                d_head: &actor_pi.d_out,
            },
            b as u32,
            h.log_std_range,
        )?;
        let y = buffer(ctx, "y", b);
        let actor_row = buffer(ctx, "actor loss rows", b);
        let smooth_row = buffer(ctx, "caps loss rows", n.max(1));
        let temp_grad = &log_alpha.grad;
        let batch_f = b as f32;
        let rows = |p: SacParams| SacParams {
            rows: b as u32,
            batch: batch_f,
            ..p
        };
        let mut ops: Vec<Op> = Vec::new();
        let cloned = |v: Vec<&Op>| v.into_iter().cloned().collect::<Vec<Op>>();

        // 1. Soft Q target, no gradients: u' ~ pi(. | o'),
        //    y = r + gamma (1 - terminated) (min_k Q'_k(o_c', u') - alpha log pi(u' | o')).
        ops.extend(cloned(actor_next.forward_ops()));
        ops.push(next_sample);
        ops.extend(critic_input_ops(
            ctx,
            &s,
            (&inputs.next_critic_obs, &inputs.next_obs, &a_next),
            &next_in,
            b,
            d,
            extra,
        )?);
        ops.extend(cloned(q1.next.forward_ops()));
        ops.extend(cloned(q2.next.forward_ops()));
        let p = rows(SacParams {
            gamma: h.gamma,
            ..Default::default()
        });
        ops.push(s.op(
            ctx,
            &s.td_target,
            b,
            p,
            &[
                &log_alpha.params,
                &inputs.rewards,
                &inputs.terminated,
                &q1.next.out,
                &q2.next.out,
                &logpi_next,
                &y,
                &stats,
            ],
        )?);

        // 2. Twin-Q loss L_Q = mean (Q_k(o_c, u) - y)^2, one Adam step each.
        ops.extend(critic_input_ops(
            ctx,
            &s,
            (&inputs.critic_obs, &inputs.obs, &inputs.actions),
            &td_in,
            b,
            d,
            extra,
        )?);
        for (c, opt) in [(&q1, &sac.q1.opt), (&q2, &sac.q2.opt)] {
            ops.extend(cloned(c.td.forward_ops()));
            ops.push(s.op(
                ctx,
                &s.td_grad,
                b,
                rows(SacParams::default()),
                &[&c.td.out, &y, &c.td.d_out],
            )?);
            ops.extend(cloned(c.td.backward_ops()));
            ops.extend(c.net.step_ops(ctx, k, opt)?);
        }

        // 3. Actor loss over [o (B rows); o_next (n); o + sigma_S noise (n)]: the squashed sample
        //    on the first B rows, the critics on it, the CAPS terms on the deterministic actions.
        ops.push(s.copy(
            ctx,
            (&inputs.obs, &actor_pi.h[0]),
            b,
            (d, 0, d),
            (d, 0),
            false,
            1.0,
        )?);
        if n > 0 {
            ops.push(s.copy(
                ctx,
                (&inputs.next_obs, &actor_pi.h[0]),
                n,
                (d, 0, d),
                (d, b * d),
                false,
                1.0,
            )?);
            ops.push(s.copy(
                ctx,
                (&inputs.obs, &actor_pi.h[0]),
                n,
                (d, 0, d),
                (d, (b + n) * d),
                false,
                1.0,
            )?);
            ops.push(s.copy(
                ctx,
                (&noise.smooth, &actor_pi.h[0]),
                n,
                (d, 0, d),
                (d, (b + n) * d),
                true,
                h.smooth.spatial_std,
            )?);
        }
        ops.extend(cloned(actor_pi.forward_ops()));
        ops.push(pi_sample);
        ops.extend(critic_input_ops(
            ctx,
            &s,
            (&inputs.critic_obs, &inputs.obs, &a_pi),
            &pi_in,
            b,
            d,
            extra,
        )?);
        ops.extend(cloned(q1.pi.forward_ops()));
        ops.extend(cloned(q2.pi.forward_ops()));
        // dL/du = -(1/B) dQ_min/du through whichever critic is the smaller; dL/dlog pi = alpha / B.
        let p = rows(SacParams {
            scale: -1.0 / batch_f,
            ..Default::default()
        });
        ops.push(s.op(
            ctx,
            &s.min_q_grad,
            b,
            p,
            &[
                &log_alpha.params,
                &q1.pi.out,
                &q2.pi.out,
                &logpi_pi,
                &q1.pi.d_out,
                &q2.pi.d_out,
                &d_log_pi,
                &actor_row,
            ],
        )?);
        ops.extend(cloned(q1.pi.backward_ops()));
        ops.extend(cloned(q2.pi.backward_ops()));
        let a_col = critic_width - ACT;
        ops.push(s.copy(
            ctx,
            (&q1.pi.d_in, &d_a),
            b,
            (ACT, a_col, critic_width),
            (ACT, 0),
            false,
            1.0,
        )?);
        ops.push(s.copy(
            ctx,
            (&q2.pi.d_in, &d_a),
            b,
            (ACT, a_col, critic_width),
            (ACT, 0),
            true,
            1.0,
        )?);
        ops.push(pi_backward);
        if n > 0 {
            let p = SacParams {
                rows: n as u32,
                batch_rows: b as u32,
                ..Default::default()
            };
            let p = SacParams {
                lambda_t: h.smooth.temporal,
                lambda_s: h.smooth.spatial,
                ..p
            };
            ops.push(s.op(
                ctx,
                &s.smooth,
                n,
                p,
                &[&actor_pi.out, &actor_pi.d_out, &smooth_row],
            )?);
        }
        ops.extend(cloned(actor_pi.backward_ops()));
        ops.extend(actor.step_ops(ctx, k, &sac.actor_opt)?);

        // 4. Temperature: dL_alpha/dlog alpha = -(mean log pi + target_entropy), one Adam step.
        ops.push(s.reduce(
            ctx,
            (&logpi_pi, &logpi_pi, temp_grad),
            b,
            false,
            0,
            -1.0 / batch_f,
            -h.target_entropy,
        ));
        ops.extend(log_alpha.step_ops(ctx, k, &sac.alpha_opt)?);

        // 5. Polyak averages: the target critics, the deployed actor.
        ops.push(k.polyak(ctx, &q1.target, &q1.net.params, q1.net.len as u32, h.tau)?);
        ops.push(k.polyak(ctx, &q2.target, &q2.net.params, q2.net.len as u32, h.tau)?);
        ops.push(k.polyak(
            ctx,
            &actor_avg,
            &actor.params,
            actor.len as u32,
            h.actor_avg_tau,
        )?);

        // The statistics of `UpdateStats` (read by `stats`): (a, b, rows, squared, slot, scale).
        let inv_b = 1.0 / batch_f;
        let sums = [
            (&q1.td.out, &y, b, true, stat::Q1_LOSS, inv_b),
            (&q2.td.out, &y, b, true, stat::Q2_LOSS, inv_b),
            (&q1.td.out, &y, b, false, stat::Q_MEAN, inv_b),
            (&actor_row, &actor_row, b, false, stat::ACTOR, inv_b),
            (&smooth_row, &smooth_row, n, false, stat::SMOOTH, 1.0),
            (&logpi_pi, &logpi_pi, b, false, stat::LOG_PI, inv_b),
        ];
        for (x, z, rows, squared, slot, scale) in sums {
            ops.push(s.reduce(ctx, (x, z, &stats), rows, squared, slot, scale, 0.0));
        }
        // Row r of the history <- the statistics (one op per row).
        let history_buf = buffer(ctx, "update stats history", history * stat::LEN);
        let record = (0..history)
            .map(|r| {
                s.copy(
                    ctx,
                    (&stats, &history_buf),
                    1,
                    (stat::LEN, 0, stat::LEN),
                    (stat::LEN, r * stat::LEN),
                    false,
                    1.0,
                )
            })
            .collect::<Result<Vec<Op>>>()?;

        Ok(GpuSac {
            batch: b,
            inputs,
            noise,
            actor,
            actor_avg,
            log_alpha,
            q1,
            q2,
            stats,
            history: history_buf,
            record,
            ops,
            obs_dim: d,
            smooth_rows: n,
        })
    }

    /// Write `batch` into the minibatch buffers.
    pub fn write_batch(&self, ctx: &GpuContext, batch: &crate::sac::replay::Batch) {
        let i = &self.inputs;
        for (buf, x) in [
            (&i.obs, &batch.obs),
            (&i.critic_obs, &batch.critic_obs),
            (&i.actions, &batch.actions),
            (&i.rewards, &batch.rewards),
            (&i.terminated, &batch.terminated),
            (&i.next_obs, &batch.next_obs),
            (&i.next_critic_obs, &batch.next_critic_obs),
        ] {
            ctx.queue.write_buffer(buf, 0, bytemuck::cast_slice(x));
        }
    }

    /// Write the noise of the next update: u' (`[B, 4]`), the actor's u (`[B, 4]`), the CAPS
    /// perturbation (`[n, D]`, [`Self::smooth_noise_len`]).
    pub fn write_noise(&self, ctx: &GpuContext, next: &[f32], pi: &[f32], smooth: &[f32]) {
        let n = &self.noise;
        for (buf, x) in [(&n.next, next), (&n.pi, pi), (&n.smooth, smooth)] {
            ctx.queue.write_buffer(buf, 0, bytemuck::cast_slice(x));
        }
    }

    /// The dispatches of one update, in order (encode them as many times as updates run, with
    /// a fresh minibatch and noise in between).
    pub fn update_ops(&self) -> Vec<&Op> {
        self.ops.iter().collect()
    }

    /// Rows of the CAPS noise `[n, D]` each update reads (0: smoothness off).
    pub fn smooth_noise_len(&self) -> usize {
        self.smooth_rows * self.obs_dim
    }

    /// Acting for `rows` observations with the live actor of `host`'s layout (`sac.actor`),
    /// reading this learner's parameters as they are when the ops run.
    pub fn acting(
        &self,
        ctx: &GpuContext,
        k: &LearnerKernels,
        host: &Sac,
        rows: usize,
        input: Option<&wgpu::Buffer>,
    ) -> Result<GpuActing> {
        let pass = GpuMlp::over(
            ctx,
            k,
            &host.actor,
            (self.actor.params.clone(), self.actor.grad.clone()),
            input,
            rows,
            PassOptions::default(),
        )?;
        let eps = buffer(ctx, "acting noise", rows * ACT);
        let actions = buffer(ctx, "acting actions", rows * ACT);
        let log_pi = buffer(ctx, "acting log pi", rows);
        let sample = k.squash_sample(
            ctx,
            &pass.out,
            &eps,
            &actions,
            &log_pi,
            rows as u32,
            host.hyper.log_std_range,
        )?;
        let mut ops: Vec<Op> = pass.forward_ops().into_iter().cloned().collect();
        ops.push(sample);
        Ok(GpuActing {
            rows,
            obs: pass.h[0].clone(),
            eps,
            actions,
            ops,
        })
    }

    /// The statistics of the last update.
    pub fn stats(&self, ctx: &GpuContext) -> Result<UpdateStats> {
        Ok(unpack_stats(&read_f32(ctx, &self.stats, stat::LEN)?))
    }

    /// The op that copies the last update's statistics into row `row` of the history (run it
    /// after [`Self::update_ops`]).
    pub fn record_stats_op(&self, row: usize) -> &Op {
        &self.record[row]
    }

    /// Rows of the statistics history.
    pub fn history_len(&self) -> usize {
        self.record.len()
    }

    /// The first `rows` rows of the statistics history, in order.
    pub fn stats_rows(&self, ctx: &GpuContext, rows: usize) -> Result<Vec<UpdateStats>> {
        let v = read_f32(ctx, &self.history, rows * stat::LEN)?;
        Ok(v.chunks_exact(stat::LEN).map(unpack_stats).collect())
    }

    /// The device state read back into `sac` after `updates` device updates since
    /// [`Self::new`] (or the last download): networks, targets, moments, step counts.
    pub fn download(&self, ctx: &GpuContext, sac: &mut Sac, updates: u64) -> Result<()> {
        self.actor
            .download(ctx, &mut sac.actor.params, &mut sac.actor_opt, updates)?;
        sac.actor_avg.params = read_f32(ctx, &self.actor_avg, self.actor.len)?;
        for (g, c) in [(&self.q1, &mut sac.q1), (&self.q2, &mut sac.q2)] {
            g.net
                .download(ctx, &mut c.net.params, &mut c.opt, updates)?;
            c.target.params = read_f32(ctx, &g.target, g.net.len)?;
        }
        let mut la = vec![sac.log_alpha];
        self.log_alpha
            .download(ctx, &mut la, &mut sac.alpha_opt, updates)?;
        sac.log_alpha = la[0];
        sac.updates += updates;
        Ok(())
    }
}
