//! The kernels that join the environment batch and the device learner into one training
//! iteration on the device (`shaders/resident.wgsl`): the learner generator's draws
//! (`rng::CounterRng`'s uniforms and normals at a given counter, so the host only advances its
//! counters), the environments' actions scaled from the policy's, the replay ring's rows pushed
//! from the environment buffers, and the step infos recorded into a history the host drains.
//! Each builder returns a [`ParamOp`], whose counter or ring slot may be rewritten between
//! submissions.

use super::learner::{buffer, compile, Kernel, LearnerKernels, Op};
use super::GpuContext;
use crate::rng::CounterRng;
use anyhow::{bail, Result};
use bytemuck::{Pod, Zeroable};

crate::gpu_shared! {
    /// Parameters of the resident-iteration kernels (`shaders/resident.wgsl`).
    #[repr(C)]
    #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
    pub struct ResidentParams {
        /// Draws: elements written.
        pub count: u32,
        /// Invocations per row of the 2-D dispatch grid.
        pub row_width: u32,
        /// Draws: the generator's seed.
        pub seed: u32,
        /// Draws: its stream.
        pub stream: u32,
        /// Draws: low word of its counter at element 0's block.
        pub counter_lo: u32,
        /// Draws: high word.
        pub counter_hi: u32,
        /// Uniform draws: lower end.
        pub lo: f32,
        /// Uniform draws: upper end.
        pub hi: f32,
        /// Environments.
        pub envs: u32,
        /// Actor observation width.
        pub obs_dim: u32,
        /// Stored next-observation tail width.
        pub tail_dim: u32,
        /// Critic observation width.
        pub critic_dim: u32,
        /// Pushes: the ring slot of environment 0.
        pub head: u32,
        /// Pushes: the ring's capacity.
        pub capacity: u32,
        /// Info records: the history row.
        pub row: u32,
        /// Padding.
        pub _pad: u32,
        /// Action scale, body rates.
        pub s0: f32,
        /// Action scale.
        pub s1: f32,
        /// Action scale.
        pub s2: f32,
        /// Action scale, thrust rate.
        pub s3: f32,
    }
}

/// The kernels' source: the shared declarations, the hash, then `shaders/resident.wgsl`.
pub const RESIDENT_WGSL: &str = kernel_source!("rng.wgsl", "resident.wgsl");

/// Read-only flags of the storage bindings 1-7.
const BINDINGS: &[bool] = &[true, true, true, false, false, false, false];

/// The compiled resident-iteration kernels.
pub struct ResidentKernels {
    normal: Kernel,
    uniform: Kernel,
    scale: Kernel,
    push_obs: Kernel,
    push_next: Kernel,
    record_info: Kernel,
    /// The placeholder of the read bindings an entry point does not use.
    unused_read: wgpu::Buffer,
}

/// An op and the parameters it was made with, which may be rewritten between submissions.
#[derive(Clone)]
pub struct ParamOp {
    /// The op.
    pub op: Op,
    /// Its parameters as last written.
    pub params: ResidentParams,
}

impl ParamOp {
    /// A draw pointed at `rng` (seed, stream, counter) for its next submission.
    pub fn set_counter(&mut self, ctx: &GpuContext, rng: &CounterRng) {
        self.params.seed = rng.seed;
        self.params.stream = rng.stream;
        self.params.counter_lo = rng.counter as u32;
        self.params.counter_hi = (rng.counter >> 32) as u32;
        self.op.write_params(ctx, bytemuck::bytes_of(&self.params));
    }

    /// A push pointed at ring slot `head` for its next submission.
    pub fn set_head(&mut self, ctx: &GpuContext, head: usize) {
        self.params.head = head as u32;
        self.op.write_params(ctx, bytemuck::bytes_of(&self.params));
    }
}

/// What a draw makes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Draw {
    /// Standard normals ([`CounterRng::fill_normal`]).
    Normal,
    /// `lo + (hi - lo) u` of [`CounterRng::fill_uniform`]'s `u`.
    Uniform(f32, f32),
}

/// Which side of an environment step a ring push writes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Push {
    /// o, o_c and u, before the step overwrites the observations.
    BeforeStep,
    /// o' tail, o_c', r and terminated, from the step's outputs.
    AfterStep,
}

/// The buffers an op binds, by binding (None: a placeholder).
#[derive(Default)]
pub struct Bindings<'a> {
    /// 1: the environments' observations.
    pub obs: Option<&'a wgpu::Buffer>,
    /// 2: their step infos.
    pub info: Option<&'a wgpu::Buffer>,
    /// 3: the policy's actions.
    pub src: Option<&'a wgpu::Buffer>,
    /// 4-6: outputs.
    pub dst: [Option<&'a wgpu::Buffer>; 3],
    /// 7: the step-info history.
    pub dst_info: Option<&'a wgpu::Buffer>,
}

