//! The training-time evaluator: one deterministic episode per environment on fixed seeds, the
//! training distribution, the CPU reference kernel.

use crate::config::Config;
use crate::env::{BatchedEnv, CpuEnv, StepOut, ACT_DIM};
use anyhow::Result;

/// What a deterministic evaluation measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EvalResult {
    /// Mean return of the episodes.
    pub mean_return: f64,
    /// Mean |e| over all steps of all episodes, m.
    pub mean_err: f64,
    /// Episodes ended by a collision.
    pub collisions: u64,
    /// Episodes ended by losing the target.
    pub lost: u64,
}

/// Run one episode per environment with deterministic actions `act` on fixed seeds.
pub fn evaluate(
    config: &Config,
    episodes: usize,
    seed: u32,
    mut act: impl FnMut(&[f32], &mut [f32]),
) -> Result<EvalResult> {
    let mut env = CpuEnv::new(config, episodes, None)?;
    let mut out = StepOut::new(episodes, env.sim());
    env.reset(seed, &mut out)?;
    let steps = env.sim().max_steps;
    let mut alive = vec![true; episodes];
    let mut actions = vec![0.0f32; episodes * ACT_DIM];
    let (mut err_sum, mut err_n, mut ret) = (0.0f64, 0u64, 0.0f64);
    let mut res = EvalResult::default();
    for _ in 0..steps {
        act(&out.actor_obs, &mut actions);
        env.step(&actions, &mut out)?;
        for (i, inf) in out.info.iter().enumerate() {
            if !alive[i] {
                continue;
            }
            err_sum += inf.track_err as f64;
            err_n += 1;
            ret += inf.reward as f64;
            if inf.done() {
                alive[i] = false;
                res.collisions += u64::from(inf.flags & crate::env::flags::COLLISION != 0);
                res.lost += u64::from(inf.flags & crate::env::flags::LOST != 0);
            }
        }
        if !alive.iter().any(|&a| a) {
            break;
        }
    }
    res.mean_return = ret / episodes as f64;
    res.mean_err = err_sum / err_n.max(1) as f64;
    Ok(res)
}
