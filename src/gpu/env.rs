//! [`GpuEnv`]: the batched environment on a wgpu device. State and parameters stay in GPU
//! buffers for the whole run; per step only the actions go up and the outputs come back.
//! `step_k` advances K steps in one submission with the state in registers.

use super::learner::Op;
use super::GpuContext;
use crate::config::Config;
use crate::env::batch::check_actions;
use crate::env::{
    BatchedEnv, EnvError, EnvSnapshot, EnvState, EpisodeParams, SimParams, StepInfo, StepOut,
    ACT_DIM, CRITIC_OBS_DIM,
};
use anyhow::{bail, Result};
use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

crate::gpu_shared! {
    /// Per-dispatch constants (its WGSL declaration is generated, `shaders/shared.wgsl`).
    #[repr(C)]
    #[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
    pub struct DispatchParams {
        /// Environments.
        pub num_envs: u32,
        /// Steps this dispatch runs.
        pub k_steps: u32,
        /// Invocations per row of the 2-D dispatch grid.
        pub row_width: u32,
        /// 1: write observations after the last step.
        pub write_obs: u32,
    }
}

/// The WGSL source of the environment kernel: the declarations generated from the Rust
/// definitions (`shaders/shared.wgsl`, see [`crate::wgsl`]), the hash (`shaders/rng.wgsl`),
/// then the kernel.
pub const ENV_WGSL: &str = kernel_source!("rng.wgsl", "env.wgsl");

const WORKGROUP: u32 = 64;

/// The environment batch on a GPU.
pub struct GpuEnv {
    ctx: GpuContext,
    sim: SimParams,
    num_envs: usize,
    grid: (u32, u32),
    row_width: u32,
    max_k: usize,
    reset_pipeline: wgpu::ComputePipeline,
    step_pipeline: wgpu::ComputePipeline,
    bind_group: wgpu::BindGroup,
    /// The bindings of [`GpuEnv::step_op`], with its constant dispatch parameters.
    step_bind: wgpu::BindGroup,
    step_params: wgpu::Buffer,
    sim_buf: wgpu::Buffer,
    dispatch_buf: wgpu::Buffer,
    state_buf: wgpu::Buffer,
    episode_buf: wgpu::Buffer,
    history_buf: wgpu::Buffer,
    action_buf: wgpu::Buffer,
    obs_buf: wgpu::Buffer,
    info_buf: wgpu::Buffer,
    readback_buf: wgpu::Buffer,
}

fn storage(
    device: &wgpu::Device,
    label: &str,
    size: u64,
    extra: wgpu::BufferUsages,
) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(16),
        usage: wgpu::BufferUsages::STORAGE | extra,
        mapped_at_creation: false,
    })
}

