//! `mavtrack rollout`: open-loop replay of an action sequence from a given initial state
//! (debugging, system identification, cross-checks against other simulators), and a smoke
//! run of a scripted policy on a batch.

use crate::config::Config;
use crate::env::kernel::{observe_step, EnvSlot, Stepped};
use crate::env::observe::observe;
use crate::env::params::family;
use crate::env::target::target_at;
use crate::env::{flags, BatchedEnv, CpuEnv, EnvState, EpisodeParams, SimParams, StepOut, ACT_DIM};
use crate::limits::CMD_BUF_LEN;
use crate::math::{body_z, cross, matrix_to_quat, norm, quat_normalize, rotate_inv, Vec3};
use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::io::Write;
use std::path::Path;

/// Target trajectory of an initial-state file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    /// `fixed`, `sinusoid` or `ramp`.
    pub family: String,
    /// Target position at t = 0, m.
    pub p0: [f64; 3],
    /// Sinusoid amplitudes, m.
    #[serde(default)]
    pub amplitude: [f64; 3],
    /// Sinusoid frequencies, Hz.
    #[serde(default)]
    pub frequency: [f64; 3],
    /// Sinusoid phases, rad.
    #[serde(default)]
    pub phase: [f64; 3],
    /// Ramp velocity, m/s.
    #[serde(default)]
    pub velocity: [f64; 3],
    /// Stop start time, s.
    #[serde(default)]
    pub stop_start: f64,
    /// Stop duration, s (0: no stop).
    #[serde(default)]
    pub stop_duration: f64,
}

/// An initial-state file (`--init STATE.json`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitSpec {
    /// Tracker position, m.
    pub p: [f64; 3],
    /// Tracker velocity, m/s.
    #[serde(default)]
    pub v: [f64; 3],
    /// Attitude as a unit quaternion `[w, x, y, z]` (give this or `rotation`).
    pub quaternion: Option<[f64; 4]>,
    /// Attitude as a row-major rotation matrix R (body to world).
    pub rotation: Option<[[f64; 3]; 3]>,
    /// Total thrust, N.
    pub thrust: f64,
    /// Gain alpha.
    pub alpha: f64,
    /// Control delay, s.
    pub delay: f64,
    /// Target trajectory.
    pub target: TargetSpec,
}

/// `x` for a message: in exponent notation when very large or small (`1e300`, not 301 digits).
fn num(x: f64) -> String {
    if x != 0.0 && !(1e-4..1e6).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        x.to_string()
    }
}

/// `v` as `f32`, each entry inside `[-max, max]` (in `unit`); the error names the entry.
fn within3(field: &str, v: [f64; 3], max: f64, unit: &str) -> Result<[f32; 3]> {
    for (i, x) in v.iter().enumerate() {
        if !(x.is_finite() && x.abs() <= max) {
            bail!(
                "{field}[{i}] = {}: must be in [-{max}, {max}] {unit}",
                num(*x)
            );
        }
    }
    Ok(v.map(|x| x as f32))
}

/// Largest |position| of an initial-state file, m: the distance at which a run counts as
/// diverged (1 km).
pub const MAX_POSITION: f64 = 1e3;
/// Largest |velocity| of an initial-state file, m/s.
pub const MAX_VELOCITY: f64 = 100.0;

