//! Reward, paper eqs. 7-11, and the termination and truncation rules.

use super::observe::Observation;
use super::params::SimParams;
use super::state::flags;
use crate::math::norm;

/// The reward and its terms for one transition.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RewardTerms {
    /// r(k), eq. 11.
    pub reward: f32,
    /// r_e = (r_x r_y r_z)^beta, eq. 7.
    pub r_e: f32,
    /// r_v = |y'| / (1 + |y'|), eq. 9.
    pub r_v: f32,
    /// r_u = |u| / (1 + |u|) of the normalised action, eq. 10.
    pub r_u: f32,
    /// |y|, m.
    pub dist: f32,
    /// [`flags`] bits (terminated, truncated, collision, lost).
    pub flags: u32,
}

/// Reward for reaching `obs` after `step` steps with normalised (saturated) action `a`.
#[inline]
pub fn reward(sim: &SimParams, obs: &Observation, a: [f32; 4], step: u32) -> RewardTerms {
    let r_x = (1.0 - obs.e[0].abs()).max(0.0);
    let r_y = (1.0 - obs.e[1].abs()).max(0.0);
    let r_z = (1.0 - obs.e[2].abs()).max(0.0);
    let prod = r_x * r_y * r_z;
    let r_e = if prod > 0.0 { prod.powf(sim.beta) } else { 0.0 };
    let yd = norm(obs.y_dot);
    let r_v = yd / (1.0 + yd);
    let un = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3]).sqrt();
    let r_u = un / (1.0 + un);
    let dist = norm(obs.y);
    let mut f = 0u32;
    let reward = if dist < sim.min_distance {
        f |= flags::COLLISION | flags::TERMINATED;
        -sim.collision_penalty
    } else if dist > sim.lost_distance && sim.lost_terminal != 0 {
        f |= flags::LOST | flags::TERMINATED;
        -sim.lost_penalty
    } else {
        if dist > sim.lost_distance {
            f |= flags::LOST | flags::TRUNCATED;
        }
        r_e - sim.k_v * r_v - sim.k_u * r_u
    };
    if f & flags::TERMINATED == 0 && step >= sim.max_steps {
        f |= flags::TRUNCATED;
    }
    RewardTerms {
        reward,
        r_e,
        r_v,
        r_u,
        dist,
        flags: f,
    }
}
