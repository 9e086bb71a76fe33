//! The device learner's building blocks: the WGSL kernels of `shaders/matmul.wgsl`,
//! `shaders/mlp.wgsl`, `shaders/squash.wgsl`, `shaders/adam.wgsl` and `shaders/replay.wgsl`
//! (minibatch sampling from the counter-based generator, and the gather) as recorded dispatches ([`Op`]) over device
//! buffers, and an MLP whose forward and backward passes are such recordings ([`GpuMlp`]).
//! A pass is recorded once, with its bind groups, and encoded into one command buffer as many
//! times as it runs; nothing goes back to the host but what a caller reads
//! ([`read_f32`]). Each kernel equals its CPU reference (`nn::linalg::matmul`, `nn::Mlp`,
//! `sac::squash`, `nn::Adam`, `rng::CounterRng::fill_index`) within f32 rounding (the indices
//! exactly): `tests/integration/gpu_learner.rs`.

use super::GpuContext;
use crate::nn::{Adam, Mlp};
use crate::sac::squash::ACT;
use anyhow::{anyhow, bail, Result};
use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

crate::gpu_shared! {
    /// One matrix product `c = op(a) op(b) (+ c)` (its WGSL declaration is generated,
    /// `shaders/shared.wgsl`): shapes, transposes and element offsets, as `nn::linalg::matmul`.
    #[repr(C)]
    #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
    pub struct MatmulParams {
        /// Rows of c.
        pub m: u32,
        /// Columns of c.
        pub n: u32,
        /// The shared dimension.
        pub k: u32,
        /// 1: a is stored `[k, m]`.
        pub trans_a: u32,
        /// 1: b is stored `[n, k]`.
        pub trans_b: u32,
        /// 1: add to c instead of overwriting it.
        pub accumulate: u32,
        /// Offset of a in its buffer, elements.
        pub a_off: u32,
        /// Offset of b in its buffer, elements.
        pub b_off: u32,
        /// Offset of c in its buffer, elements.
        pub c_off: u32,
        /// Padding to 16 bytes.
        pub pad0: u32,
        /// Padding.
        pub pad1: u32,
        /// Padding.
        pub pad2: u32,
    }
}

crate::gpu_shared! {
    /// One element-wise or reduction step of a layer (`shaders/mlp.wgsl`).
    #[repr(C)]
    #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
    pub struct LayerParams {
        /// Rows (the batch).
        pub rows: u32,
        /// Columns (the layer's width).
        pub cols: u32,
        /// Element offset of the bias (or of the ReLU output) in its buffer.
        pub off: u32,
        /// 1: apply the ReLU after the bias.
        pub relu: u32,
        /// Invocations per row of the 2-D dispatch grid.
        pub row_width: u32,
        /// Padding to 16 bytes.
        pub pad0: u32,
        /// Padding.
        pub pad1: u32,
        /// Padding.
        pub pad2: u32,
    }
}

crate::gpu_shared! {
    /// One optimiser step over a flat vector (`shaders/adam.wgsl`).
    #[repr(C)]
    #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
    pub struct AdamParams {
        /// Elements.
        pub n: u32,
        /// Invocations per row of the 2-D dispatch grid.
        pub row_width: u32,
        /// Learning rate.
        pub lr: f32,
        /// Padding.
        pub pad0: f32,
        /// First-moment decay.
        pub beta1: f32,
        /// Second-moment decay.
        pub beta2: f32,
        /// Denominator guard.
        pub eps: f32,
        /// Polyak coefficient (`polyak_main`).
        pub tau: f32,
    }
}

crate::gpu_shared! {
    /// The squashed Gaussian head over a batch (`shaders/squash.wgsl`).
    #[repr(C)]
    #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
    pub struct SquashParams {
        /// Rows.
        pub rows: u32,
        /// Invocations per row of the 2-D dispatch grid.
        pub row_width: u32,
        /// Lower log-std clamp.
        pub ls_min: f32,
        /// Upper log-std clamp.
        pub ls_max: f32,
    }
}

