//! Monte Carlo evaluation (paper section IV-B, Table II): controllers run on a grid of
//! alpha x delay, `runs` runs per cell, on the validation model with measurement noise, on
//! sinusoid and ramp targets. Every cell and controller sees the same trajectories: run `r`
//! of every cell is environment `r` of episode 0 of the evaluation seed.
//!
//! Metric: mean and standard deviation of the tracking error |e| (noise-free), in cm, over
//! all steps of all runs of a cell. Runs are not cut at a collision; collisions (|y| < y_m
//! at some step), losses (|y| > lost distance at some step) and divergences (a non-finite
//! state or |y| > 1000 m, after which the run stops) are counted per cell. Beside it, each
//! cell's mean reward per step (eq. 11: what the agent maximises) and its error per second
//! since the start (the approach).

pub mod report;
pub mod suite;

use crate::config::{Config, StartThrust};
use crate::control::{Lqg, LqgDesign};
use crate::env::kernel::{env_reset, observe_step, EnvSlot};
use crate::env::observe::CRITIC_OBS_DIM;
use crate::env::params::thrust_rate_mapping;
use crate::env::{EnvState, EpisodeParams, SimParams};
use crate::math::{norm, Vec3};
use crate::sac::policy::Policy;
use anyhow::Result;
use rayon::prelude::*;
use serde::Serialize;

/// A controller under evaluation.
#[derive(Clone, Debug)]
pub enum Controller {
    /// A trained policy (deterministic actions).
    Policy(Box<Policy>),
    /// The LQG baseline.
    Lqg(Box<LqgDesign>),
}

impl Controller {
    /// Short name for tables.
    pub fn name(&self) -> &'static str {
        match self {
            Controller::Policy(_) => "RL",
            Controller::Lqg(_) => "LQ",
        }
    }
}

/// What one cell measured.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CellResult {
    /// Controller name.
    pub method: String,
    /// Gain alpha.
    pub alpha: f64,
    /// Delay, s.
    pub delay: f64,
    /// Mean |e| over all steps of all runs, cm.
    pub mean_cm: f64,
    /// Standard deviation of |e| over the same steps, cm.
    pub std_cm: f64,
    /// Root mean square of e's body-frame x component (the camera's optical axis) over the
    /// same steps, cm; with `rms_y_cm` and `rms_z_cm`, which axis the error is on (their squares
    /// sum to the mean of |e|^2).
    pub rms_x_cm: f64,
    /// The same for the body-frame y component (sideways in the image), cm.
    pub rms_y_cm: f64,
    /// The same for the body-frame z component (up and down in the image), cm.
    pub rms_z_cm: f64,
    /// Runs.
    pub runs: usize,
    /// Steps counted.
    pub steps: u64,
    /// Runs with a collision.
    pub collisions: usize,
    /// Runs that lost the target.
    pub lost: usize,
    /// Runs that diverged.
    pub diverged: usize,
    /// Median over runs of each run's mean |e|, cm: what a typical run sees (one diverging run
    /// dominates `mean_cm`, as in the paper's metric, but moves this by at most one rank).
    pub median_run_cm: f64,
    /// Mean reward per counted step, paper eq. 11 with its collision and lost-target rewards
    /// (under `eval.lost_distance`): what the agent was trained to maximise, on the test runs.
    pub mean_reward: f64,
    /// Indices of the runs that diverged, ascending: the index `mavtrack plot episode --run`
    /// replays. Written to CSV and JSON as one space-separated field ("" for none).
    #[serde(serialize_with = "run_list")]
    pub diverged_runs: Vec<usize>,
    /// The approach: mean |e| over the counted steps of each second since the start, cm
    /// (bin `i`: steps `i n + 1 ..= (i + 1) n`, `n` = [`steps_per_second`]; a diverged run
    /// stops counting). Written to `approach.csv` by [`report::write_all`], not to
    /// results.csv / .json.
    #[serde(skip)]
    pub mean_cm_by_second: Vec<f64>,
}

/// Steps per bin of [`CellResult::mean_cm_by_second`]: one second at the sampling time `ts`
/// (s), at least one step.
pub fn steps_per_second(ts: f32) -> usize {
    ((1.0 / f64::from(ts)).round() as usize).max(1)
}