impl GpuEnv {
    /// `num_envs` environments of a validated config on `ctx`, able to take up to `max_k`
    /// distinct action rows per [`GpuEnv::step_k`] call. Fails with a clear message when the
    /// device's limits cannot hold the batch.
    pub fn new(ctx: GpuContext, config: &Config, num_envs: usize, max_k: usize) -> Result<Self> {
        anyhow::ensure!(num_envs >= 1, "num_envs = 0: must be at least 1");
        if config.dynamics.model == crate::config::ModelVariant::Validation {
            bail!("dynamics.model = \"validation\" runs on the CPU reference only: use --backend cpu (evaluation always does)");
        }
        let sim = SimParams::from_config(config);
        crate::env::batch::ensure_batch_fits(num_envs, &sim)?; // the host's StepOut and snapshots
        let (hd, h) = (sim.history_dim(), sim.actor_obs_dim());
        let n = num_envs as u64;
        let limits = ctx.device.limits();
        let sizes = [
            (
                "environment states",
                n * std::mem::size_of::<EnvState>() as u64,
            ),
            (
                "episode parameters",
                n * std::mem::size_of::<EpisodeParams>() as u64,
            ),
            ("observation histories", n * hd as u64 * 4),
            ("actions", n * (max_k.max(1) * ACT_DIM) as u64 * 4),
            ("observations", n * (2 * h + 2 * CRITIC_OBS_DIM) as u64 * 4),
            ("step infos", n * std::mem::size_of::<StepInfo>() as u64),
        ];
        let max_bind = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        for (what, bytes) in sizes {
            if bytes > max_bind {
                let per_env = bytes / n;
                bail!(
                    "num_envs = {num_envs}: the {what} need {bytes} bytes, more than this adapter's storage binding limit of {max_bind} bytes ({}); use at most {} environments",
                    ctx.info.name, max_bind / per_env
                );
            }
        }
        if limits.max_storage_buffers_per_shader_stage < 6 {
            bail!(
                "adapter {} allows {} storage buffers per shader stage; the kernel needs 6",
                ctx.info.name,
                limits.max_storage_buffers_per_shader_stage
            );
        }
        let groups = (num_envs as u64).div_ceil(WORKGROUP as u64);
        let max_dim = limits.max_compute_workgroups_per_dimension as u64;
        let gx = groups.min(max_dim);
        let gy = groups.div_ceil(gx);
        if gy > max_dim {
            bail!("num_envs = {num_envs} needs a {gx} x {gy} workgroup grid; this adapter allows {max_dim} per dimension");
        }

        let device = &ctx.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("env.wgsl"),
            source: wgpu::ShaderSource::Wgsl(ENV_WGSL.into()),
        });
        let entry = super::buffer_entry;
        let rw = wgpu::BufferBindingType::Storage { read_only: false };
        let bind_group_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("env bind group layout"),
            entries: &[
                entry(0, wgpu::BufferBindingType::Uniform),
                entry(1, wgpu::BufferBindingType::Uniform),
                entry(2, rw),
                entry(3, rw),
                entry(4, rw),
                entry(5, wgpu::BufferBindingType::Storage { read_only: true }),
                entry(6, rw),
                entry(7, rw),
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("env pipeline layout"),
            bind_group_layouts: &[Some(&bind_group_layout)],
            immediate_size: 0,
        });
        let pipeline = |name: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: Some(&layout),
                module: &module,
                entry_point: Some(name),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let reset_pipeline = pipeline("reset_main");
        let step_pipeline = pipeline("step_main");

        let sim_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("sim_buf"),
            contents: bytemuck::bytes_of(&sim),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let dispatch_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dispatch_buf"),
            size: 16,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let copy = wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST;
        let state_buf = storage(device, "state_buf", sizes[0].1, copy);
        let episode_buf = storage(device, "episode_buf", sizes[1].1, copy);
        let history_buf = storage(device, "history_buf", sizes[2].1, copy);
        let action_buf = storage(device, "action_buf", sizes[3].1, copy);
        let obs_buf = storage(device, "obs_buf", sizes[4].1, copy);
        let info_buf = storage(device, "info_buf", sizes[5].1, copy);
        let readback_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback_buf"),
            size: sizes[4].1 + sizes[5].1,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let row_width = gx as u32 * WORKGROUP;
        // One step with observations, for steps recorded into a longer command buffer.
        let step_params = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("step_params"),
            contents: bytemuck::bytes_of(&DispatchParams {
                num_envs: num_envs as u32,
                k_steps: 1,
                row_width,
                write_obs: 1,
            }),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let bind = |label: &str, dispatch: &wgpu::Buffer| {
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(label),
                layout: &bind_group_layout,
                entries: &[
                    &sim_buf,
                    dispatch,
                    &state_buf,
                    &episode_buf,
                    &history_buf,
                    &action_buf,
                    &obs_buf,
                    &info_buf,
                ]
                .iter()
                .enumerate()
                .map(|(i, b)| wgpu::BindGroupEntry {
                    binding: i as u32,
                    resource: b.as_entire_binding(),
                })
                .collect::<Vec<_>>(),
            })
        };
        let bind_group = bind("env bind group", &dispatch_buf);
        let step_bind = bind("env step bind group", &step_params);
        if let Some(e) = pollster::block_on(scope.pop()) {
            bail!(
                "creating the GPU environment on {} failed: {e:?}",
                ctx.info.name
            );
        }
        Ok(GpuEnv {
            ctx,
            sim,
            num_envs,
            grid: (gx as u32, gy as u32),
            row_width,
            max_k: max_k.max(1),
            reset_pipeline,
            step_pipeline,
            bind_group,
            step_bind,
            step_params,
            sim_buf,
            dispatch_buf,
            state_buf,
            episode_buf,
            history_buf,
            action_buf,
            obs_buf,
            info_buf,
            readback_buf,
        })
    }

    /// Its device.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// The buffers other kernels on its device read and write: the observations (`[N, h]`
    /// actor rows, `[N, 9]` critic rows, then the final ones of the last step), the step
    /// infos `[N]` and the actions `[N, 4]` (environment units) the next step takes.
    pub fn buffers(&self) -> (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer) {
        (&self.obs_buf, &self.info_buf, &self.action_buf)
    }

    /// One step of every environment as an op to record with others: it reads the action
    /// buffer's first row and writes the observations and step infos (no readback).
    pub fn step_op(&self) -> Op {
        Op::new(
            self.step_pipeline.clone(),
            self.step_bind.clone(),
            self.grid,
            self.step_params.clone(),
        )
    }

    /// The observations of `out` (actor and critic rows) written into the observation
    /// buffer, for a resumed run whose next step's actions are computed on the device.
    pub fn write_observations(&self, out: &StepOut) {
        let q = &self.ctx.queue;
        q.write_buffer(&self.obs_buf, 0, bytemuck::cast_slice(&out.actor_obs));
        q.write_buffer(
            &self.obs_buf,
            (4 * out.actor_obs.len()) as u64,
            bytemuck::cast_slice(&out.critic_obs),
        );
    }

    /// The observation buffer's actor and critic rows read into `out`.
    pub fn read_observations(&self, out: &mut StepOut) -> Result<()> {
        let (a, c) = (out.actor_obs.len(), out.critic_obs.len());
        let v = super::learner::read_f32(&self.ctx, &self.obs_buf, a + c)?;
        out.actor_obs.copy_from_slice(&v[..a]);
        out.critic_obs.copy_from_slice(&v[a..]);
        Ok(())
    }

    /// The adapter's description.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.ctx.info
    }

    fn dispatch(
        &self,
        pipeline: &wgpu::ComputePipeline,
        k_steps: u32,
        readback: bool,
    ) -> wgpu::SubmissionIndex {
        let dp = DispatchParams {
            num_envs: self.num_envs as u32,
            k_steps,
            row_width: self.row_width,
            write_obs: u32::from(readback),
        };
        self.ctx
            .queue
            .write_buffer(&self.dispatch_buf, 0, bytemuck::bytes_of(&dp));
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("env step encoder"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("env pass"),
                timestamp_writes: None,
            });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.dispatch_workgroups(self.grid.0, self.grid.1, 1);
        }
        if readback {
            let obs_bytes =
                (self.num_envs * (2 * self.sim.actor_obs_dim() + 2 * CRITIC_OBS_DIM) * 4) as u64;
            encoder.copy_buffer_to_buffer(&self.obs_buf, 0, &self.readback_buf, 0, obs_bytes);
            encoder.copy_buffer_to_buffer(
                &self.info_buf,
                0,
                &self.readback_buf,
                obs_bytes,
                (self.num_envs * std::mem::size_of::<StepInfo>()) as u64,
            );
        }
        self.ctx.queue.submit([encoder.finish()])
    }

    /// Map `buf` (MAP_READ), copy `len` bytes out, unmap.
    fn read_mapped(&self, buf: &wgpu::Buffer, len: u64) -> Result<Vec<u8>> {
        let slice = buf.slice(..len);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.ctx
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| anyhow::anyhow!("GPU poll failed: {e}"))?;
        rx.recv()?
            .map_err(|e| anyhow::anyhow!("mapping the readback buffer failed: {e}"))?;
        let bytes = slice
            .get_mapped_range()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?
            .to_vec();
        buf.unmap();
        Ok(bytes)
    }

    fn read_outputs(&self, out: &mut StepOut) -> Result<()> {
        let h = self.sim.actor_obs_dim();
        let n = self.num_envs;
        let obs_floats = n * (2 * h + 2 * CRITIC_OBS_DIM);
        let total = (obs_floats * 4 + n * std::mem::size_of::<StepInfo>()) as u64;
        let bytes = self.read_mapped(&self.readback_buf, total)?;
        let floats: &[f32] = bytemuck::cast_slice(&bytes[..obs_floats * 4]);
        let (a, rest) = floats.split_at(n * h);
        let (c, rest) = rest.split_at(n * CRITIC_OBS_DIM);
        let (fa, fc) = rest.split_at(n * h);
        out.actor_obs.copy_from_slice(a);
        out.critic_obs.copy_from_slice(c);
        out.final_actor_obs.copy_from_slice(fa);
        out.final_critic_obs.copy_from_slice(fc);
        out.info
            .copy_from_slice(bytemuck::cast_slice(&bytes[obs_floats * 4..]));
        Ok(())
    }

    /// Run `k` steps in one submission; step `j` uses action row `j % rows` of `actions`
    /// (`[rows, N, 4]`, `rows <= max_k`). With `readback`, `out` gets the last step's outputs.
    pub fn step_k(&mut self, actions: &[f32], k: usize, out: Option<&mut StepOut>) -> Result<()> {
        let n = self.num_envs;
        let rows = actions.len() / (n * ACT_DIM);
        anyhow::ensure!(
            rows >= 1 && rows * n * ACT_DIM == actions.len(),
            "actions must be [rows, num_envs = {n}, 4]"
        );
        anyhow::ensure!(
            rows <= self.max_k,
            "{rows} action rows exceed max_k = {}",
            self.max_k
        );
        anyhow::ensure!(
            k == rows || rows == 1 || k.is_multiple_of(rows),
            "k = {k} must be a multiple of the {rows} action rows"
        );
        for r in 0..rows {
            check_actions(n, &actions[r * n * ACT_DIM..(r + 1) * n * ACT_DIM])?;
        }
        self.ctx
            .queue
            .write_buffer(&self.action_buf, 0, bytemuck::cast_slice(actions));
        // The kernel indexes rows by step; with fewer rows than steps, repeat the dispatch.
        let per = rows.min(k) as u32;
        let reps = k.div_ceil(per as usize);
        for rep in 0..reps {
            let last = rep + 1 == reps;
            self.dispatch(&self.step_pipeline, per, last && out.is_some());
        }
        match out {
            Some(o) => self.read_outputs(o),
            None => {
                self.ctx
                    .device
                    .poll(wgpu::PollType::wait_indefinitely())
                    .map_err(|e| anyhow::anyhow!("GPU poll failed: {e}"))?;
                Ok(())
            }
        }
    }

    /// Copy the environment state out (tests, checkpoints).
    pub fn read_state(&self) -> Result<(Vec<EnvState>, Vec<EpisodeParams>, Vec<f32>)> {
        let bufs = [&self.state_buf, &self.episode_buf, &self.history_buf];
        let sizes = [
            (self.num_envs * std::mem::size_of::<EnvState>()) as u64,
            (self.num_envs * std::mem::size_of::<EpisodeParams>()) as u64,
            (self.num_envs * self.sim.history_dim() * 4) as u64,
        ];
        let staging = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("state staging_buf"),
            size: sizes.iter().sum(),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("state readback"),
            });
        let mut off = 0;
        for (b, s) in bufs.iter().zip(sizes) {
            encoder.copy_buffer_to_buffer(b, 0, &staging, off, s);
            off += s;
        }
        self.ctx.queue.submit([encoder.finish()]);
        let bytes = self.read_mapped(&staging, off)?;
        let (s, rest) = bytes.split_at(sizes[0] as usize);
        let (e, h) = rest.split_at(sizes[1] as usize);
        Ok((
            bytemuck::allocation::pod_collect_to_vec(s),
            bytemuck::allocation::pod_collect_to_vec(e),
            bytemuck::allocation::pod_collect_to_vec(h),
        ))
    }

    /// Overwrite the environment state (tests: step from identical states; resume).
    pub fn write_state(
        &mut self,
        states: &[EnvState],
        episodes: &[EpisodeParams],
        history: &[f32],
    ) -> Result<()> {
        anyhow::ensure!(
            states.len() == self.num_envs
                && episodes.len() == self.num_envs
                && history.len() == self.num_envs * self.sim.history_dim(),
            "state arrays do not match the batch size"
        );
        self.ctx
            .queue
            .write_buffer(&self.state_buf, 0, bytemuck::cast_slice(states));
        self.ctx
            .queue
            .write_buffer(&self.episode_buf, 0, bytemuck::cast_slice(episodes));
        self.ctx
            .queue
            .write_buffer(&self.history_buf, 0, bytemuck::cast_slice(history));
        Ok(())
    }
}

