//! Checkpoint files: named tensors in safetensors, raw streamed arrays for the replay buffer,
//! and checkpoint directories committed behind a pointer.
//!
//! A run directory keeps `ckpt/latest-<updates>[.<n>]/` and `ckpt/best-<updates>[.<n>]/` and
//! the pointers `ckpt/latest.json` and `ckpt/best.json`. A checkpoint is written into a
//! staging directory, fsynced, renamed to a name no pointer has ever named, and only then is
//! its pointer replaced (atomically); older checkpoints are deleted after that. The directory
//! a pointer names is never modified or removed, so a run killed at any moment, or stopped by
//! a full disk, still has a whole checkpoint to resume from.

use super::agent::{Critic, Sac};
use super::replay::ReplayBuffer;
use crate::nn::{Adam, Mlp};
use crate::store::{atomic_write, atomic_write_with, sync_dir, write_error, TMP_SUFFIX};
use anyhow::{bail, ensure, Context, Result};
use safetensors::tensor::{Dtype, TensorView};
use std::collections::HashMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// A set of named tensors: `f32` or raw bytes.
#[derive(Default)]
pub struct Tensors {
    f32s: Vec<(String, Vec<usize>, Vec<u8>)>,
}

impl Tensors {
    /// Add an `f32` tensor.
    pub fn add_f32(&mut self, name: &str, shape: &[usize], data: &[f32]) {
        assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "tensor {name}: shape does not match data"
        );
        self.f32s.push((
            name.to_string(),
            shape.to_vec(),
            bytemuck::cast_slice(data).to_vec(),
        ));
    }

    /// Add an opaque byte tensor (Pod structs).
    pub fn add_bytes(&mut self, name: &str, data: &[u8]) {
        self.f32s
            .push((format!("{name}#u8"), vec![data.len()], data.to_vec()));
    }

    /// Add an MLP's layers as `prefix.l{i}.weight` (`[in, out]`) and `prefix.l{i}.bias`.
    pub fn add_mlp(&mut self, prefix: &str, mlp: &Mlp) {
        for l in 0..mlp.num_layers() {
            let (w, b) = mlp.layer_offsets(l);
            let (i, o) = (mlp.sizes[l], mlp.sizes[l + 1]);
            self.add_f32(
                &format!("{prefix}.l{l}.weight"),
                &[i, o],
                &mlp.params[w..w + i * o],
            );
            self.add_f32(&format!("{prefix}.l{l}.bias"), &[o], &mlp.params[b..b + o]);
        }
    }

    /// Serialise with string metadata and write atomically.
    pub fn write(&self, path: &Path, meta: HashMap<String, String>) -> Result<()> {
        let views: Vec<(String, TensorView)> = self
            .f32s
            .iter()
            .map(|(n, s, d)| {
                let dtype = if n.ends_with("#u8") {
                    Dtype::U8
                } else {
                    Dtype::F32
                };
                Ok((
                    n.clone(),
                    TensorView::new(dtype, s.clone(), d)
                        .map_err(|e| anyhow::anyhow!("tensor {n}: {e:?}"))?,
                ))
            })
            .collect::<Result<_>>()?;
        let bytes = safetensors::serialize(views, &Some(meta))
            .map_err(|e| anyhow::anyhow!("safetensors: {e:?}"))?;
        atomic_write(path, &bytes)
    }
}

/// Tensors read back from a file.
pub struct LoadedTensors {
    tensors: HashMap<String, (Dtype, Vec<usize>, Vec<u8>)>,
    /// The file's string metadata.
    pub meta: HashMap<String, String>,
    path: PathBuf,
}

/// Largest layer width a stored network may have (`sac.actor_hidden`'s bound).
pub const MAX_LAYER_WIDTH: usize = 8192;