impl ResidentKernels {
    /// Compile the kernels on `ctx`'s device.
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        let device = &ctx.device;
        if device.limits().max_storage_buffers_per_shader_stage < 7 {
            bail!(
                "adapter {} allows {} storage buffers per shader stage; the resident kernels need 7",
                ctx.info.name,
                device.limits().max_storage_buffers_per_shader_stage
            );
        }
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let kernel = |entry: &str| compile(device, RESIDENT_WGSL, entry, BINDINGS);
        let k = ResidentKernels {
            normal: kernel("normal_main"),
            uniform: kernel("uniform_main"),
            scale: kernel("scale_main"),
            push_obs: kernel("push_obs_main"),
            push_next: kernel("push_next_main"),
            record_info: kernel("record_info_main"),
            unused_read: buffer(ctx, "unused input", 16),
        };
        if let Some(e) = pollster::block_on(scope.pop()) {
            bail!(
                "compiling the resident kernels on {} failed: {e:?}",
                ctx.info.name
            );
        }
        Ok(k)
    }

    fn op(
        &self,
        ctx: &GpuContext,
        lk: &LearnerKernels,
        kernel: &Kernel,
        p: ResidentParams,
        jobs: u32,
        b: &Bindings,
    ) -> Result<ParamOp> {
        let (groups, row_width) = lk.grid(jobs)?;
        let params = ResidentParams { row_width, ..p };
        let read = |x: Option<&wgpu::Buffer>| x.unwrap_or(&self.unused_read).clone();
        // Every unused output gets a placeholder of its own.
        let write = |x: Option<&wgpu::Buffer>, floats: usize| {
            x.cloned()
                .unwrap_or_else(|| buffer(ctx, "unused output", floats))
        };
        let bufs = [
            read(b.obs),
            read(b.info),
            read(b.src),
            write(b.dst[0], 1),
            write(b.dst[1], 1),
            write(b.dst[2], 1),
            write(b.dst_info, 12),
        ];
        let refs: Vec<&wgpu::Buffer> = bufs.iter().collect();
        let op = lk.op(ctx, kernel, bytemuck::bytes_of(&params), &refs, groups);
        Ok(ParamOp { op, params })
    }

    /// `count` draws of `dist` into `out`, as `CounterRng` makes them from `rng`'s counter
    /// (point it elsewhere with [`ParamOp::set_counter`]).
    pub fn draw(
        &self,
        ctx: &GpuContext,
        lk: &LearnerKernels,
        dist: Draw,
        out: &wgpu::Buffer,
        count: usize,
        rng: &CounterRng,
    ) -> Result<ParamOp> {
        let ((lo, hi), kernel) = match dist {
            Draw::Normal => ((0.0, 0.0), &self.normal),
            Draw::Uniform(lo, hi) => ((lo, hi), &self.uniform),
        };
        let p = ResidentParams {
            count: count as u32,
            seed: rng.seed,
            stream: rng.stream,
            counter_lo: rng.counter as u32,
            counter_hi: (rng.counter >> 32) as u32,
            lo,
            hi,
            ..Default::default()
        };
        let b = Bindings {
            dst: [Some(out), None, None],
            ..Default::default()
        };
        self.op(ctx, lk, kernel, p, count as u32, &b)
    }

    /// `env_actions = actions * scale` per column, `envs` rows of 4.
    pub fn scale(
        &self,
        ctx: &GpuContext,
        lk: &LearnerKernels,
        actions: &wgpu::Buffer,
        env_actions: &wgpu::Buffer,
        envs: usize,
        scale: [f32; 4],
    ) -> Result<ParamOp> {
        let p = ResidentParams {
            envs: envs as u32,
            s0: scale[0],
            s1: scale[1],
            s2: scale[2],
            s3: scale[3],
            ..Default::default()
        };
        let b = Bindings {
            src: Some(actions),
            dst: [Some(env_actions), None, None],
            ..Default::default()
        };
        self.op(ctx, lk, &self.scale, p, 4 * envs as u32, &b)
    }

    /// A push into the ring's slots from `p.head` on: [`Push::BeforeStep`] writes o, o_c, u
    /// (`ring`) from the observation buffer and the policy's actions (`src`);
    /// [`Push::AfterStep`] writes the o' tail, o_c', and r and terminated (`ring`: the last two
    /// in one buffer, rewards first) from the observation buffer and the step infos (`src`).
    pub fn push(
        &self,
        ctx: &GpuContext,
        lk: &LearnerKernels,
        (when, p): (Push, ResidentParams),
        obs: &wgpu::Buffer,
        src: &wgpu::Buffer,
        ring: [&wgpu::Buffer; 3],
    ) -> Result<ParamOp> {
        let mut b = Bindings {
            obs: Some(obs),
            dst: ring.map(Some),
            ..Default::default()
        };
        let (kernel, width) = match when {
            Push::BeforeStep => {
                b.src = Some(src);
                (&self.push_obs, p.obs_dim + p.critic_dim + 4)
            }
            Push::AfterStep => {
                b.info = Some(src);
                (&self.push_next, p.tail_dim + p.critic_dim + 1)
            }
        };
        self.op(ctx, lk, kernel, p, p.envs * width, &b)
    }

    /// The step's infos into row `row` of `history` (`[rows, envs]` step infos).
    pub fn record_info(
        &self,
        ctx: &GpuContext,
        lk: &LearnerKernels,
        info: &wgpu::Buffer,
        history: &wgpu::Buffer,
        envs: usize,
        row: usize,
    ) -> Result<ParamOp> {
        let p = ResidentParams {
            envs: envs as u32,
            row: row as u32,
            ..Default::default()
        };
        let b = Bindings {
            info: Some(info),
            dst_info: Some(history),
            ..Default::default()
        };
        self.op(ctx, lk, &self.record_info, p, envs as u32, &b)
    }
}