/// The buffers of the squashed head: `head` [rows, 8] and `eps` [rows, 4] in; `a` [rows, 4]
/// and `log_pi` [rows] out of the sample; `d_a` [rows, 4] and `d_log_pi` [rows] in and
/// `d_head` [rows, 8] out of the backward pass.
pub struct SquashBuffers<'a> {
    /// Actor head.
    pub head: &'a wgpu::Buffer,
    /// Standard normal noise.
    pub eps: &'a wgpu::Buffer,
    /// Actions.
    pub a: &'a wgpu::Buffer,
    /// Log-probabilities.
    pub log_pi: &'a wgpu::Buffer,
    /// dL/da.
    pub d_a: &'a wgpu::Buffer,
    /// dL/dlog pi.
    pub d_log_pi: &'a wgpu::Buffer,
    /// dL/dhead.
    pub d_head: &'a wgpu::Buffer,
}

crate::gpu_shared! {
    /// Minibatch sampling and gathering (`shaders/replay.wgsl`).
    #[repr(C)]
    #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
    pub struct ReplayParams {
        /// Slots of the minibatch.
        pub rows: u32,
        /// Rows to draw from (the buffer's fill).
        pub len: u32,
        /// Floats per gathered row.
        pub width: u32,
        /// Invocations per row of the 2-D dispatch grid.
        pub row_width: u32,
        /// The generator's seed.
        pub seed: u32,
        /// Its stream.
        pub stream: u32,
        /// Low word of its counter at the first slot's block.
        pub counter_lo: u32,
        /// High word.
        pub counter_hi: u32,
        /// Gather: the source's row stride, floats.
        pub src_stride: u32,
        /// Gather: the first source column.
        pub src_col: u32,
        /// Gather: the destination's row stride, floats.
        pub dst_stride: u32,
        /// Gather: the first destination column.
        pub dst_col: u32,
    }
}

/// The minibatch kernels: the shared declarations, the hash, then `shaders/replay.wgsl`.
pub const REPLAY_WGSL: &str = kernel_source!("rng.wgsl", "replay.wgsl");

/// The squashed-head kernels: the shared declarations, then `shaders/squash.wgsl`.
pub const SQUASH_WGSL: &str = kernel_source!("squash.wgsl");

/// The matrix-product kernel: the shared declarations, then `shaders/matmul.wgsl`.
pub const MATMUL_WGSL: &str = kernel_source!("matmul.wgsl");
/// The layer kernels: the shared declarations, then `shaders/mlp.wgsl`.
pub const MLP_WGSL: &str = kernel_source!("mlp.wgsl");
/// The optimiser kernels: the shared declarations, then `shaders/adam.wgsl`.
pub const ADAM_WGSL: &str = kernel_source!("adam.wgsl");

/// Steps an Adam step count on the device holds exactly (an f32 integer).
pub const MAX_DEVICE_ADAM_STEPS: u64 = 1 << 24;

/// Side of the tiled product's square tiles and workgroups (`MATMUL_TILE` in WGSL).
pub const MATMUL_TILE: u32 = 16;
/// Rows and columns of C per invocation of the direct product (`MATMUL_BLOCK` in WGSL).
pub const MATMUL_BLOCK: u32 = 4;
const WORKGROUP: u32 = 64;

/// One recorded dispatch: a pipeline, its bind group and its grid (cloning shares them).
#[derive(Clone)]
pub struct Op {
    pipeline: wgpu::ComputePipeline,
    bind: wgpu::BindGroup,
    groups: (u32, u32),
    /// The uniform buffer of its parameters.
    params: wgpu::Buffer,
}

impl Op {
    /// An op of a pipeline compiled elsewhere (the environment kernel's step).
    pub(crate) fn new(
        pipeline: wgpu::ComputePipeline,
        bind: wgpu::BindGroup,
        groups: (u32, u32),
        params: wgpu::Buffer,
    ) -> Self {
        Op {
            pipeline,
            bind,
            groups,
            params,
        }
    }

    /// Replace its parameters (the same struct it was made with) for its next submission.
    pub fn write_params(&self, ctx: &GpuContext, params: &[u8]) {
        ctx.queue.write_buffer(&self.params, 0, params);
    }
}

/// Encode `ops`, in order, into one compute pass of `encoder` (storage writes of one dispatch
/// are visible to the next).
pub fn encode(encoder: &mut wgpu::CommandEncoder, ops: &[&Op]) {
    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
        label: Some("learner pass"),
        timestamp_writes: None,
    });
    for op in ops {
        pass.set_pipeline(&op.pipeline);
        pass.set_bind_group(0, &op.bind, &[]);
        pass.dispatch_workgroups(op.groups.0, op.groups.1, 1);
    }
}

