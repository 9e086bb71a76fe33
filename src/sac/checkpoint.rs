//! Checkpoint files: named tensors in safetensors, raw streamed arrays for the replay buffer,
//! and atomic replacement (write a temp file, fsync, rename).
//!
//! A run directory keeps `ckpt/latest-<updates>/` and `ckpt/best-<updates>/` and the pointers
//! `ckpt/latest.json` and `ckpt/best.json`, each replaced atomically after its directory is
//! complete, so a run killed at any moment still has a whole checkpoint to resume from.

use super::agent::{Critic, Sac};
use super::replay::ReplayBuffer;
use crate::nn::{Adam, Mlp};
use anyhow::{bail, ensure, Context, Result};
use safetensors::tensor::{Dtype, TensorView};
use std::collections::HashMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Write `bytes` to `path` atomically: `path.tmp`, fsync, rename.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    atomic_write_with(path, |w| Ok(w.write_all(bytes)?))
}

/// Stream into `path` atomically through a writer.
pub fn atomic_write_with(path: &Path, fill: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> Result<()>) -> Result<()> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    {
        let f = std::fs::File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let mut w = std::io::BufWriter::new(f);
        fill(&mut w)?;
        w.flush()?;
        w.get_ref().sync_all()?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))?;
    Ok(())
}

/// A set of named tensors: `f32` or raw bytes.
#[derive(Default)]
pub struct Tensors {
    f32s: Vec<(String, Vec<usize>, Vec<u8>)>,
}

impl Tensors {
    /// Add an `f32` tensor.
    pub fn add_f32(&mut self, name: &str, shape: &[usize], data: &[f32]) {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "tensor {name}: shape does not match data");
        self.f32s.push((name.to_string(), shape.to_vec(), bytemuck::cast_slice(data).to_vec()));
    }

    /// Add an opaque byte tensor (Pod structs).
    pub fn add_bytes(&mut self, name: &str, data: &[u8]) {
        self.f32s.push((format!("{name}#u8"), vec![data.len()], data.to_vec()));
    }

    /// Add an MLP's layers as `prefix.l{i}.weight` (`[in, out]`) and `prefix.l{i}.bias`.
    pub fn add_mlp(&mut self, prefix: &str, mlp: &Mlp) {
        for l in 0..mlp.num_layers() {
            let (w, b) = mlp.layer_offsets(l);
            let (i, o) = (mlp.sizes[l], mlp.sizes[l + 1]);
            self.add_f32(&format!("{prefix}.l{l}.weight"), &[i, o], &mlp.params[w..w + i * o]);
            self.add_f32(&format!("{prefix}.l{l}.bias"), &[o], &mlp.params[b..b + o]);
        }
    }

    /// Serialise with string metadata and write atomically.
    pub fn write(&self, path: &Path, meta: HashMap<String, String>) -> Result<()> {
        let views: Vec<(String, TensorView)> = self
            .f32s
            .iter()
            .map(|(n, s, d)| {
                let dtype = if n.ends_with("#u8") { Dtype::U8 } else { Dtype::F32 };
                Ok((n.clone(), TensorView::new(dtype, s.clone(), d).map_err(|e| anyhow::anyhow!("tensor {n}: {e:?}"))?))
            })
            .collect::<Result<_>>()?;
        let bytes = safetensors::serialize(views, &Some(meta)).map_err(|e| anyhow::anyhow!("safetensors: {e:?}"))?;
        atomic_write(path, &bytes)
    }
}

/// Tensors read back from a file.
pub struct LoadedTensors {
    tensors: HashMap<String, (Vec<usize>, Vec<u8>)>,
    /// The file's string metadata.
    pub meta: HashMap<String, String>,
    path: PathBuf,
}