fn to_env_error(e: anyhow::Error) -> EnvError {
    match e.downcast::<EnvError>() {
        Ok(env) => env,
        Err(other) => EnvError::Device(format!("{other:#}")),
    }
}

impl BatchedEnv for GpuEnv {
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }

    fn snapshot(&self) -> Result<EnvSnapshot, EnvError> {
        let (states, episodes, history) = self.read_state().map_err(to_env_error)?;
        Ok(EnvSnapshot {
            seed: self.sim.seed,
            states,
            episodes,
            history,
        })
    }

    fn restore(&mut self, snap: &EnvSnapshot) -> Result<(), EnvError> {
        self.sim.seed = snap.seed;
        self.ctx
            .queue
            .write_buffer(&self.sim_buf, 0, bytemuck::bytes_of(&self.sim));
        self.write_state(&snap.states, &snap.episodes, &snap.history)
            .map_err(|_| EnvError::OutputShape {
                expected: self.num_envs,
                got: snap.states.len(),
            })
    }

    fn backend_name(&self) -> String {
        format!("wgpu {} ({:?})", self.ctx.info.name, self.ctx.info.backend)
    }

    fn num_envs(&self) -> usize {
        self.num_envs
    }

    fn sim(&self) -> &SimParams {
        &self.sim
    }

    fn reset(&mut self, seed: u32, out: &mut StepOut) -> Result<(), EnvError> {
        if out.num_envs != self.num_envs || out.actor_dim != self.sim.actor_obs_dim() {
            return Err(EnvError::OutputShape {
                expected: self.num_envs,
                got: out.num_envs,
            });
        }
        self.sim.seed = seed;
        self.ctx
            .queue
            .write_buffer(&self.sim_buf, 0, bytemuck::bytes_of(&self.sim));
        self.dispatch(&self.reset_pipeline, 0, true);
        self.read_outputs(out).map_err(to_env_error)
    }

    fn step(&mut self, actions: &[f32], out: &mut StepOut) -> Result<(), EnvError> {
        if out.num_envs != self.num_envs || out.actor_dim != self.sim.actor_obs_dim() {
            return Err(EnvError::OutputShape {
                expected: self.num_envs,
                got: out.num_envs,
            });
        }
        check_actions(self.num_envs, actions)?;
        self.step_k(actions, 1, Some(out)).map_err(to_env_error)
    }
}