/// Submit `ops` as one command buffer and wait for them.
pub fn run(ctx: &GpuContext, ops: &[&Op]) -> Result<()> {
    let mut encoder = ctx
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("learner"),
        });
    encode(&mut encoder, ops);
    ctx.queue.submit([encoder.finish()]);
    ctx.device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| anyhow!("GPU poll failed: {e}"))?;
    Ok(())
}

/// A storage buffer of `len` f32 (zeroed), copyable both ways.
pub fn buffer(ctx: &GpuContext, label: &str, len: usize) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: (4 * len as u64).max(16),
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// A storage buffer holding `data`.
pub fn buffer_from(ctx: &GpuContext, label: &str, data: &[f32]) -> wgpu::Buffer {
    let b = buffer(ctx, label, data.len());
    ctx.queue.write_buffer(&b, 0, bytemuck::cast_slice(data));
    b
}

/// The first `len` f32 of `buf`, read back to the host.
pub fn read_f32(ctx: &GpuContext, buf: &wgpu::Buffer, len: usize) -> Result<Vec<f32>> {
    let bytes = 4 * len as u64;
    let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("learner readback"),
        size: bytes.max(16),
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut encoder = ctx
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("learner readback"),
        });
    encoder.copy_buffer_to_buffer(buf, 0, &staging, 0, bytes);
    ctx.queue.submit([encoder.finish()]);
    let slice = staging.slice(..bytes);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| anyhow!("GPU poll failed: {e}"))?;
    rx.recv()?
        .map_err(|e| anyhow!("mapping the readback buffer failed: {e}"))?;
    let out = {
        let view = slice.get_mapped_range().map_err(|e| anyhow!("{e:?}"))?;
        bytemuck::pod_collect_to_vec(&view)
    };
    staging.unmap();
    Ok(out)
}

/// A kernel's pipeline and bind group layout.
pub(super) struct Kernel {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
}

/// Which matrix-product kernel the learner runs (the same results up to summation order).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MatmulKind {
    /// 16 x 16 tiles staged in workgroup memory (`matmul_main`): GPUs.
    Tiled,
    /// Each invocation walks the shared dimension itself for a 4 x 4 block of outputs
    /// (`matmul_direct_main`): CPU adapters, where workgroup barriers are dear.
    Direct,
}

impl MatmulKind {
    /// `Direct` on a CPU adapter (lavapipe, llvmpipe, WARP), else `Tiled`.
    pub fn for_adapter(info: &wgpu::AdapterInfo) -> Self {
        match info.device_type {
            wgpu::DeviceType::Cpu => MatmulKind::Direct,
            _ => MatmulKind::Tiled,
        }
    }

    /// Rows (and columns) of C one workgroup computes.
    fn block(self) -> u32 {
        match self {
            MatmulKind::Tiled => MATMUL_TILE,
            MatmulKind::Direct => MATMUL_TILE * MATMUL_BLOCK,
        }
    }

    fn entry(self) -> &'static str {
        match self {
            MatmulKind::Tiled => "matmul_main",
            MatmulKind::Direct => "matmul_direct_main",
        }
    }
}

/// The compiled kernels of the device learner.
pub struct LearnerKernels {
    matmul: Kernel,
    bias_act: Kernel,
    relu_mask: Kernel,
    bias_grad: Kernel,
    layer_norm_relu: Kernel,
    layer_norm_backward: Kernel,
    adam: Kernel,
    adam_tick: Kernel,
    polyak: Kernel,
    squash_sample: Kernel,
    squash_backward: Kernel,
    sample_index: Kernel,
    gather: Kernel,
    max_groups: u32,
    matmul_kind: MatmulKind,
}

/// Read-only flags of the squashed head's storage bindings 1-7.
const SQUASH_BINDINGS: &[bool] = &[true, true, false, false, true, true, false];

/// A layout of one uniform binding then `storage.len()` storage bindings (true: read-only).
fn bind_layout(device: &wgpu::Device, label: &str, storage: &[bool]) -> wgpu::BindGroupLayout {
    let mut entries = vec![super::buffer_entry(0, wgpu::BufferBindingType::Uniform)];
    for (i, &read_only) in storage.iter().enumerate() {
        entries.push(super::buffer_entry(
            i as u32 + 1,
            wgpu::BufferBindingType::Storage { read_only },
        ));
    }
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(label),
        entries: &entries,
    })
}