/// Serialise run indices as one space-separated field, so that the CSV keeps one column.
fn run_list<S: serde::Serializer>(runs: &[usize], s: S) -> std::result::Result<S::Ok, S::Error> {
    let words: Vec<String> = runs.iter().map(usize::to_string).collect();
    s.serialize_str(&words.join(" "))
}

/// One recorded run, for plots.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// Time, s.
    pub t: Vec<f32>,
    /// Tracker position, m.
    pub p: Vec<Vec3>,
    /// Target position, m.
    pub target: Vec<Vec3>,
    /// |e|, m.
    pub err: Vec<f32>,
    /// e = y - y_r in the body frame, noise-free, m.
    pub e: Vec<Vec3>,
    /// The action applied, normalised to the saturation range.
    pub u: Vec<[f32; 4]>,
    /// |y|, m.
    pub dist: Vec<f32>,
}

impl Trace {
    /// Write the trace as CSV: t, tracker p, target p, e, |e|, |y|, u.
    pub fn write_csv(&self, path: &std::path::Path) -> Result<()> {
        let mut w = csv::Writer::from_path(path)?;
        w.write_record([
            "t", "p_x", "p_y", "p_z", "target_x", "target_y", "target_z", "e_x", "e_y", "e_z",
            "e_norm", "dist", "u_wx", "u_wy", "u_wz", "u_lambda",
        ])?;
        for k in 0..self.t.len() {
            let mut row = vec![self.t[k]];
            row.extend(self.p[k]);
            row.extend(self.target[k]);
            row.extend(self.e[k]);
            row.extend([self.err[k], self.dist[k]]);
            row.extend(self.u[k]);
            w.write_record(row.iter().map(|x| x.to_string()))?;
        }
        w.flush()?;
        Ok(())
    }
}

/// The config of one cell: the evaluation model, families, target speeds and amplitudes, spawn
/// noise, lost distance and stop setting,
/// alpha and the delay fixed (no inner box), the start thrust `eval.start_thrust` (never randomised).
pub fn cell_config(base: &Config, alpha: f64, delay: f64) -> Config {
    let mut c = base.clone();
    c.fly_the_test_set();
    c.domain.alpha = [alpha, alpha];
    c.domain.delay = [delay, delay];
    c.domain.inner_fraction = 0.0;
    c.task.episode_duration = base.eval.duration;
    if base.eval.start_thrust == StartThrust::Hover {
        c.dynamics.initial_thrust = base.dynamics.hover_thrust(alpha);
    }
    c.seed = base.eval.seed;
    c
}

/// Run `runs` runs of one cell; with `trace = Some(r)`, record run `r`.
pub fn run_cell(
    cfg: &Config,
    controller: &Controller,
    runs: usize,
    trace: Option<usize>,
) -> Result<(CellResult, Option<Trace>)> {
    simulate(cfg, controller, runs, trace, None)
}

/// A batch of actor observations to a batch of actions: a policy's port.
pub type ActFn<'a> = &'a mut dyn FnMut(&[f32], &mut [f32]);

/// [`run_cell`] for `policy`'s sensors, its actions computed by `act` (a batch of `runs`
/// observations to `runs` x 4 actions) instead of [`Policy::act`]: a port of the policy (the C
/// export through FFI) flown on the same runs.
pub fn run_cell_acting(
    cfg: &Config,
    policy: &Policy,
    runs: usize,
    act: ActFn,
) -> Result<CellResult> {
    let ctrl = Controller::Policy(Box::new(policy.clone()));
    simulate(cfg, &ctrl, runs, None, Some(act)).map(|r| r.0)
}