/// Refuse layer sizes `sizes` (named `what` in the error) that are not 2 to 18 widths, each in
/// [1, [`MAX_LAYER_WIDTH`]]: what a stored network may have.
pub fn check_layer_sizes(what: &str, sizes: &[usize]) -> Result<()> {
    ensure!(
        (2..=18).contains(&sizes.len())
            && sizes.iter().all(|&w| (1..=MAX_LAYER_WIDTH).contains(&w)),
        "{what} = {sizes:?}: must be 2 to 18 widths, each in [1, {MAX_LAYER_WIDTH}]"
    );
    Ok(())
}

impl LoadedTensors {
    /// Read a safetensors file.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| anyhow::anyhow!("{}: not a safetensors file ({e:?})", path.display()))?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let tensors = st
            .tensors()
            .into_iter()
            .map(|(n, v)| (n, (v.dtype(), v.shape().to_vec(), v.data().to_vec())))
            .collect();
        Ok(LoadedTensors {
            tensors,
            meta,
            path: path.to_path_buf(),
        })
    }

    /// An `f32` tensor of the given shape, every value finite.
    pub fn f32(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let (dtype, s, d) = self
            .tensors
            .get(name)
            .with_context(|| format!("{}: tensor {name} missing", self.path.display()))?;
        ensure!(
            *dtype == Dtype::F32,
            "{}: tensor {name} is stored as {dtype:?}, expected F32",
            self.path.display()
        );
        ensure!(
            s == shape,
            "{}: tensor {name} has shape {s:?}, expected {shape:?}",
            self.path.display()
        );
        let v: Vec<f32> = bytemuck::allocation::pod_collect_to_vec(d);
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            bail!(
                "{}: tensor {name} holds {} at index {i}: every value must be finite",
                self.path.display(),
                v[i]
            );
        }
        Ok(v)
    }

    /// A byte tensor.
    pub fn bytes(&self, name: &str) -> Result<&[u8]> {
        let key = format!("{name}#u8");
        let (dtype, _, d) = self
            .tensors
            .get(&key)
            .with_context(|| format!("{}: tensor {name} missing", self.path.display()))?;
        ensure!(
            *dtype == Dtype::U8,
            "{}: tensor {name} is stored as {dtype:?}, expected U8",
            self.path.display()
        );
        Ok(d)
    }

    /// The MLP of layer sizes `sizes` stored under `prefix`: at least an input and an output
    /// width, each in [1, [`MAX_LAYER_WIDTH`]].
    pub fn mlp(&self, prefix: &str, sizes: &[usize]) -> Result<Mlp> {
        check_layer_sizes(
            &format!("{}: {prefix} layer sizes", self.path.display()),
            sizes,
        )?;
        let mut params = Vec::new();
        for l in 0..sizes.len() - 1 {
            params.extend(self.f32(&format!("{prefix}.l{l}.weight"), &[sizes[l], sizes[l + 1]])?);
            params.extend(self.f32(&format!("{prefix}.l{l}.bias"), &[sizes[l + 1]])?);
        }
        Ok(Mlp {
            sizes: sizes.to_vec(),
            params,
            layer_norm: false,
        })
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
    let steps: serde_json::Value = serde_json::from_str(
        t.meta
            .get("sac_steps")
            .context("checkpoint has no sac_steps metadata")?,
    )?;
    let get = |k: &str| {
        steps[k]
            .as_u64()
            .with_context(|| format!("sac_steps.{k} missing"))
    };
    let lr = sac.actor_opt.lr;
    sac.actor = t.mlp("actor", &sac.actor.sizes.clone())?;
    sac.actor_avg = t.mlp("actor_avg", &sac.actor.sizes.clone())?;
    sac.actor_opt = load_adam(t, "actor", sac.actor.params.len(), lr, get("actor")?)?;
    for (name, c) in [("q1", &mut sac.q1), ("q2", &mut sac.q2)] {
        let (sizes, norm) = (c.net.sizes.clone(), c.net.layer_norm);
        let net = t.mlp(name, &sizes)?.with_layer_norm(norm);
        let mut restored = Critic::from_parts(
            net,
            t.mlp(&format!("{name}_target"), &sizes)?
                .with_layer_norm(norm),
            load_adam(t, name, c.net.params.len(), lr, get(name)?)?,
        );
        std::mem::swap(c, &mut restored);
    }
    sac.log_alpha = t.f32("log_alpha", &[1])?[0];
    sac.alpha_opt = load_adam(t, "log_alpha", 1, lr, get("log_alpha")?)?;
    sac.updates = get("updates")?;
    Ok(())
}