impl LoadedTensors {
    /// Read a safetensors file.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| anyhow::anyhow!("{}: not a safetensors file ({e:?})", path.display()))?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let tensors = st.tensors().into_iter().map(|(n, v)| (n, (v.shape().to_vec(), v.data().to_vec()))).collect();
        Ok(LoadedTensors { tensors, meta, path: path.to_path_buf() })
    }

    /// An `f32` tensor of the given shape.
    pub fn f32(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let (s, d) = self.tensors.get(name).with_context(|| format!("{}: tensor {name} missing", self.path.display()))?;
        ensure!(s == shape, "{}: tensor {name} has shape {s:?}, expected {shape:?}", self.path.display());
        Ok(bytemuck::allocation::pod_collect_to_vec(d))
    }

    /// A byte tensor.
    pub fn bytes(&self, name: &str) -> Result<&[u8]> {
        let key = format!("{name}#u8");
        Ok(&self.tensors.get(&key).with_context(|| format!("{}: tensor {name} missing", self.path.display()))?.1)
    }

    /// Whether the file holds a tensor of this name.
    pub fn has(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// The MLP of layer sizes `sizes` stored under `prefix`.
    pub fn mlp(&self, prefix: &str, sizes: &[usize]) -> Result<Mlp> {
        let mut params = Vec::new();
        for l in 0..sizes.len() - 1 {
            params.extend(self.f32(&format!("{prefix}.l{l}.weight"), &[sizes[l], sizes[l + 1]])?);
            params.extend(self.f32(&format!("{prefix}.l{l}.bias"), &[sizes[l + 1]])?);
        }
        Ok(Mlp { sizes: sizes.to_vec(), params })
    }
}

fn add_adam(t: &mut Tensors, prefix: &str, a: &Adam) {
    t.add_f32(&format!("{prefix}.adam_m"), &[a.m.len()], &a.m);
    t.add_f32(&format!("{prefix}.adam_v"), &[a.v.len()], &a.v);
}

fn load_adam(t: &LoadedTensors, prefix: &str, n: usize, lr: f32, steps: u64) -> Result<Adam> {
    let mut a = Adam::new(n, lr);
    a.m = t.f32(&format!("{prefix}.adam_m"), &[n])?;
    a.v = t.f32(&format!("{prefix}.adam_v"), &[n])?;
    a.t = steps;
    Ok(a)
}

/// Everything of a [`Sac`] as tensors; the Adam step counts go in the returned metadata.
pub fn sac_tensors(sac: &Sac, t: &mut Tensors) -> HashMap<String, String> {
    t.add_mlp("actor", &sac.actor);
    t.add_mlp("actor_avg", &sac.actor_avg);
    add_adam(t, "actor", &sac.actor_opt);
    for (name, c) in [("q1", &sac.q1), ("q2", &sac.q2)] {
        t.add_mlp(name, &c.net);
        t.add_mlp(&format!("{name}_target"), &c.target);
        add_adam(t, name, &c.opt);
    }
    t.add_f32("log_alpha", &[1], &[sac.log_alpha]);
    add_adam(t, "log_alpha", &sac.alpha_opt);
    let steps = serde_json::json!({
        "updates": sac.updates,
        "actor": sac.actor_opt.t, "q1": sac.q1.opt.t, "q2": sac.q2.opt.t, "log_alpha": sac.alpha_opt.t,
    });
    HashMap::from([("sac_steps".to_string(), steps.to_string())])
}

/// Restore a [`Sac`] saved by [`sac_tensors`] into `sac` (built from the same config).
pub fn load_sac(t: &LoadedTensors, sac: &mut Sac) -> Result<()> {
    let steps: serde_json::Value = serde_json::from_str(t.meta.get("sac_steps").context("checkpoint has no sac_steps metadata")?)?;
    let get = |k: &str| steps[k].as_u64().with_context(|| format!("sac_steps.{k} missing"));
    let lr = sac.actor_opt.lr;
    sac.actor = t.mlp("actor", &sac.actor.sizes.clone())?;
    // Checkpoints from before the averaged actor existed deploy the live actor.
    sac.actor_avg = if t.has("actor_avg.l0.weight") { t.mlp("actor_avg", &sac.actor.sizes.clone())? } else { sac.actor.clone() };
    sac.actor_opt = load_adam(t, "actor", sac.actor.params.len(), lr, get("actor")?)?;
    for (name, c) in [("q1", &mut sac.q1), ("q2", &mut sac.q2)] {
        let sizes = c.net.sizes.clone();
        let net = t.mlp(name, &sizes)?;
        let mut restored = Critic::from_parts(net, t.mlp(&format!("{name}_target"), &sizes)?, load_adam(t, name, c.net.params.len(), lr, get(name)?)?);
        std::mem::swap(c, &mut restored);
    }
    sac.log_alpha = t.f32("log_alpha", &[1])?[0];
    sac.alpha_opt = load_adam(t, "log_alpha", 1, lr, get("log_alpha")?)?;
    sac.updates = get("updates")?;
    Ok(())
}