impl InitSpec {
    /// Check the file against the config and build the kernel structs.
    pub fn to_kernel(&self, sim: &SimParams) -> Result<(EnvState, EpisodeParams)> {
        let q = match (self.quaternion, self.rotation) {
            (Some(q), None) => {
                let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
                if !(n - 1.0).abs().le(&1e-3) {
                    bail!("quaternion = {q:?}: must be a unit quaternion [w, x, y, z] (norm {n})");
                }
                quat_normalize(q.map(|x| x as f32))
            }
            (None, Some(m)) => matrix_to_quat(m)
                .context("rotation: not a rotation matrix (R^T R = I, det R = 1, to 1e-3)")?,
            _ => bail!("give exactly one of `quaternion` and `rotation`"),
        };
        if !(self.thrust >= sim.thrust_min as f64 && self.thrust <= sim.thrust_max as f64) {
            bail!(
                "thrust = {}: must be in [{}, {}] N",
                num(self.thrust),
                sim.thrust_min,
                sim.thrust_max
            );
        }
        if !(self.alpha > 0.0 && self.alpha <= 10.0) {
            bail!("alpha = {}: must be in (0, 10]", num(self.alpha));
        }
        let max_delay = CMD_BUF_LEN as f64 * sim.ts as f64;
        if !(self.delay >= 0.0 && self.delay <= max_delay) {
            bail!("delay = {}: must be in [0, {max_delay}] s", num(self.delay));
        }
        let t = &self.target;
        let fam = match t.family.as_str() {
            "fixed" => family::FIXED,
            "sinusoid" => family::SINUSOID,
            "ramp" => family::RAMP,
            other => bail!("target.family = {other:?}: must be one of fixed, sinusoid, ramp"),
        };
        if !(t.stop_start >= 0.0
            && t.stop_duration >= 0.0
            && t.stop_start.is_finite()
            && t.stop_duration.is_finite())
        {
            bail!(
                "target.stop_start / stop_duration = {} / {}: must be finite and >= 0",
                t.stop_start,
                t.stop_duration
            );
        }
        if !(t.frequency.iter().all(|f| (0.0..=100.0).contains(f))) {
            bail!(
                "target.frequency = {:?}: each must be in [0, 100] Hz",
                t.frequency
            );
        }
        if !(t.stop_start <= 1e6 && t.stop_duration <= 1e6) {
            bail!(
                "target.stop_start / stop_duration = {} / {}: must be in [0, 1e6] s",
                t.stop_start,
                t.stop_duration
            );
        }
        let (p_max, v_max) = (MAX_POSITION, MAX_VELOCITY);
        let state = EnvState::start(
            within3("p", self.p, p_max, "m")?,
            within3("v", self.v, v_max, "m/s")?,
            q,
            self.thrust as f32,
            0,
        );
        let ep = EpisodeParams {
            alpha: self.alpha as f32,
            delay: self.delay as f32,
            family: fam,
            stop_start: t.stop_start as f32,
            stop_duration: t.stop_duration as f32,
            target_p0: within3("target.p0", t.p0, p_max, "m")?,
            amplitude: within3("target.amplitude", t.amplitude, p_max, "m")?,
            frequency: within3("target.frequency", t.frequency, 100.0, "Hz")?,
            phase: within3("target.phase", t.phase, 100.0, "rad")?,
            ramp_velocity: within3("target.velocity", t.velocity, v_max, "m/s")?,
        };
        Ok((state, ep))
    }
}

/// The header an actions CSV must start with.
pub const ACTIONS_HEADER: [&str; ACT_DIM] = ["a0", "a1", "a2", "a3"];

/// Read an actions CSV: the header `a0,a1,a2,a3`, then at least one row of 4 normalised values,
/// each in [-1, 1]. Rows are numbered as in the file (the header is row 1); any bad value is
/// an error naming its row, column and value, never a clamp.
pub fn read_actions(path: &Path) -> Result<Vec<[f32; 4]>> {
    let name = path.display();
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_path(path)
        .with_context(|| format!("cannot read {name}"))?;
    let header = rdr
        .headers()
        .with_context(|| format!("{name}: row 1 (the header)"))?
        .clone();
    if header.iter().ne(ACTIONS_HEADER) {
        bail!("{name}: row 1 is {:?}: must be the header a0,a1,a2,a3 (a file without it would lose its first action)", header.iter().collect::<Vec<_>>().join(","));
    }
    let mut out = Vec::new();
    for (i, rec) in rdr.records().enumerate() {
        let row = i + 2;
        let rec = rec.with_context(|| format!("{name}: row {row}"))?;
        if rec.len() != ACT_DIM {
            bail!(
                "{name}: row {row} has {} columns, expected 4 (a0..a3 in [-1, 1])",
                rec.len()
            );
        }
        let mut a = [0.0f32; 4];
        for (j, field) in rec.iter().enumerate() {
            let v: f32 = field.parse().with_context(|| {
                format!("{name}: row {row}, column a{j}: {field:?} is not a number")
            })?;
            if !(-1.0..=1.0).contains(&v) {
                bail!("{name}: row {row}, column a{j} = {field}: must be in [-1, 1] (normalised actions)");
            }
            a[j] = v;
        }
        out.push(a);
    }
    if out.is_empty() {
        bail!("{name}: no actions after the header: give at least one row a0,a1,a2,a3");
    }
    Ok(out)
}

