//! The wgpu backend: adapter discovery (`mavtrack info`), device acquisition, the GPU
//! batched environment ([`GpuEnv`]) that runs `shaders/env.wgsl`, the device learner's
//! kernels ([`learner`], [`sac`]), its replay ring ([`ring`]) and the glue of a training
//! iteration resident on the device ([`resident`]).
//!
//! Device acquisition is separate from everything that uses a device, so tests and tools can
//! bring their own ([`GpuContext::from_adapter`]).

/// A kernel's WGSL source: the generated shared declarations (`shaders/shared.wgsl`), then
/// the named files of `shaders/`, in order.
macro_rules! kernel_source {
    ($($file:literal),+) => {
        concat!(
            include_str!("../../shaders/shared.wgsl"),
            $(include_str!(concat!("../../shaders/", $file))),+
        )
    };
}

mod env;
pub mod learner;
pub mod resident;
pub mod ring;
pub mod sac;

pub use env::ENV_WGSL;

pub use env::{DispatchParams, GpuEnv};

use anyhow::{bail, Context, Result};

pub use crate::config::Backend;

/// What `mavtrack info` shows of one adapter.
#[derive(Clone, Debug)]
pub struct AdapterSummary {
    /// Index in [`enumerate`] order (what `--adapter N` selects).
    pub index: usize,
    /// Adapter and driver description.
    pub info: wgpu::AdapterInfo,
    /// Its limits.
    pub limits: wgpu::Limits,
}

impl AdapterSummary {
    /// Software rasterisers (lavapipe, llvmpipe, WARP) report `DeviceType::Cpu`.
    pub fn is_hardware(&self) -> bool {
        !matches!(self.info.device_type, wgpu::DeviceType::Cpu)
    }

    /// One line: index, name, backend, type, driver.
    pub fn line(&self) -> String {
        format!(
            "[{}] {} ({:?}, {:?}, driver {} {})",
            self.index,
            self.info.name,
            self.info.backend,
            self.info.device_type,
            self.info.driver,
            self.info.driver_info
        )
    }
}

fn instance(backends: wgpu::Backends) -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    if std::env::var_os("WGPU_BACKEND").is_none() {
        desc.backends = backends;
    }
    wgpu::Instance::new(desc)
}

/// Every adapter wgpu sees, with the instance that owns them: Vulkan, Metal and DX12, and
/// OpenGL only when none of those has an adapter (or `WGPU_BACKEND` asks for it).
pub fn enumerate() -> (wgpu::Instance, Vec<wgpu::Adapter>) {
    let primary = instance(wgpu::Backends::PRIMARY);
    let adapters = pollster::block_on(primary.enumerate_adapters(wgpu::Backends::all()));
    if !adapters.is_empty() {
        return (primary, adapters);
    }
    let gl = instance(wgpu::Backends::GL);
    let adapters = pollster::block_on(gl.enumerate_adapters(wgpu::Backends::all()));
    (gl, adapters)
}

/// Summaries of every adapter.
pub fn summaries(adapters: &[wgpu::Adapter]) -> Vec<AdapterSummary> {
    adapters
        .iter()
        .enumerate()
        .map(|(index, a)| AdapterSummary {
            index,
            info: a.get_info(),
            limits: a.limits(),
        })
        .collect()
}

/// The preferred adapter: hardware before software, Vulkan before GL, lowest index first.
/// With `selector`: an index, or a case-insensitive substring of the name.
pub fn choose(list: &[AdapterSummary], selector: Option<&str>) -> Result<usize> {
    if let Some(sel) = selector.filter(|s| !s.is_empty()) {
        if let Ok(i) = sel.parse::<usize>() {
            if i < list.len() {
                return Ok(i);
            }
            bail!(
                "--adapter {i}: there are {} adapters (see `mavtrack info`)",
                list.len()
            );
        }
        let low = sel.to_lowercase();
        return list
            .iter()
            .find(|a| a.info.name.to_lowercase().contains(&low))
            .map(|a| a.index)
            .with_context(|| {
                format!("--adapter {sel:?}: no adapter name contains it (see `mavtrack info`)")
            });
    }
    let rank = |a: &AdapterSummary| {
        (
            u8::from(!a.is_hardware()),
            u8::from(a.info.backend != wgpu::Backend::Vulkan),
            a.index,
        )
    };
    list.iter()
        .min_by_key(|a| rank(a))
        .map(|a| a.index)
        .context(NO_ADAPTER)
}

/// A compute-stage buffer binding of `ty` at `binding` (every kernel's layout is made of these).
fn buffer_entry(binding: u32, ty: wgpu::BufferBindingType) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// The message when no adapter exists.
pub const NO_ADAPTER: &str = "no wgpu adapter found: install a Vulkan driver (on Debian/Ubuntu, \
`apt-get install mesa-vulkan-drivers` gives the lavapipe CPU adapter) or use --backend cpu";