/// Replay file tag. Version 1 (no extra values after the history) is still read.
const REPLAY_MAGIC: &[u8; 8] = b"MAVRPL2\n";
const REPLAY_MAGIC_V1: &[u8; 8] = b"MAVRPL1\n";

/// Stream a replay buffer to `path` (atomically).
pub fn write_replay(path: &Path, r: &ReplayBuffer) -> Result<()> {
    atomic_write_with(path, |w| {
        w.write_all(REPLAY_MAGIC)?;
        for v in [r.capacity, r.obs_dim, r.extra_dim, r.critic_dim, r.len, r.head] {
            w.write_all(&(v as u64).to_le_bytes())?;
        }
        for a in [&r.obs, &r.next_tail, &r.critic_obs, &r.next_critic_obs, &r.actions, &r.rewards] {
            w.write_all(bytemuck::cast_slice(a))?;
        }
        w.write_all(&r.flags)?;
        Ok(())
    })
}

/// Read a replay buffer written by [`write_replay`].
pub fn read_replay(path: &Path) -> Result<ReplayBuffer> {
    let mut f = std::io::BufReader::new(std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?);
    let mut magic = [0u8; 8];
    f.read_exact(&mut magic)?;
    let v1 = &magic == REPLAY_MAGIC_V1;
    if !v1 && &magic != REPLAY_MAGIC {
        bail!("{}: not a mavtrack replay file", path.display());
    }
    let mut read_u64 = || -> Result<usize> {
        let mut b = [0u8; 8];
        f.read_exact(&mut b)?;
        Ok(u64::from_le_bytes(b) as usize)
    };
    let (capacity, obs_dim) = (read_u64()?, read_u64()?);
    let extra_dim = if v1 { 0 } else { read_u64()? };
    let (critic_dim, len, headpos) = (read_u64()?, read_u64()?, read_u64()?);
    if obs_dim < extra_dim + 3 || (obs_dim - extra_dim) % 3 != 0 || capacity == 0 || len > capacity {
        bail!("{}: corrupt replay header (capacity {capacity}, obs_dim {obs_dim}, extra_dim {extra_dim}, len {len})", path.display());
    }
    let mut r = ReplayBuffer::new(capacity, obs_dim, extra_dim, critic_dim);
    r.len = len;
    r.head = headpos;
    let mut read_f32 = |n: usize| -> Result<Vec<f32>> {
        let mut v = vec![0.0f32; n];
        f.read_exact(bytemuck::cast_slice_mut(&mut v))?;
        Ok(v)
    };
    r.obs = read_f32(len * obs_dim)?;
    r.next_tail = read_f32(len * (3 + extra_dim))?;
    r.critic_obs = read_f32(len * critic_dim)?;
    r.next_critic_obs = read_f32(len * critic_dim)?;
    r.actions = read_f32(len * 4)?;
    r.rewards = read_f32(len)?;
    r.flags = vec![0u8; len];
    f.read_exact(&mut r.flags)?;
    Ok(r)
}

/// Make `dir/<kind>-<tag>/`, let `fill` write into it, then point `dir/<kind>.json` at it
/// atomically and remove older `<kind>-*` directories.
pub fn commit_checkpoint(dir: &Path, kind: &str, tag: u64, fill: impl FnOnce(&Path) -> Result<()>) -> Result<PathBuf> {
    std::fs::create_dir_all(dir)?;
    let name = format!("{kind}-{tag:012}");
    let target = dir.join(&name);
    if target.exists() {
        std::fs::remove_dir_all(&target)?;
    }
    std::fs::create_dir_all(&target)?;
    fill(&target)?;
    atomic_write(&dir.join(format!("{kind}.json")), serde_json::json!({ "dir": name }).to_string().as_bytes())?;
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        let n = e.file_name().to_string_lossy().to_string();
        if n.starts_with(&format!("{kind}-")) && n != name && e.path().is_dir() {
            std::fs::remove_dir_all(e.path())?;
        }
    }
    Ok(target)
}

/// The directory `dir/<kind>.json` points at, if any.
pub fn checkpoint_dir(dir: &Path, kind: &str) -> Result<Option<PathBuf>> {
    let p = dir.join(format!("{kind}.json"));
    if !p.exists() {
        return Ok(None);
    }
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p)?).with_context(|| format!("{} is corrupt", p.display()))?;
    let name = v["dir"].as_str().with_context(|| format!("{} has no dir", p.display()))?;
    Ok(Some(dir.join(name)))
}