/// Compile `entry` of `source` with a layout of one uniform then `storage` bindings.
pub(super) fn compile(
    device: &wgpu::Device,
    source: &str,
    entry: &str,
    storage: &[bool],
) -> Kernel {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(entry),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    });
    let layout = bind_layout(device, entry, storage);
    let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(entry),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(entry),
        layout: Some(&pl),
        module: &module,
        entry_point: Some(entry),
        compilation_options: Default::default(),
        cache: None,
    });
    Kernel { pipeline, layout }
}

impl LearnerKernels {
    /// Compile the kernels on `ctx`'s device, the matrix product for its kind
    /// ([`MatmulKind::for_adapter`]).
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        Self::with_matmul(ctx, MatmulKind::for_adapter(&ctx.info))
    }

    /// [`Self::new`] with the given matrix product.
    pub fn with_matmul(ctx: &GpuContext, matmul: MatmulKind) -> Result<Self> {
        let device = &ctx.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let kernel =
            |source: &str, entry: &str, storage: &[bool]| compile(device, source, entry, storage);
        let k = LearnerKernels {
            matmul: kernel(MATMUL_WGSL, matmul.entry(), &[true, true, false]),
            bias_act: kernel(MLP_WGSL, "bias_act_main", &[false, false]),
            relu_mask: kernel(MLP_WGSL, "relu_mask_main", &[false, false]),
            bias_grad: kernel(MLP_WGSL, "bias_grad_main", &[false, false]),
            layer_norm_relu: kernel(MLP_WGSL, "layer_norm_relu_main", &[false, false]),
            layer_norm_backward: kernel(MLP_WGSL, "layer_norm_backward_main", &[false, false]),
            adam: kernel(ADAM_WGSL, "adam_main", &[false, true, false, false, true]),
            adam_tick: kernel(ADAM_WGSL, "tick_main", &[false]),
            polyak: kernel(ADAM_WGSL, "polyak_main", &[false, true]),
            squash_sample: kernel(SQUASH_WGSL, "sample_main", SQUASH_BINDINGS),
            squash_backward: kernel(SQUASH_WGSL, "backward_main", SQUASH_BINDINGS),
            sample_index: kernel(REPLAY_WGSL, "sample_index_main", &[false]),
            gather: kernel(REPLAY_WGSL, "gather_main", &[false, true, false]),
            max_groups: device.limits().max_compute_workgroups_per_dimension,
            matmul_kind: matmul,
        };
        if let Some(e) = pollster::block_on(scope.pop()) {
            bail!(
                "compiling the learner kernels on {} failed: {e:?}",
                ctx.info.name
            );
        }
        Ok(k)
    }

    pub(super) fn op(
        &self,
        ctx: &GpuContext,
        kernel: &Kernel,
        params: &[u8],
        buffers: &[&wgpu::Buffer],
        groups: (u32, u32),
    ) -> Op {
        let params = ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("learner op params"),
                contents: params,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            });
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: params.as_entire_binding(),
        }];
        for (i, b) in buffers.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32 + 1,
                resource: b.as_entire_binding(),
            });
        }
        let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("learner op"),
            layout: &kernel.layout,
            entries: &entries,
        });
        Op {
            pipeline: kernel.pipeline.clone(),
            bind,
            groups,
            params,
        }
    }

    /// A 1-D job of `n` invocations as a 2-D grid of 64-wide workgroups: (grid, row width).
    pub fn grid(&self, n: u32) -> Result<((u32, u32), u32)> {
        let groups = n.div_ceil(WORKGROUP).max(1);
        let gx = groups.min(self.max_groups);
        let gy = groups.div_ceil(gx);
        if gy > self.max_groups {
            bail!(
                "{n} invocations need a {gx} x {gy} grid; the adapter allows {} per dimension",
                self.max_groups
            );
        }
        Ok(((gx, gy), gx * WORKGROUP))
    }

    /// `c = op(a) op(b)` (+ c with `p.accumulate`), as [`crate::nn::linalg::matmul`].
    pub fn matmul(
        &self,
        ctx: &GpuContext,
        p: MatmulParams,
        a: &wgpu::Buffer,
        b: &wgpu::Buffer,
        c: &wgpu::Buffer,
    ) -> Result<Op> {
        let side = self.matmul_kind.block();
        let groups = (p.n.div_ceil(side), p.m.div_ceil(side));
        if groups.0 > self.max_groups || groups.1 > self.max_groups {
            bail!(
                "a {} x {} product needs a {} x {} tile grid; the adapter allows {} per dimension",
                p.m,
                p.n,
                groups.0,
                groups.1,
                self.max_groups
            );
        }
        Ok(self.op(
            ctx,
            &self.matmul,
            bytemuck::bytes_of(&p),
            &[a, b, c],
            groups,
        ))
    }

    /// A `shaders/mlp.wgsl` op of `n` invocations over `x` and `v`.
    fn layer_op(
        &self,
        ctx: &GpuContext,
        kernel: &Kernel,
        n: u32,
        p: LayerParams,
        x: &wgpu::Buffer,
        v: &wgpu::Buffer,
    ) -> Result<Op> {
        let (groups, row_width) = self.grid(n)?;
        let p = LayerParams { row_width, ..p };
        Ok(self.op(ctx, kernel, bytemuck::bytes_of(&p), &[x, v], groups))
    }

    /// `x[r, c] += params[off + c]`, then the ReLU when `relu`.
    pub fn bias_act(
        &self,
        ctx: &GpuContext,
        x: &wgpu::Buffer,
        params: &wgpu::Buffer,
        (rows, cols, off): (u32, u32, u32),
        relu: bool,
    ) -> Result<Op> {
        let p = LayerParams {
            rows,
            cols,
            off,
            relu: u32::from(relu),
            ..Default::default()
        };
        self.layer_op(ctx, &self.bias_act, rows * cols, p, x, params)
    }

    /// `d[i] = 0` where the ReLU output `h[i]` is not positive.
    pub fn relu_mask(
        &self,
        ctx: &GpuContext,
        d: &wgpu::Buffer,
        h: &wgpu::Buffer,
        (rows, cols): (u32, u32),
    ) -> Result<Op> {
        let p = LayerParams {
            rows,
            cols,
            ..Default::default()
        };
        self.layer_op(ctx, &self.relu_mask, rows * cols, p, d, h)
    }

    /// Each row of the pre-activation `x` (`[rows, cols]`, its bias added) normalised as
    /// `nn::Mlp` does with `layer_norm`, then the ReLU, in place; `ln` keeps the normalised
    /// rows (`rows * cols`) and then each row's inverse standard deviation (`rows`).
    pub fn layer_norm_relu(
        &self,
        ctx: &GpuContext,
        x: &wgpu::Buffer,
        ln: &wgpu::Buffer,
        shape: (u32, u32),
    ) -> Result<Op> {
        self.row_op(ctx, &self.layer_norm_relu, x, ln, shape)
    }

    /// The gradient `d` (`[rows, cols]`, dL/d of the normalised rows) in place to dL/d of the
    /// pre-activation, through [`Self::layer_norm_relu`]'s normalisation as `ln` kept it.
    pub fn layer_norm_backward(
        &self,
        ctx: &GpuContext,
        d: &wgpu::Buffer,
        ln: &wgpu::Buffer,
        shape: (u32, u32),
    ) -> Result<Op> {
        self.row_op(ctx, &self.layer_norm_backward, d, ln, shape)
    }

    /// A normalisation op of one invocation per row of `x` (`[rows, cols]`), with `ln` holding
    /// the normalised rows and, from element `rows * cols` on, their inverse deviations.
    fn row_op(
        &self,
        ctx: &GpuContext,
        kernel: &Kernel,
        x: &wgpu::Buffer,
        ln: &wgpu::Buffer,
        (rows, cols): (u32, u32),
    ) -> Result<Op> {
        let p = LayerParams {
            rows,
            cols,
            off: rows * cols,
            ..Default::default()
        };
        self.layer_op(ctx, kernel, rows, p, x, ln)
    }

    /// `grad[off + c] = sum_r d[r, c]`: a bias gradient.
    pub fn bias_grad(
        &self,
        ctx: &GpuContext,
        d: &wgpu::Buffer,
        grad: &wgpu::Buffer,
        (rows, cols, off): (u32, u32, u32),
    ) -> Result<Op> {
        let p = LayerParams {
            rows,
            cols,
            off,
            ..Default::default()
        };
        self.layer_op(ctx, &self.bias_grad, cols, p, d, grad)
    }

    /// One Adam step of `opt`'s hyper-parameters over `n` parameters, its bias corrections
    /// from the step count in `step` (see [`Self::adam_step_count`]), which
    /// [`Self::adam_tick`] advances before it.
    #[allow(clippy::too_many_arguments)] // the five vectors of an Adam step, its size and settings
    pub fn adam(
        &self,
        ctx: &GpuContext,
        opt: &Adam,
        (params, grad): (&wgpu::Buffer, &wgpu::Buffer),
        (m, v): (&wgpu::Buffer, &wgpu::Buffer),
        step: &wgpu::Buffer,
        n: u32,
    ) -> Result<Op> {
        let (groups, row_width) = self.grid(n)?;
        let p = AdamParams {
            n,
            row_width,
            lr: opt.lr,
            beta1: opt.beta1,
            beta2: opt.beta2,
            eps: opt.eps,
            ..Default::default()
        };
        Ok(self.op(
            ctx,
            &self.adam,
            bytemuck::bytes_of(&p),
            &[params, grad, m, v, step],
            groups,
        ))
    }

    /// The device copy of `opt`'s step count t (an f32: exact to 2^24 steps, checked).
    pub fn adam_step_count(&self, ctx: &GpuContext, opt: &Adam) -> Result<wgpu::Buffer> {
        if opt.t >= MAX_DEVICE_ADAM_STEPS {
            bail!(
                "the device optimiser counts steps in f32: {} steps is beyond the {} it counts exactly",
                opt.t,
                MAX_DEVICE_ADAM_STEPS
            );
        }
        Ok(buffer_from(ctx, "adam step count", &[opt.t as f32]))
    }

    /// t <- t + 1 in `step` (before each [`Self::adam`] op of that optimiser).
    pub fn adam_tick(&self, ctx: &GpuContext, step: &wgpu::Buffer) -> Op {
        self.op(
            ctx,
            &self.adam_tick,
            bytemuck::bytes_of(&AdamParams::default()),
            &[step],
            (1, 1),
        )
    }

    /// `dst += tau (src - dst)` over `n` elements.
    pub fn polyak(
        &self,
        ctx: &GpuContext,
        dst: &wgpu::Buffer,
        src: &wgpu::Buffer,
        n: u32,
        tau: f32,
    ) -> Result<Op> {
        let (groups, row_width) = self.grid(n)?;
        let p = AdamParams {
            n,
            row_width,
            tau,
            ..Default::default()
        };
        Ok(self.op(
            ctx,
            &self.polyak,
            bytemuck::bytes_of(&p),
            &[dst, src],
            groups,
        ))
    }
}