/// [`run_cell`], a policy's actions taken from `external` where given.
fn simulate(
    cfg: &Config,
    controller: &Controller,
    runs: usize,
    trace: Option<usize>,
    mut external: Option<ActFn>,
) -> Result<(CellResult, Option<Trace>)> {
    // What the actor reads is the controller's sensor set, not the plant: a policy gets the
    // observation layout it was trained with, whatever `task.observe_command` and
    // `task.thrust_washout` say. The baseline commands the thrust rate in N/s: the absolute
    // mapping whatever `task.thrust_rate_mapping` says.
    let sim = match controller {
        Controller::Policy(p) => p.fitted_sim(cfg)?,
        // The LQG runs its own estimator on the newest reading: no filter in the environment.
        Controller::Lqg(_) => SimParams {
            thrust_rate_mapping: thrust_rate_mapping::ABSOLUTE,
            observe_filter: 0,
            ..SimParams::from_config(cfg)
        },
    };
    let (hd, h) = (sim.history_dim(), sim.actor_obs_dim());
    let steps = cfg.max_episode_steps();
    let mut states = vec![<EnvState as bytemuck::Zeroable>::zeroed(); runs];
    let mut eps = vec![<EpisodeParams as bytemuck::Zeroable>::zeroed(); runs];
    let mut hist = vec![0.0f32; runs * hd];
    let mut obs = vec![0.0f32; runs * h];
    let mut critic = vec![0.0f32; CRITIC_OBS_DIM];
    for r in 0..runs {
        let mut slot = EnvSlot {
            state: &mut states[r],
            ep: &mut eps[r],
            hist: &mut hist[r * hd..(r + 1) * hd],
        };
        env_reset(
            &sim,
            r as u32,
            0,
            &mut slot,
            &mut obs[r * h..(r + 1) * h],
            &mut critic,
        );
    }
    let mut newest: Vec<Vec3> = (0..runs)
        .map(|r| {
            [
                obs[r * h + hd - 3],
                obs[r * h + hd - 2],
                obs[r * h + hd - 1],
            ]
        })
        .collect();
    let mut policy = match controller {
        Controller::Policy(p) => Some(p.clone()),
        Controller::Lqg(_) => None,
    };
    let mut lqgs: Vec<Lqg> = match controller {
        Controller::Lqg(d) => (0..runs).map(|_| Lqg::new(d, &sim)).collect(),
        Controller::Policy(_) => Vec::new(),
    };
    let (mut collided, mut lost, mut diverged) =
        (vec![false; runs], vec![false; runs], vec![false; runs]);
    // Per-run sums of |e| and step counts; the cell's totals are their sums.
    let mut sum_sq = 0.0f64;
    let mut sum_sq_axis = [0.0f64; 3];
    let (mut run_sum, mut run_count) = (vec![0.0f64; runs], vec![0u64; runs]);
    let mut reward_sum = 0.0f64;
    let per_bin = steps_per_second(sim.ts);
    let bins = (steps as usize).div_ceil(per_bin);
    let (mut bin_sum, mut bin_count) = (vec![0.0f64; bins], vec![0u64; bins]);
    let mut actions = vec![0.0f32; runs * 4];
    let mut tr = trace.map(|_| Trace::default());
    for _ in 0..steps {
        match (&mut policy, external.as_mut()) {
            (Some(_), Some(act)) => act(&obs, &mut actions),
            (Some(p), None) => p.act(&obs, &mut actions),
            (None, _) => {
                for r in 0..runs {
                    let a = lqgs[r].act(&sim, newest[r], states[r].q, states[r].thrust);
                    actions[r * 4..r * 4 + 4].copy_from_slice(&a);
                }
            }
        }
        for r in 0..runs {
            if diverged[r] {
                continue;
            }
            let a: [f32; 4] = std::array::from_fn(|j| actions[r * 4 + j]);
            let a = if a.iter().all(|x| x.is_finite()) {
                a
            } else {
                [0.0; 4]
            };
            let mut slot = EnvSlot {
                state: &mut states[r],
                ep: &mut eps[r],
                hist: &mut hist[r * hd..(r + 1) * hd],
            };
            let stepped = observe_step(&sim, r as u32, &mut slot, a, &mut obs[r * h..(r + 1) * h]);
            let (o, s) = (stepped.obs, &states[r]);
            let d = norm(o.y);
            if !d.is_finite() || d > 1000.0 || !s.p.iter().chain(&s.v).all(|x| x.is_finite()) {
                diverged[r] = true;
                continue;
            }
            let e = norm(o.e) as f64;
            sum_sq += e * e;
            for (acc, x) in sum_sq_axis.iter_mut().zip(o.e) {
                *acc += f64::from(x) * f64::from(x);
            }
            run_sum[r] += e;
            run_count[r] += 1;
            reward_sum += f64::from(stepped.terms.reward);
            let bin = (s.step as usize - 1) / per_bin; // s.step counts this step: 1..=steps
            bin_sum[bin] += e;
            bin_count[bin] += 1;
            collided[r] |= d < sim.min_distance;
            lost[r] |= d > sim.lost_distance;
            newest[r] = stepped.noisy_error;
            if let (Some(t), Some(tr_r)) = (tr.as_mut(), trace) {
                if tr_r == r {
                    let time = s.step as f32 * sim.ts;
                    t.t.push(time);
                    t.p.push(s.p);
                    t.target
                        .push(crate::env::target::target_at(&eps[r], time).p);
                    t.err.push(e as f32);
                    t.e.push(o.e);
                    t.u.push(a.map(|x| x.clamp(-1.0, 1.0))); // the environment saturates to [-1, 1]
                    t.dist.push(d);
                }
            }
        }
    }
    let (sum, count) = (run_sum.iter().sum::<f64>(), run_count.iter().sum::<u64>());
    let mean = sum / count.max(1) as f64;
    // A run stopped by divergence ends at |y| > 1000 m: its mean is large, which is its rank.
    let mut run_means: Vec<f64> = run_sum
        .iter()
        .zip(&run_count)
        .map(|(s, &n)| if n > 0 { s / n as f64 } else { f64::INFINITY })
        .collect();
    run_means.sort_by(f64::total_cmp);
    let median = match runs {
        0 => f64::NAN,
        n if n % 2 == 1 => run_means[n / 2],
        n => 0.5 * (run_means[n / 2 - 1] + run_means[n / 2]),
    };
    let var = (sum_sq / count.max(1) as f64 - mean * mean).max(0.0);
    let rms_cm = sum_sq_axis.map(|s| 100.0 * (s / count.max(1) as f64).sqrt());
    let res = CellResult {
        method: controller.name().into(),
        alpha: cfg.domain.alpha[0],
        delay: cfg.domain.delay[0],
        mean_cm: 100.0 * mean,
        std_cm: 100.0 * var.sqrt(),
        rms_x_cm: rms_cm[0],
        rms_y_cm: rms_cm[1],
        rms_z_cm: rms_cm[2],
        runs,
        steps: count,
        collisions: collided.iter().filter(|&&c| c).count(),
        lost: lost.iter().filter(|&&c| c).count(),
        diverged: diverged.iter().filter(|&&c| c).count(),
        median_run_cm: 100.0 * median,
        diverged_runs: (0..runs).filter(|&r| diverged[r]).collect(),
        mean_reward: reward_sum / count.max(1) as f64,
        mean_cm_by_second: bin_sum
            .iter()
            .zip(&bin_count)
            .map(|(s, &n)| {
                if n > 0 {
                    100.0 * s / n as f64
                } else {
                    f64::NAN
                }
            })
            .collect(),
    };
    Ok((res, tr))
}

/// Every cell of the grid for every controller, in parallel over cells, with a progress bar.
pub fn run_grid(
    base: &Config,
    controllers: &[Controller],
    progress: bool,
) -> Result<Vec<CellResult>> {
    let e = &base.eval;
    let cells: Vec<(usize, f64, f64)> = (0..controllers.len())
        .flat_map(|m| {
            e.delays
                .iter()
                .flat_map(move |&d| e.alphas.iter().map(move |&a| (m, a, d)))
        })
        .collect();
    let bar = crate::progress::progress_bar(cells.len() as u64, "cells", progress);
    let out: Result<Vec<CellResult>> = cells
        .par_iter()
        .map(|&(m, a, d)| {
            let r = run_cell(&cell_config(base, a, d), &controllers[m], e.runs, None).map(|x| x.0);
            bar.inc(1);
            r
        })
        .collect();
    bar.finish_and_clear();
    out
}