/// One row of a replay.
#[derive(Clone, Debug)]
pub struct ReplayRow {
    /// Step index (0: the initial state).
    pub step: u32,
    /// State after the step.
    pub state: EnvState,
    /// Target position, m.
    pub target: Vec3,
    /// Output y, m.
    pub y: Vec3,
    /// Reward terms (zero on row 0).
    pub reward: [f32; 4],
    /// Flag bits.
    pub flags: u32,
}

/// Replay `actions` from `(state, ep)` with no noise and no auto-reset; stops after the
/// step that ends the episode.
pub fn replay(
    sim: &SimParams,
    state: EnvState,
    ep: &EpisodeParams,
    actions: &[[f32; 4]],
) -> Vec<ReplayRow> {
    let mut rows = Vec::with_capacity(actions.len() + 1);
    let o = observe(sim, ep, &state, [0.0; 3]);
    rows.push(ReplayRow {
        step: 0,
        state,
        target: target_at(ep, 0.0).p,
        y: o.y,
        reward: [0.0; 4],
        flags: 0,
    });
    let (mut s, mut ep_mut) = (state, *ep);
    // The kernel's history and actor observation (not reported by a replay).
    let (mut hist, mut actor_obs) = (
        vec![0.0f32; sim.history_dim()],
        vec![0.0f32; sim.actor_obs_dim()],
    );
    for &a in actions {
        debug_assert!(
            a.iter().all(|x| (-1.0..=1.0).contains(x)),
            "read_actions checks the range"
        );
        let mut slot = EnvSlot {
            state: &mut s,
            ep: &mut ep_mut,
            hist: &mut hist,
        };
        let Stepped {
            obs: o, terms: r, ..
        } = observe_step(sim, 0, &mut slot, a, &mut actor_obs);
        let t = s.step as f32 * sim.ts;
        rows.push(ReplayRow {
            step: s.step,
            state: s,
            target: target_at(ep, t).p,
            y: o.y,
            reward: [r.reward, r.r_e, r.r_v, r.r_u],
            flags: r.flags,
        });
        if r.flags & (flags::TERMINATED | flags::TRUNCATED) != 0 {
            break;
        }
    }
    rows
}

/// Write replay rows as CSV.
pub fn write_replay_csv(sim: &SimParams, rows: &[ReplayRow], out: &Path) -> Result<()> {
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?,
    );
    writeln!(w, "step,t,p_x,p_y,p_z,v_x,v_y,v_z,q_w,q_x,q_y,q_z,thrust,target_x,target_y,target_z,y_x,y_y,y_z,e_norm,reward,r_e,r_v,r_u,terminated,truncated,collision,lost")?;
    let yr = sim.set_point();
    for r in rows {
        let s = &r.state;
        let e = norm([yr[0] - r.y[0], yr[1] - r.y[1], yr[2] - r.y[2]]);
        let f = |b: u32| u8::from(r.flags & b != 0);
        writeln!(
            w,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.step,
            r.step as f32 * sim.ts,
            s.p[0],
            s.p[1],
            s.p[2],
            s.v[0],
            s.v[1],
            s.v[2],
            s.q[0],
            s.q[1],
            s.q[2],
            s.q[3],
            s.thrust,
            r.target[0],
            r.target[1],
            r.target[2],
            r.y[0],
            r.y[1],
            r.y[2],
            e,
            r.reward[0],
            r.reward[1],
            r.reward[2],
            r.reward[3],
            f(flags::TERMINATED),
            f(flags::TRUNCATED),
            f(flags::COLLISION),
            f(flags::LOST)
        )?;
    }
    w.flush()?;
    Ok(())
}

/// Run `mavtrack rollout --init --actions --out`.
pub fn run_replay(config: &Config, init: &Path, actions: &Path, out: &Path) -> Result<usize> {
    let sim = SimParams::from_config(config);
    let text =
        std::fs::read_to_string(init).with_context(|| format!("cannot read {}", init.display()))?;
    let spec: InitSpec = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a valid initial-state file", init.display()))?;
    let (state, ep) = spec
        .to_kernel(&sim)
        .with_context(|| format!("{}", init.display()))?;
    let acts = read_actions(actions)?;
    let rows = replay(&sim, state, &ep, &acts);
    write_replay_csv(&sim, &rows, out)?;
    Ok(rows.len() - 1)
}