impl LearnerKernels {
    /// The squashed head's sample and backward ops over `rows` rows of `b`, with the log-std
    /// clamp `ls_range`: `(sample, backward)`.
    pub fn squash(
        &self,
        ctx: &GpuContext,
        b: &SquashBuffers,
        rows: u32,
        ls_range: [f32; 2],
    ) -> Result<(Op, Op)> {
        let (groups, row_width) = self.grid(rows)?;
        let p = SquashParams {
            rows,
            row_width,
            ls_min: ls_range[0],
            ls_max: ls_range[1],
        };
        let bufs = [b.head, b.eps, b.a, b.log_pi, b.d_a, b.d_log_pi, b.d_head];
        let bytes = bytemuck::bytes_of(&p);
        Ok((
            self.op(ctx, &self.squash_sample, bytes, &bufs, groups),
            self.op(ctx, &self.squash_backward, bytes, &bufs, groups),
        ))
    }

    /// The squashed head's sample op alone (acting, the soft Q target's next action): `a` and
    /// `log_pi` from `head` and `eps` over `rows` rows; the backward bindings get buffers of
    /// their own that nothing reads.
    #[allow(clippy::too_many_arguments)]
    pub fn squash_sample(
        &self,
        ctx: &GpuContext,
        head: &wgpu::Buffer,
        eps: &wgpu::Buffer,
        a: &wgpu::Buffer,
        log_pi: &wgpu::Buffer,
        rows: u32,
        ls_range: [f32; 2],
    ) -> Result<Op> {
        let n = rows as usize;
        let unused_in = buffer(ctx, "unused dL/da", n * ACT);
        let unused_out = buffer(ctx, "unused d_head", n * 2 * ACT);
        let b = SquashBuffers {
            head,
            eps,
            a,
            log_pi,
            d_a: &unused_in,
            d_log_pi: &unused_in,
            d_head: &unused_out,
        };
        Ok(self.squash(ctx, &b, rows, ls_range)?.0)
    }
}

