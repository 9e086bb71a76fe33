//! The learner of a training session on the device (`train.learner = "device"`).
//!
//! Every generator stays on the host as a counter: the device draws the minibatch indices, the
//! update's noise and the acting noise from the same counters as the CPU path
//! (`gpu::resident`), and the host advances them by what was drawn, so a device run follows
//! the CPU learner's within f32 rounding and resumes bit for bit on one adapter and driver.
//!
//! Two arrangements:
//! - **Resident** (the environments on the same device, `backend = "wgpu"`): one command buffer
//!   holds `train.steps_per_submit` iterations of [act (the live actor on the environments'
//!   observation buffer, or uniform actions in warm-up), scale, push o, o_c, u into the replay
//!   ring, step every environment, push o' tail, o_c', r, terminated, record the step infos,
//!   then the step's updates (draw indices, gather, draw noise, `GpuSac`'s update, record its
//!   statistics)]. Nothing is read back between submissions; the step infos and statistics
//!   wait in device histories until a metrics row or a sync drains them; the host advances
//!   only its counters, the replay ring's head and fill, and its replay flags (from the
//!   drained infos).
//! - **Mirrored** (the environments on the host): the host steps the environments and pushes
//!   the replay buffer, which is mirrored into the device ring; the device acts (reading back
//!   the actions each step) and updates.
//!
//! The host's `Sac`, observations and replay arrays are brought up to date only where the loop
//! reads them: before an evaluation, a selection measure or a checkpoint.

use super::metrics::Window;
use super::run::Run;
use super::Progress;
use crate::config::Config;
use crate::env::StepInfo;
use crate::gpu::learner::{buffer, read_f32, LearnerKernels, Op, ReplayParams};
use crate::gpu::resident::{Draw, ParamOp, ResidentKernels};
use crate::gpu::ring::GpuRing;
use crate::gpu::sac::{GpuActing, GpuSac};
use crate::gpu::{GpuContext, GpuEnv};
use crate::rng::CounterRng;
use crate::sac::replay::transition_flags;
use crate::sac::ReplayBuffer;
use anyhow::{Context, Result};

/// Updates whose statistics wait on the device at most.
const MAX_STATS_HISTORY: usize = 1024;

/// Environment steps whose infos wait on the device at least (more when a submission holds
/// more).
const MIN_INFO_HISTORY: usize = 64;

/// The draws of one update: minibatch indices, then u', the actor's u and the CAPS
/// perturbation.
struct UpdateDraws {
    index: Op,
    index_params: ReplayParams,
    next: ParamOp,
    pi: ParamOp,
    smooth: Option<ParamOp>,
}

/// One environment step's ops of a submission (the acting draw, the ring pushes).
struct StepOps {
    act_noise: ParamOp,
    warmup: ParamOp,
    push_before: ParamOp,
    push_after: ParamOp,
}

/// The environments' side of a resident learner.
struct Resident {
    envs: usize,
    step: Op,
    scale: Op,
    slots: Vec<StepOps>,
    /// Steps recorded into the submission being built.
    used: usize,
    /// The step-info history `[rows, envs]`, one record op per row.
    infos: wgpu::Buffer,
    record: Vec<Op>,
    /// The ring head at each step whose infos wait in the history.
    heads: Vec<usize>,
}

/// The device learner of a session and how far the host's copy lags behind it.
pub struct DeviceLearner {
    ctx: GpuContext,
    sac: GpuSac,
    ring: GpuRing,
    /// Gathers of the minibatch that the index draw writes.
    gather: Vec<Op>,
    /// One set of update draws per update a submission may hold.
    draws: Vec<UpdateDraws>,
    draws_used: usize,
    /// The command buffer being recorded, not yet submitted.
    encoder: Option<wgpu::CommandEncoder>,
    /// Updates done on the device since the host's `Sac` was last brought up to date.
    pending: u64,
    /// Updates whose statistics wait in the device's history.
    unread_stats: usize,
    acting: GpuActing,
    /// Mirrored: the acting noise's draw.
    act_draw: ParamOp,
    resident: Option<Resident>,
}