/// A device and queue on one adapter (cloning shares them).
#[derive(Clone)]
pub struct GpuContext {
    /// The adapter.
    pub adapter: wgpu::Adapter,
    /// Its description.
    pub info: wgpu::AdapterInfo,
    /// The device (with the adapter's full limits).
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
}

impl GpuContext {
    /// Open a device on `adapter` with all of its limits.
    pub fn from_adapter(adapter: wgpu::Adapter) -> Result<Self> {
        let info = adapter.get_info();
        let desc = wgpu::DeviceDescriptor {
            label: Some("mavtrack device"),
            required_features: wgpu::Features::empty(),
            required_limits: adapter.limits(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc))
            .with_context(|| format!("cannot open a device on {}", info.name))?;
        Ok(GpuContext {
            adapter,
            info,
            device,
            queue,
        })
    }

    /// Open the adapter `selector` picks (see [`choose`]), or the preferred one.
    pub fn open(selector: Option<&str>) -> Result<Self> {
        let (_inst, adapters) = enumerate();
        let list = summaries(&adapters);
        let i = choose(&list, selector)?;
        Self::from_adapter(
            adapters
                .into_iter()
                .nth(i)
                .expect("index from the same list"),
        )
    }
}

/// Resolve `backend` to a context (None: the CPU reference), printing a one-line notice when
/// `auto` falls back.
pub fn resolve(backend: Backend, selector: Option<&str>) -> Result<Option<GpuContext>> {
    match backend {
        Backend::Cpu => Ok(None),
        Backend::Wgpu => Ok(Some(GpuContext::open(selector)?)),
        Backend::Auto => {
            let (_inst, adapters) = enumerate();
            let list = summaries(&adapters);
            let pick = if selector.is_some_and(|s| !s.is_empty()) {
                Some(choose(&list, selector)?)
            } else {
                list.iter().find(|a| a.is_hardware()).map(|a| a.index)
            };
            match pick {
                Some(i) => Ok(Some(GpuContext::from_adapter(
                    adapters
                        .into_iter()
                        .nth(i)
                        .expect("index from the same list"),
                )?)),
                None => {
                    let soft = list
                        .iter()
                        .find(|a| !a.is_hardware())
                        .map(|a| {
                            format!(
                                " (software adapter {} available with --backend wgpu)",
                                a.info.name
                            )
                        })
                        .unwrap_or_default();
                    eprintln!(
                        "notice: no hardware GPU adapter; using the CPU reference backend{soft}"
                    );
                    Ok(None)
                }
            }
        }
    }
}

/// The text of `mavtrack info`.
pub fn info_text() -> String {
    let (_inst, adapters) = enumerate();
    let list = summaries(&adapters);
    let mut s = String::new();
    if list.is_empty() {
        s.push_str(&format!(
            "{NO_ADAPTER}\nbackend auto -> cpu reference ({} threads)\n",
            rayon::current_num_threads()
        ));
        return s;
    }
    for a in &list {
        let l = &a.limits;
        s.push_str(&format!(
            "{}\n    max_storage_buffer_binding_size {} B, max_buffer_size {} B, max_storage_buffers_per_shader_stage {}, \
max_compute_workgroups_per_dimension {}, max_compute_invocations_per_workgroup {}\n",
            a.line(), l.max_storage_buffer_binding_size, l.max_buffer_size, l.max_storage_buffers_per_shader_stage,
            l.max_compute_workgroups_per_dimension, l.max_compute_invocations_per_workgroup
        ));
    }
    let wgpu_pick = choose(&list, None).ok();
    let auto_pick = list.iter().find(|a| a.is_hardware());
    if let Some(i) = wgpu_pick {
        s.push_str(&format!("backend wgpu -> [{i}] {}\n", list[i].info.name));
    }
    match auto_pick {
        Some(a) => s.push_str(&format!("backend auto -> [{}] {}\n", a.index, a.info.name)),
        None => s.push_str("backend auto -> cpu reference (no hardware adapter)\n"),
    }
    s
}

/// The batched environment the config's `backend` (and `adapter`) asks for.
pub fn make_env(
    config: &crate::config::Config,
    num_envs: usize,
) -> Result<Box<dyn crate::env::BatchedEnv>> {
    let selector = Some(config.adapter.as_str()).filter(|s| !s.is_empty());
    Ok(match resolve(config.backend, selector)? {
        Some(ctx) => Box::new(GpuEnv::new(ctx, config, num_envs, 1)?),
        None => Box::new(crate::env::CpuEnv::new(config, num_envs, None)?),
    })
}