impl LearnerKernels {
    /// The minibatch of `rows` indices into `len` rows that `rng` would draw next
    /// ([`crate::rng::CounterRng::fill_index`]), written into `idx` as u32. The host advances
    /// its generator by `rows.div_ceil(4)` blocks.
    pub fn sample_index(
        &self,
        ctx: &GpuContext,
        idx: &wgpu::Buffer,
        rows: u32,
        len: u32,
        rng: &crate::rng::CounterRng,
    ) -> Result<Op> {
        let (groups, row_width) = self.grid(rows)?;
        let p = ReplayParams {
            rows,
            len,
            row_width,
            seed: rng.seed,
            stream: rng.stream,
            counter_lo: rng.counter as u32,
            counter_hi: (rng.counter >> 32) as u32,
            ..Default::default()
        };
        Ok(self.op(
            ctx,
            &self.sample_index,
            bytemuck::bytes_of(&p),
            &[idx],
            groups,
        ))
    }

    /// `dst[r, dst_col + j] = src[idx[r], src_col + j]` for `rows` rows and `j < cols`, with
    /// `src_cols = (cols, src_col, src_stride)` and `dst_at = (dst_stride, dst_col)`.
    pub fn gather(
        &self,
        ctx: &GpuContext,
        (idx, src, dst): (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer),
        rows: u32,
        (cols, src_col, src_stride): (u32, u32, u32),
        (dst_stride, dst_col): (u32, u32),
    ) -> Result<Op> {
        let (groups, row_width) = self.grid(rows * cols)?;
        let p = ReplayParams {
            rows,
            width: cols,
            row_width,
            src_stride,
            src_col,
            dst_stride,
            dst_col,
            ..Default::default()
        };
        Ok(self.op(
            ctx,
            &self.gather,
            bytemuck::bytes_of(&p),
            &[idx, src, dst],
            groups,
        ))
    }
}