/// Replay file tag and format version.
const REPLAY_MAGIC: &[u8; 8] = b"MAVRPL2\n";

/// Stream a replay buffer to `path` (atomically).
pub fn write_replay(path: &Path, r: &ReplayBuffer) -> Result<()> {
    atomic_write_with(path, |w| {
        w.write_all(REPLAY_MAGIC)?;
        for v in [
            r.capacity,
            r.obs_dim,
            r.extra_dim,
            r.critic_dim,
            r.len,
            r.head,
        ] {
            w.write_all(&(v as u64).to_le_bytes())?;
        }
        for a in [
            &r.obs,
            &r.next_tail,
            &r.critic_obs,
            &r.next_critic_obs,
            &r.actions,
            &r.rewards,
        ] {
            w.write_all(bytemuck::cast_slice(a))?;
        }
        w.write_all(&r.flags)?;
        Ok(())
    })
}

/// Read a replay buffer written by [`write_replay`] for a run whose buffer is shaped like
/// `like` (capacity and widths; its contents are ignored). A header that disagrees with it, or
/// a file whose size is not what its header implies, is refused before anything is allocated.
pub fn read_replay(path: &Path, like: &ReplayBuffer) -> Result<ReplayBuffer> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let actual = file
        .metadata()
        .with_context(|| format!("cannot stat {}", path.display()))?
        .len();
    let mut f = std::io::BufReader::new(file);
    let truncated = |what: &str| {
        format!(
            "{}: truncated ({actual} bytes) in its {what}",
            path.display()
        )
    };
    let mut magic = [0u8; 8];
    f.read_exact(&mut magic).with_context(|| truncated("tag"))?;
    if &magic != REPLAY_MAGIC {
        bail!(
            "{}: not a replay file of this build's format ({:?})",
            path.display(),
            String::from_utf8_lossy(REPLAY_MAGIC).trim()
        );
    }
    let mut read_u64 = || -> Result<u64> {
        let mut b = [0u8; 8];
        f.read_exact(&mut b).with_context(|| truncated("header"))?;
        Ok(u64::from_le_bytes(b))
    };
    let (capacity, obs_dim) = (read_u64()?, read_u64()?);
    let extra_dim = read_u64()?;
    let (critic_dim, len, head) = (read_u64()?, read_u64()?, read_u64()?);
    let header = [capacity, obs_dim, extra_dim, critic_dim];
    let expected = [like.capacity, like.obs_dim, like.extra_dim, like.critic_dim].map(|v| v as u64);
    if header != expected {
        bail!(
            "{}: replay header (capacity, obs_dim, extra_dim, critic_dim) = {header:?}, but the run's config gives {expected:?}",
            path.display()
        );
    }
    let head_ok = if len < capacity {
        head == len
    } else {
        head < capacity
    };
    if len > capacity || !head_ok {
        bail!(
            "{}: corrupt replay header (capacity {capacity}, len {len}, head {head})",
            path.display()
        );
    }
    // Every value is 4 bytes but the flags (1 byte per transition).
    let per_row = 4 * (obs_dim + 3 + extra_dim + 2 * critic_dim + 4 + 1) as u128 + 1;
    let header_bytes = 8 + 8 * 6;
    let want = header_bytes + len as u128 * per_row;
    if want != actual as u128 {
        bail!("{}: {actual} bytes, but its header ({len} transitions) implies {want}: the file is truncated or corrupt", path.display());
    }
    let (capacity, obs_dim, extra_dim, critic_dim, len) = (
        capacity as usize,
        obs_dim as usize,
        extra_dim as usize,
        critic_dim as usize,
        len as usize,
    );
    let mut r = ReplayBuffer::new(capacity, obs_dim, extra_dim, critic_dim);
    r.len = len;
    r.head = head as usize;
    let mut read_f32 = |n: usize| -> Result<Vec<f32>> {
        let mut v = vec![0.0f32; n];
        f.read_exact(bytemuck::cast_slice_mut(&mut v))
            .with_context(|| truncated("data"))?;
        Ok(v)
    };
    r.obs = read_f32(len * obs_dim)?;
    r.next_tail = read_f32(len * (3 + extra_dim))?;
    r.critic_obs = read_f32(len * critic_dim)?;
    r.next_critic_obs = read_f32(len * critic_dim)?;
    r.actions = read_f32(len * 4)?;
    r.rewards = read_f32(len)?;
    r.flags = vec![0u8; len];
    f.read_exact(&mut r.flags)
        .with_context(|| truncated("flags"))?;
    Ok(r)
}

