//! A trained policy outside mavtrack: the vehicle's contract ([`contract`]), C99 ([`c`]) and
//! ONNX ([`onnx`]) exports, and `mavtrack act`, the reference an onboard port is compared
//! against: the policy applied to observations from a CSV file.

pub mod c;
pub mod contract;
pub mod onnx;

use crate::config::Config;
use crate::eval::{cell_config, run_cell_acting};
use crate::sac::policy::Policy;
use crate::sac::squash::ACT;
use anyhow::{bail, ensure, Context, Result};
use std::path::Path;

/// The actor's layers as the exports compute them: `(n_in, n_out, W [n_in, n_out], b [n_out])`
/// in [`crate::nn::Mlp`]'s layout, the last cut to its mean columns (the log-std half is
/// unused when acting).
pub fn mean_head_layers(policy: &Policy) -> Vec<(usize, usize, Vec<f32>, Vec<f32>)> {
    let mlp = &policy.actor;
    (0..mlp.num_layers())
        .map(|l| {
            let (n_in, n_out) = (mlp.sizes[l], mlp.sizes[l + 1]);
            let (w, b) = mlp.layer_offsets(l);
            let keep = if l + 1 == mlp.num_layers() {
                ACT
            } else {
                n_out
            };
            let weights = (0..n_in)
                .flat_map(|i| {
                    mlp.params[w + i * n_out..w + i * n_out + keep]
                        .iter()
                        .copied()
                })
                .collect();
            (n_in, keep, weights, mlp.params[b..b + keep].to_vec())
        })
        .collect()
}

/// `header` then `rows` (one per chunk of `width` floats, shortest round-trip text) as a CSV
/// file, written atomically.
fn write_csv<'a>(
    path: &Path,
    header: impl IntoIterator<Item = &'a str>,
    values: &[f32],
    width: usize,
) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header)?;
    for row in values.chunks_exact(width) {
        w.write_record(row.iter().map(|x| format!("{x:?}")))?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?;
    crate::store::atomic_write(path, &bytes)
}

/// The actions the vehicle receives for a batch of observations: [`Policy::act`] (scale,
/// trim) saturated to [-1, 1], as the environment saturates them.
pub fn vehicle_action(policy: &mut Policy, obs: &[f32], actions: &mut [f32]) {
    policy.act(obs, actions);
    actions.iter_mut().for_each(|a| *a = a.clamp(-1.0, 1.0));
}

/// Observations from a CSV file whose header names every column of the contract
/// ([`contract::observation`]) once, in any order; one row per observation. Returns the
/// observations row-major in the contract's order.
pub fn read_observations(policy: &Policy, path: &Path) -> Result<Vec<f32>> {
    let names: Vec<String> = contract::observation(policy)
        .into_iter()
        .map(|e| e.name)
        .collect();
    let mut rdr =
        csv::Reader::from_path(path).with_context(|| format!("cannot read {}", path.display()))?;
    let header = rdr.headers()?.clone();
    for h in &header {
        ensure!(
            names.iter().any(|n| n == h),
            "{}: column {h:?} is not an observation entry of this policy (its columns: {})",
            path.display(),
            names.join(",")
        );
    }
    let cols: Vec<usize> = names
        .iter()
        .map(|n| {
            header.iter().position(|h| h == n).with_context(|| {
                format!("{}: no column {n:?} (the policy reads it)", path.display())
            })
        })
        .collect::<Result<_>>()?;
    let mut obs = Vec::new();
    for (r, rec) in rdr.records().enumerate() {
        let rec = rec.with_context(|| format!("{}: row {}", path.display(), r + 1))?;
        for (&c, name) in cols.iter().zip(&names) {
            let text = rec.get(c).unwrap_or("");
            let v: f32 = text.trim().parse().map_err(|_| {
                anyhow::anyhow!(
                    "{}: row {}, column {name}: {text:?} is not a number",
                    path.display(),
                    r + 1
                )
            })?;
            if !v.is_finite() {
                bail!(
                    "{}: row {}, column {name}: {v} is not finite",
                    path.display(),
                    r + 1
                );
            }
            obs.push(v);
        }
    }
    Ok(obs)
}

/// `mavtrack act`: the policy's actions for the observations of `obs_csv`, written to
/// `out_csv` with the contract's action columns ([`contract::ACTION_NAMES`]). Returns the
/// number of rows.
pub fn act_csv(policy: &mut Policy, obs_csv: &Path, out_csv: &Path) -> Result<usize> {
    let obs = read_observations(policy, obs_csv)?;
    let rows = obs.len() / policy.actor.input_dim();
    let mut actions = vec![0.0f32; rows * ACT];
    vehicle_action(policy, &obs, &mut actions);
    write_csv(out_csv, contract::ACTION_NAMES, &actions, ACT)?;
    Ok(rows)
}

/// The first `steps` observations of run 0 of the test cell (`alpha`, `delay`) of `config`
/// (validation model, `eval.*`), flown by `policy`: a recorded episode for a worked example.
pub fn record_episode(
    policy: &Policy,
    config: &Config,
    alpha: f64,
    delay: f64,
    steps: usize,
) -> Result<Vec<f32>> {
    let mut p = policy.clone();
    let mut rec = Vec::new();
    let limit = steps * policy.actor.input_dim();
    run_cell_acting(
        &cell_config(config, alpha, delay),
        policy,
        1,
        &mut |o: &[f32], a: &mut [f32]| {
            if rec.len() < limit {
                rec.extend_from_slice(o);
            }
            p.act(o, a);
        },
    )?;
    Ok(rec)
}

/// Observations as CSV with the contract's column names, one row each.
pub fn write_observations(policy: &Policy, obs: &[f32], path: &Path) -> Result<()> {
    let names: Vec<String> = contract::observation(policy)
        .into_iter()
        .map(|e| e.name)
        .collect();
    write_csv(
        path,
        names.iter().map(String::as_str),
        obs,
        policy.actor.input_dim(),
    )
}