/// What a [`GpuMlp`] pass computes besides its output.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PassOptions {
    /// The backward pass forms dL/d(params) into `grad`.
    pub param_grad: bool,
    /// The backward pass forms dL/d(input) into `d_in` (`[batch, in]`).
    pub input_grad: bool,
}

/// An MLP pass on the device for a fixed batch: its parameters and gradient as flat buffers in
/// [`Mlp`]'s layout (possibly shared with other passes over the same network), every layer's
/// activations kept for the backward pass, and the two passes recorded as [`Op`]s.
pub struct GpuMlp {
    /// Layer widths, input first.
    pub sizes: Vec<usize>,
    /// Rows of every pass.
    pub batch: usize,
    /// The parameters ([`Mlp::params`]'s layout).
    pub params: wgpu::Buffer,
    /// dL/d(params) of the last backward pass (with `param_grad`).
    pub grad: wgpu::Buffer,
    /// `h[0]` the input `[batch, in]`, then each hidden layer's ReLU output.
    pub h: Vec<wgpu::Buffer>,
    /// With `layer_norm`, each hidden layer's normalised rows `[batch, width]` followed by their
    /// inverse standard deviations `[batch]` (the backward pass reads them); else empty.
    pub ln: Vec<wgpu::Buffer>,
    /// The output `[batch, out]`.
    pub out: wgpu::Buffer,
    /// The gradient flowing back: write dL/d(out) here (`[batch, out]`) before the backward pass.
    pub d_out: wgpu::Buffer,
    /// dL/d(input) of the last backward pass (with `input_grad`), `[batch, in]`.
    pub d_in: wgpu::Buffer,
    forward: Vec<Op>,
    backward: Vec<Op>,
}

impl GpuMlp {
    /// `mlp`'s parameters uploaded, its passes for `batch` rows recorded (the parameter gradient).
    pub fn new(ctx: &GpuContext, k: &LearnerKernels, mlp: &Mlp, batch: usize) -> Result<Self> {
        let params = buffer_from(ctx, "mlp params", &mlp.params);
        let grad = buffer(ctx, "mlp grad", mlp.params.len());
        let opts = PassOptions {
            param_grad: true,
            input_grad: false,
        };
        Self::over(ctx, k, mlp, (params, grad), None, batch, opts)
    }