/// Prefix of a checkpoint's staging directory; one left by a crash is deleted.
const STAGING_PREFIX: &str = ".staging-";

/// Write a checkpoint of `kind` at update `tag`: `fill` writes into a fresh staging directory,
/// which is fsynced and renamed to `dir/<kind>-<tag>` (with a `.<n>` suffix if that name is
/// taken: a re-save at the same update never touches the directory a pointer names); then
/// `dir/<kind>.json` is pointed at it atomically and only then are the older `<kind>-*`
/// directories deleted. A failed `fill` removes its staging directory and leaves the previous
/// checkpoint and pointer as they were.
pub fn commit_checkpoint(
    dir: &Path,
    kind: &str,
    tag: u64,
    fill: impl FnOnce(&Path) -> Result<()>,
) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    remove_leftovers(dir)?;
    let base = format!("{kind}-{tag:012}");
    let name = (0..)
        .map(|n| {
            if n == 0 {
                base.clone()
            } else {
                format!("{base}.{n}")
            }
        })
        .find(|n| !dir.join(n).exists())
        .expect("an unused name");
    let staging = dir.join(format!("{STAGING_PREFIX}{name}"));
    let written = std::fs::create_dir(&staging)
        .map_err(|e| write_error(e.into(), &staging, 0))
        .and_then(|()| fill(&staging))
        .and_then(|()| sync_dir(&staging));
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(&staging);
        return Err(e);
    }
    let target = dir.join(&name);
    std::fs::rename(&staging, &target).with_context(|| {
        format!(
            "cannot rename {} to {}",
            staging.display(),
            target.display()
        )
    })?;
    sync_dir(dir)?;
    atomic_write(
        &dir.join(format!("{kind}.json")),
        serde_json::json!({ "dir": name }).to_string().as_bytes(),
    )?;
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        let n = e.file_name().to_string_lossy().to_string();
        if n.starts_with(&format!("{kind}-")) && n != name && e.path().is_dir() {
            std::fs::remove_dir_all(e.path()).with_context(|| {
                format!("cannot remove the old checkpoint {}", e.path().display())
            })?;
        }
    }
    sync_dir(dir)?;
    Ok(target)
}

/// Delete what a crash can leave in `dir`: staging directories and temporary files (`*.tmp`),
/// none of which any pointer names.
pub fn remove_leftovers(dir: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for e in entries {
        let e = e?;
        let n = e.file_name().to_string_lossy().to_string();
        let path = e.path();
        if n.starts_with(STAGING_PREFIX) && path.is_dir() {
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("cannot remove the leftover {}", path.display()))?;
        } else if n.ends_with(TMP_SUFFIX) && path.is_file() {
            std::fs::remove_file(&path)
                .with_context(|| format!("cannot remove the leftover {}", path.display()))?;
        }
    }
    Ok(())
}