impl DeviceLearner {
    /// The learner of `run` (its `Sac` and replay buffer) on the device of its environments
    /// if they run on one (resident: their observation buffer gets `run.out`'s, which a
    /// resumed run's checkpoint holds), else on `config.adapter`'s.
    pub fn new(config: &Config, run: &Run) -> Result<Self> {
        let (host, replay) = (&run.sac, &run.replay);
        let gpu_env = run.env.as_any().downcast_ref::<GpuEnv>();
        if let Some(e) = gpu_env {
            e.write_observations(&run.out);
        }
        let ctx = match gpu_env {
            Some(e) => e.context().clone(),
            None => {
                let adapter = (!config.adapter.is_empty()).then_some(config.adapter.as_str());
                GpuContext::open(adapter).context("train.learner = \"device\"")?
            }
        };
        let k = LearnerKernels::new(&ctx)?;
        let rk = ResidentKernels::new(&ctx)?;
        let b = config.sac.batch_size;
        let n = config.train.num_envs;
        // Statistics stay on the device between metrics rows (and syncs), at most
        // MAX_STATS_HISTORY updates of them (one recorded copy each): then they are drained.
        let history = (config.train.log_every_updates as usize).clamp(1, MAX_STATS_HISTORY);
        let sac = GpuSac::with_history(&ctx, &k, host, b, history)?;
        let ring = GpuRing::new(&ctx, replay)?;
        let idx = buffer(&ctx, "minibatch indices", b);
        let gather = ring.gather_ops(&ctx, &k, &idx, &sac.inputs, b)?;
        let smooth_len = sac.smooth_noise_len();
        let steps = match gpu_env {
            Some(_) => config.train.steps_per_submit,
            None => 1,
        };
        let rng = CounterRng::new(0, 0); // counters are set before each submission
        let index_params = ReplayParams {
            rows: b as u32,
            row_width: k.grid(b as u32)?.1,
            ..Default::default()
        };
        let draws = (0..steps * config.train.updates_per_step)
            .map(|_| -> Result<UpdateDraws> {
                let index = k.sample_index(&ctx, &idx, b as u32, 1, &rng)?;
                let noise = &sac.noise;
                Ok(UpdateDraws {
                    index,
                    index_params,
                    next: rk.draw(&ctx, &k, Draw::Normal, &noise.next, b * 4, &rng)?,
                    pi: rk.draw(&ctx, &k, Draw::Normal, &noise.pi, b * 4, &rng)?,
                    smooth: (smooth_len > 0)
                        .then(|| rk.draw(&ctx, &k, Draw::Normal, &noise.smooth, smooth_len, &rng))
                        .transpose()?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let input = gpu_env.map(|e| e.buffers().0);
        let acting = sac.acting(&ctx, &k, host, n, input)?;
        let resident = match gpu_env {
            Some(e) => Some(Resident::new(&ctx, (&k, &rk), config, &ring, &acting, e)?),
            None => None,
        };
        let act_draw = rk.draw(&ctx, &k, Draw::Normal, &acting.eps, n * 4, &rng)?;
        Ok(DeviceLearner {
            ctx,
            sac,
            ring,
            gather,
            draws,
            draws_used: 0,
            encoder: None,
            pending: 0,
            unread_stats: 0,
            acting,
            act_draw,
            resident,
        })
    }

    /// The adapter's name.
    pub fn adapter(&self) -> &str {
        &self.ctx.info.name
    }

    /// Whether the environments are on this device (the resident arrangement).
    pub fn is_resident(&self) -> bool {
        self.resident.is_some()
    }

    /// Mirrored: the `count` transitions the host just pushed, from slot `first` on, copied to
    /// the ring.
    pub fn mirror(&self, replay: &ReplayBuffer, first: usize, count: usize) {
        self.ring.mirror(&self.ctx, replay, first, count);
    }

    /// One update recorded: the minibatch indices drawn as `ReplayBuffer::sample` draws them
    /// from `rng_replay` over the `replay_len` filled slots, gathered from the ring; the noise
    /// as `Sac::update` draws it from `rng_update` (u', the actor's u, the CAPS perturbation).
    /// The host generators advance by what was drawn.
    pub fn update(
        &mut self,
        replay_len: usize,
        rng_replay: &mut CounterRng,
        rng_update: &mut CounterRng,
        window: &mut Window,
    ) -> Result<()> {
        anyhow::ensure!(replay_len > 0, "sampling an empty replay buffer");
        if self.unread_stats == self.sac.history_len() {
            self.drain_stats(window)?;
        }
        if self.draws_used == self.draws.len() {
            self.submit();
        }
        let ctx = &self.ctx;
        let (batch, smooth_len) = (self.sac.batch, self.sac.smooth_noise_len());
        let at = self.draws_used;
        self.draws_used += 1;
        let d = &mut self.draws[at];
        d.index_params.len = replay_len as u32;
        d.index_params.seed = rng_replay.seed;
        d.index_params.stream = rng_replay.stream;
        d.index_params.counter_lo = rng_replay.counter as u32;
        d.index_params.counter_hi = (rng_replay.counter >> 32) as u32;
        d.index
            .write_params(ctx, bytemuck::bytes_of(&d.index_params));
        rng_replay.skip(batch);
        d.next.set_counter(ctx, rng_update);
        rng_update.skip(batch * 4);
        d.pi.set_counter(ctx, rng_update);
        rng_update.skip(batch * 4);
        if let Some(s) = &mut d.smooth {
            s.set_counter(ctx, rng_update);
        }
        rng_update.skip(smooth_len);
        let d = &self.draws[at];
        let mut ops: Vec<&Op> = vec![&d.index];
        ops.extend(&self.gather);
        ops.extend([&d.next.op, &d.pi.op]);
        ops.extend(d.smooth.as_ref().map(|s| &s.op));
        ops.extend(self.sac.update_ops());
        ops.push(self.sac.record_stats_op(self.unread_stats));
        record(ctx, &mut self.encoder, &ops);
        self.unread_stats += 1;
        self.pending += 1;
        Ok(())
    }

    /// Submit what was recorded, without waiting (the next read waits for it).
    fn submit(&mut self) {
        if let Some(encoder) = self.encoder.take() {
            self.ctx.queue.submit([encoder.finish()]);
        }
        self.draws_used = 0;
        if let Some(r) = &mut self.resident {
            r.used = 0;
        }
    }

    /// The end of an environment step and its updates: mirrored, submit; resident, submit
    /// once the command buffer holds `train.steps_per_submit` steps.
    pub fn end_step(&mut self) {
        match &self.resident {
            Some(r) if r.used < r.slots.len() => {}
            _ => self.submit(),
        }
    }

    /// The statistics of the updates since the last drain, recorded into `window` in order
    /// (the CPU path records each as it happens: the same sums).
    pub fn drain_stats(&mut self, window: &mut Window) -> Result<()> {
        self.submit();
        if self.unread_stats > 0 {
            for s in self.sac.stats_rows(&self.ctx, self.unread_stats)? {
                window.record_update(&s);
            }
            self.unread_stats = 0;
        }
        Ok(())
    }

    /// Mirrored: stochastic actions of the live actor on the device for `obs` (one row per
    /// environment), the noise drawn as `Sac::sample_actions` draws it from `rng`.
    pub fn act(&mut self, obs: &[f32], rng: &mut CounterRng, actions: &mut [f32]) -> Result<()> {
        self.submit();
        self.act_draw.set_counter(&self.ctx, rng);
        rng.skip(actions.len());
        let q = &self.ctx.queue;
        q.write_buffer(&self.acting.obs, 0, bytemuck::cast_slice(obs));
        let mut ops = vec![&self.act_draw.op];
        ops.extend(self.acting.ops());
        record(&self.ctx, &mut self.encoder, &ops);
        self.submit();
        let a = read_f32(&self.ctx, &self.acting.actions, actions.len())?;
        actions.copy_from_slice(&a);
        Ok(())
    }

    /// Resident: one environment step recorded: the actions (uniform in `[-1, 1]` while
    /// `warmup`, else the live actor's stochastic ones, drawn from `p.rng_act` as the CPU path
    /// draws them), the ring's pushes, the step, its infos. The host's replay head and fill
    /// advance; its flags, `p.window`'s step sums and `p.episodes` follow at the next drain.
    pub fn step_resident(
        &mut self,
        warmup: bool,
        p: &mut Progress,
        replay: &mut ReplayBuffer,
    ) -> Result<()> {
        let full = self
            .resident
            .as_ref()
            .is_some_and(|r| r.heads.len() == r.record.len());
        if full {
            self.drain_infos(p, replay)?;
        }
        let r = self
            .resident
            .as_mut()
            .context("step_resident: the environments are not on the learner's device")?;
        let ctx = &self.ctx;
        let at = r.used;
        r.used += 1;
        let s = &mut r.slots[at];
        let draw = if warmup {
            &mut s.warmup
        } else {
            &mut s.act_noise
        };
        draw.set_counter(ctx, &p.rng_act);
        p.rng_act.skip(r.envs * 4);
        s.push_before.set_head(ctx, replay.head);
        s.push_after.set_head(ctx, replay.head);
        let s = &r.slots[at];
        let mut ops: Vec<&Op> = Vec::new();
        if warmup {
            ops.push(&s.warmup.op);
        } else {
            ops.push(&s.act_noise.op);
            ops.extend(self.acting.ops());
        }
        ops.extend([
            &r.scale,
            &s.push_before.op,
            &r.step,
            &s.push_after.op,
            &r.record[r.heads.len()],
        ]);
        record(ctx, &mut self.encoder, &ops);
        r.heads.push(replay.head);
        replay.advance_slots(r.envs);
        Ok(())
    }

    /// Resident: the step infos since the last drain, in order: into `p.window` (as the CPU
    /// path records them), `p.episodes`, and the host replay's flags of their slots.
    pub fn drain_infos(&mut self, p: &mut Progress, replay: &mut ReplayBuffer) -> Result<()> {
        self.submit();
        let Some(r) = &mut self.resident else {
            return Ok(());
        };
        if r.heads.is_empty() {
            return Ok(());
        }
        let words = std::mem::size_of::<StepInfo>() / 4;
        let v = read_f32(&self.ctx, &r.infos, r.heads.len() * r.envs * words)?;
        let infos: &[StepInfo] = bytemuck::cast_slice(&v);
        for (row, &head) in r.heads.iter().enumerate() {
            for (i, inf) in infos[row * r.envs..(row + 1) * r.envs].iter().enumerate() {
                p.window.record_step(inf);
                p.episodes += u64::from(inf.done());
                replay.flags[(head + i) % replay.capacity] =
                    transition_flags(inf.terminated(), inf.truncated());
            }
        }
        r.heads.clear();
        Ok(())
    }

    /// The statistics and (resident) the step infos drained into `run` (before a metrics row).
    pub fn drain(&mut self, run: &mut Run) -> Result<()> {
        self.drain_stats(&mut run.p.window)?;
        self.drain_infos(&mut run.p, &mut run.replay)
    }

    /// `run` brought up to date where the loop reads it: the whole learner (networks,
    /// targets, averaged actor, moments, step counts, temperature), the statistics and
    /// (resident) the step infos drained, and (resident) the environments' observations.
    pub fn sync(&mut self, run: &mut Run) -> Result<()> {
        self.drain(run)?;
        if self.pending > 0 {
            self.sac.download(&self.ctx, &mut run.sac, self.pending)?;
            self.pending = 0;
        }
        if self.resident.is_some() {
            let e = run
                .env
                .as_any()
                .downcast_ref::<GpuEnv>()
                .context("the resident learner's environments are not on a device")?;
            e.read_observations(&mut run.out)?;
        }
        Ok(())
    }

    /// Resident: the replay ring's transitions read into the host's arrays (before a checkpoint
    /// writes them); call after [`Self::sync`], which brings the flags.
    pub fn sync_replay(&mut self, replay: &mut ReplayBuffer) -> Result<()> {
        if self.resident.is_some() {
            self.submit();
            self.ring.download(&self.ctx, replay)?;
        }
        Ok(())
    }
}

impl Resident {
    fn new(
        ctx: &GpuContext,
        (k, rk): (&LearnerKernels, &ResidentKernels),
        config: &Config,
        ring: &GpuRing,
        acting: &GpuActing,
        env: &GpuEnv,
    ) -> Result<Self> {
        let n = config.train.num_envs;
        let steps = config.train.steps_per_submit;
        let (obs, info, env_actions) = env.buffers();
        let rng = CounterRng::new(0, 0);
        let slots = (0..steps)
            .map(|_| -> Result<StepOps> {
                let (push_before, push_after) =
                    ring.push_ops(ctx, (k, rk), n, obs, info, &acting.actions)?;
                Ok(StepOps {
                    act_noise: rk.draw(ctx, k, Draw::Normal, &acting.eps, n * 4, &rng)?,
                    warmup: rk.draw(
                        ctx,
                        k,
                        Draw::Uniform(-1.0, 1.0),
                        &acting.actions,
                        n * 4,
                        &rng,
                    )?,
                    push_before,
                    push_after,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let scale = config.sac.action_scale.map(|x| x as f32);
        // At least a submission's steps, and MIN_INFO_HISTORY where they fit.
        let limit = ctx.device.limits().max_storage_buffer_binding_size;
        let per_step = (n * std::mem::size_of::<StepInfo>()) as u64;
        let fit = (limit / per_step) as usize;
        anyhow::ensure!(
            steps <= fit,
            "train.steps_per_submit = {steps} with train.num_envs = {n}: the step-info history needs {} bytes, the adapter binds at most {limit}: at most {fit} steps per submission fit",
            steps as u64 * per_step
        );
        let rows = steps.max(MIN_INFO_HISTORY.min(fit));
        let infos = buffer(ctx, "step-info history", rows * n * 12);
        let record = (0..rows)
            .map(|row| Ok(rk.record_info(ctx, k, info, &infos, n, row)?.op))
            .collect::<Result<Vec<_>>>()?;
        Ok(Resident {
            envs: n,
            step: env.step_op(),
            scale: rk.scale(ctx, k, &acting.actions, env_actions, n, scale)?.op,
            slots,
            used: 0,
            infos,
            record,
            heads: Vec::new(),
        })
    }
}

/// Append `ops` to the command buffer being recorded (one compute pass), opening one if none is.
fn record(ctx: &GpuContext, encoder: &mut Option<wgpu::CommandEncoder>, ops: &[&Op]) {
    let e = encoder.get_or_insert_with(|| {
        ctx.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("device iteration"),
            })
    });
    crate::gpu::learner::encode(e, ops);
}