    /// A pass of `batch` rows over the network of `mlp`'s layout whose parameters and gradient
    /// are the buffers `(params, grad)`; its input is `input` (`[batch, in]`) when given, else
    /// a buffer of its own (`h[0]`).
    pub fn over(
        ctx: &GpuContext,
        k: &LearnerKernels,
        mlp: &Mlp,
        (params, grad): (wgpu::Buffer, wgpu::Buffer),
        input: Option<&wgpu::Buffer>,
        batch: usize,
        opts: PassOptions,
    ) -> Result<Self> {
        let s = &mlp.sizes;
        let layers = mlp.num_layers();
        let widest = *s.iter().max().expect("an MLP has layers");
        let mut h: Vec<wgpu::Buffer> = vec![input
            .cloned()
            .unwrap_or_else(|| buffer(ctx, "mlp input", batch * s[0]))];
        let mut ln = Vec::new();
        for &width in &s[1..layers] {
            h.push(buffer(ctx, "mlp activations", batch * width));
            if mlp.layer_norm {
                ln.push(buffer(ctx, "mlp normalised rows", batch * (width + 1)));
            }
        }
        let out = buffer(ctx, "mlp out", batch * s[layers]);
        let d_out = buffer(ctx, "mlp gradient a", batch * widest);
        let d_other = buffer(ctx, "mlp gradient b", batch * widest);
        let d_in = buffer(
            ctx,
            "mlp input gradient",
            if opts.input_grad { batch * s[0] } else { 1 },
        );
        let b = batch as u32;
        let mut forward = Vec::new();
        for l in 0..layers {
            let (n_in, n_out) = (s[l] as u32, s[l + 1] as u32);
            let (w, bias) = mlp.layer_offsets(l);
            let z = if l + 1 < layers { &h[l + 1] } else { &out };
            let p = MatmulParams {
                m: b,
                n: n_out,
                k: n_in,
                b_off: w as u32,
                ..Default::default()
            };
            forward.push(k.matmul(ctx, p, &h[l], &params, z)?);
            let hidden = l + 1 < layers;
            let relu_here = hidden && !mlp.layer_norm;
            forward.push(k.bias_act(ctx, z, &params, (b, n_out, bias as u32), relu_here)?);
            if hidden && mlp.layer_norm {
                forward.push(k.layer_norm_relu(ctx, z, &ln[l], (b, n_out))?);
            }
        }
        // Backward: the gradient ping-pongs between d_out and d_other, layer by layer.
        let mut backward = Vec::new();
        let (mut d, mut d_prev) = (&d_out, &d_other);
        for l in (0..layers).rev() {
            let (n_in, n_out) = (s[l] as u32, s[l + 1] as u32);
            let (w, bias) = mlp.layer_offsets(l);
            if opts.param_grad {
                // dW = h^T d, db = sum over rows of d.
                let dw = MatmulParams {
                    m: n_in,
                    n: n_out,
                    k: b,
                    trans_a: 1,
                    c_off: w as u32,
                    ..Default::default()
                };
                backward.push(k.matmul(ctx, dw, &h[l], d, &grad)?);
                backward.push(k.bias_grad(ctx, d, &grad, (b, n_out, bias as u32))?);
            }
            // dh = d W^T, then through the ReLU that produced h[l] (the input: no ReLU).
            let dh = MatmulParams {
                m: b,
                n: n_in,
                k: n_out,
                trans_b: 1,
                b_off: w as u32,
                ..Default::default()
            };
            if l > 0 {
                backward.push(k.matmul(ctx, dh, d, &params, d_prev)?);
                backward.push(k.relu_mask(ctx, d_prev, &h[l], (b, n_in))?);
                if mlp.layer_norm {
                    backward.push(k.layer_norm_backward(ctx, d_prev, &ln[l - 1], (b, n_in))?);
                }
                std::mem::swap(&mut d, &mut d_prev);
            } else if opts.input_grad {
                backward.push(k.matmul(ctx, dh, d, &params, &d_in)?);
            }
        }
        Ok(GpuMlp {
            sizes: s.clone(),
            batch,
            params,
            grad,
            h,
            ln,
            out,
            d_out,
            d_in,
            forward,
            backward,
        })
    }

    /// The forward pass of `h[0]`: its output lands in `out`.
    pub fn forward_ops(&self) -> Vec<&Op> {
        self.forward.iter().collect()
    }

    /// The backward pass of the last forward pass from `d_out`: the gradients land in `grad`
    /// and `d_in` as the pass's options say (`d_out` and the scratch buffer are overwritten on
    /// the way).
    pub fn backward_ops(&self) -> Vec<&Op> {
        self.backward.iter().collect()
    }

    /// Elements of the parameter vector.
    pub fn num_params(&self) -> usize {
        (0..self.sizes.len() - 1)
            .map(|l| self.sizes[l] * self.sizes[l + 1] + self.sizes[l + 1])
            .sum()
    }
}