/// Scripted policies for smoke runs and as baselines in tests.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ScriptedPolicy {
    /// All-zero action: hold the rates at zero and the thrust constant.
    Zero,
    /// Uniform random actions in [-1, 1]^4.
    Random,
    /// State feedback that levels the attitude and holds the altitude (ignores the target).
    Hover,
}

/// Actions of a scripted policy for the whole batch (the hover policy reads the true state).
pub fn scripted_actions(
    policy: ScriptedPolicy,
    env: &CpuEnv,
    rng: &mut impl rand::Rng,
    actions: &mut [f32],
) {
    let sim = env.sim();
    for (i, a) in actions.chunks_exact_mut(ACT_DIM).enumerate() {
        match policy {
            ScriptedPolicy::Zero => a.fill(0.0),
            ScriptedPolicy::Random => a.iter_mut().for_each(|x| *x = rng.gen_range(-1.0..=1.0)),
            ScriptedPolicy::Hover => {
                let s = &env.states[i];
                let b = body_z(s.q);
                let w = rotate_inv(s.q, cross(b, [0.0, 0.0, 1.0]));
                // Nominal-mass thrust that cancels gravity and damps vertical speed.
                let f_des = sim.nominal_mass * (sim.gravity - 2.0 * s.v[2]) / b[2].max(0.2);
                a[0] = (4.0 * w[0] / sim.max_body_rate).clamp(-1.0, 1.0);
                a[1] = (4.0 * w[1] / sim.max_body_rate).clamp(-1.0, 1.0);
                a[2] = 0.0;
                a[3] = (5.0 * (f_des - s.thrust) / sim.max_thrust_rate).clamp(-1.0, 1.0);
            }
        }
    }
}

/// Summary of a smoke run.
#[derive(Clone, Debug, Default)]
pub struct SmokeSummary {
    /// Episodes that ended.
    pub episodes: u64,
    /// Mean return of ended episodes.
    pub mean_return: f64,
    /// Mean |e| over every step, m.
    pub mean_err: f64,
    /// Collisions.
    pub collisions: u64,
    /// Lost targets.
    pub lost: u64,
    /// Time-limit truncations.
    pub truncations: u64,
    /// Environment steps per second.
    pub steps_per_sec: f64,
}

/// Run a scripted policy on `num_envs` environments for `steps` batched steps.
pub fn run_smoke(
    config: &Config,
    policy: ScriptedPolicy,
    num_envs: usize,
    steps: usize,
    progress: bool,
) -> Result<SmokeSummary> {
    use rand::SeedableRng;
    let mut env = CpuEnv::new(config, num_envs, None)?;
    let mut out = StepOut::new(num_envs, env.sim());
    env.reset(config.seed, &mut out)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(config.seed as u64);
    let mut actions = vec![0.0f32; num_envs * ACT_DIM];
    let bar = crate::progress::progress_bar(steps as u64, "steps", progress);
    let mut sum = SmokeSummary::default();
    let (mut ret_sum, mut err_sum) = (0.0f64, 0.0f64);
    let t0 = std::time::Instant::now();
    for _ in 0..steps {
        scripted_actions(policy, &env, &mut rng, &mut actions);
        env.step(&actions, &mut out)?;
        for inf in &out.info {
            err_sum += inf.track_err as f64;
            if inf.done() {
                sum.episodes += 1;
                ret_sum += inf.ep_return as f64;
                sum.collisions += u64::from(inf.flags & flags::COLLISION != 0);
                sum.lost += u64::from(inf.flags & flags::LOST != 0);
                sum.truncations += u64::from(inf.truncated());
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    sum.mean_return = if sum.episodes > 0 {
        ret_sum / sum.episodes as f64
    } else {
        f64::NAN
    };
    sum.mean_err = err_sum / (steps * num_envs) as f64;
    sum.steps_per_sec = (steps * num_envs) as f64 / secs;
    Ok(sum)
}