/// The directory `dir/<kind>.json` points at, if any.
pub fn checkpoint_dir(dir: &Path, kind: &str) -> Result<Option<PathBuf>> {
    let p = dir.join(format!("{kind}.json"));
    if !p.exists() {
        return Ok(None);
    }
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p)?)
        .with_context(|| format!("{} is corrupt", p.display()))?;
    let name = v["dir"]
        .as_str()
        .with_context(|| format!("{} has no dir", p.display()))?;
    ensure!(
        !name.contains(['/', '\\']) && name.starts_with(&format!("{kind}-")),
        "{}: {name:?} is not a {kind} checkpoint name",
        p.display()
    );
    let target = dir.join(name);
    ensure!(
        target.is_dir(),
        "{} names {}, which does not exist",
        p.display(),
        target.display()
    );
    Ok(Some(target))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mavtrack-ckpt-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn write(d: &Path, text: &str) -> Result<()> {
        atomic_write(&d.join("data"), text.as_bytes())
    }

    #[test]
    fn a_resave_at_the_same_update_never_touches_the_directory_a_pointer_names() {
        let d = dir("resave");
        let first = commit_checkpoint(&d, "latest", 20, |p| write(p, "one")).unwrap();
        assert_eq!(checkpoint_dir(&d, "latest").unwrap().unwrap(), first);
        // A second save at the same update goes elsewhere; while it is written the first is whole.
        let second = commit_checkpoint(&d, "latest", 20, |p| {
            assert_eq!(std::fs::read_to_string(first.join("data")).unwrap(), "one");
            write(p, "two")
        })
        .unwrap();
        assert_ne!(first, second);
        assert_eq!(checkpoint_dir(&d, "latest").unwrap().unwrap(), second);
        assert_eq!(std::fs::read_to_string(second.join("data")).unwrap(), "two");
        assert!(
            !first.exists(),
            "the older one is deleted after the pointer moved"
        );
    }

    #[test]
    fn a_failed_save_leaves_the_previous_checkpoint_and_no_leftovers() {
        let d = dir("fail");
        let first = commit_checkpoint(&d, "latest", 10, |p| write(p, "ok")).unwrap();
        let err = commit_checkpoint(&d, "latest", 20, |p| {
            write(p, "partial")?;
            atomic_write_with(&p.join("replay.bin"), |_| {
                Err(std::io::Error::from_raw_os_error(28).into())
            })
        })
        .unwrap_err();
        let msg = format!("{err:#}");
        assert!(
            msg.contains("replay.bin") && msg.contains("disk is full"),
            "{msg}"
        );
        assert_eq!(checkpoint_dir(&d, "latest").unwrap().unwrap(), first);
        assert_eq!(std::fs::read_to_string(first.join("data")).unwrap(), "ok");
        let names: Vec<String> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        assert_eq!(
            names.len(),
            2,
            "the checkpoint and its pointer only: {names:?}"
        );
        // Leftovers of a crash (a staging directory, a temporary pointer) do not block the next save.
        std::fs::create_dir_all(d.join(".staging-latest-000000000030/x")).unwrap();
        std::fs::write(d.join("latest.json.tmp"), "{").unwrap();
        let third = commit_checkpoint(&d, "latest", 30, |p| write(p, "three")).unwrap();
        assert_eq!(checkpoint_dir(&d, "latest").unwrap().unwrap(), third);
        let names: Vec<String> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        assert_eq!(names.len(), 2, "{names:?}");
    }

    #[test]
    fn a_pointer_to_a_missing_or_foreign_directory_is_an_error() {
        let d = dir("pointer");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("latest.json"), r#"{"dir": "latest-000000000010"}"#).unwrap();
        assert!(
            format!("{:#}", checkpoint_dir(&d, "latest").unwrap_err()).contains("does not exist")
        );
        std::fs::write(d.join("latest.json"), r#"{"dir": "../../etc"}"#).unwrap();
        assert!(format!("{:#}", checkpoint_dir(&d, "latest").unwrap_err())
            .contains("not a latest checkpoint name"));
    }
}
