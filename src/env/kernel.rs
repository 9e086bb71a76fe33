//! The per-environment kernel: pure `reset_env` and `step_env`, and `env_step`, which adds the
//! observation history, reward and auto-reset. This is the CPU reference the WGSL kernel
//! (`shaders/env.wgsl`, same function names, same order) is tested against.
//!
//! | index | actor observation (3 H values, then 5 with `observe_command`, 8 with `observe_attitude` too, 14 with `observe_filter` as well) |
//! |-------|--------------------------------------------------|
//! | 3 j .. 3 j + 3 | e + w of step k - H + 1 + j (oldest first), its norm clipped to `error_clip` |
//! | 3 H .. 3 H + 3 | R^T e3, the world's up axis in the body frame (only with `observe_attitude`; c = 3, else c = 0) |
//! | 3 H + 3 .. 3 H + 9 | the filter's R^T (v - v_r), R^T (a - a_r) (only with `observe_filter`, `env::filter`; then c = 9) |
//! | 3 H + c        | f / (m0 g) - 1, or (f - f_lp) / (m0 g) with `thrust_washout` (only with `observe_command`) |
//! | 3 H + c + 1 .. 3 H + c + 5 | u(k - 1) / saturation (only with `observe_command`) |
//!
//! | index | critic observation (9 values, noise-free)  |
//! |-------|--------------------------------------------|
//! | 0..3  | e                                          |
//! | 3..6  | R^T (v - v_r)                              |
//! | 6..9  | R^T (a - a_r)                              |
//!
//! Action: `[-1, 1]^4` (the policy's `s tanh(mu)`), mapped by `dynamics::action_to_command` to
//! `w = w_max a[0..3]` rad/s and `lambda = lambda_max a[3]` N/s, scaled by `max(f / (m0 g), 1)`
//! with `thrust_rate_mapping = "relative_above_hover"` and saturated at `lambda_max`.
//! Start: hover at rest, `f = f0`, yaw in the configured range; the target spawns at
//! `p(0) + R(0) y_r + w_s`, redrawn until `y_m < |y(0)| < lost distance`.
//! End: terminated on collision (|y| < y_m); truncated at the time limit; a lost target
//! (|y| > lost distance) terminates, or truncates when `lost_terminal` is off.

use super::dynamics::{action_to_command, advance};
use super::filter::{filter_start, filter_update};
use super::observe::{
    actor_observation, clip_reading, fill_history, noisy_error, observe, push_history, Observation,
    CRITIC_OBS_DIM,
};
use super::params::{family, period_draw, SimParams};
use super::reward::{reward, RewardTerms};
use super::state::{EnvState, EpisodeParams, StepInfo};
use crate::math::{add, norm, quat_from_yaw, rotate, scale, Vec3};
use crate::rng::{lerp, normals, uniforms, RngKey, Stream};

/// Spawn attempts before falling back to the noise-free spawn `R(0) y_r`.
pub const MAX_SPAWN_ATTEMPTS: u32 = 16;

/// The RNG key of environment `env` in episode `episode` at step `step`.
#[inline]
pub fn key(sim: &SimParams, env: u32, episode: u32, step: u32) -> RngKey {
    RngKey {
        seed: sim.seed,
        env,
        episode,
        step,
    }
}

/// A sinusoid's period factor k from the uniform draw `u` in [0, 1), `target.period_draw`'s way.
#[inline]
pub fn period_factor(sim: &SimParams, u: f32) -> f32 {
    if sim.period_draw == period_draw::LOG_UNIFORM {
        sim.k_min * ((sim.k_max / sim.k_min).ln() * u).exp()
    } else {
        lerp(sim.k_min, sim.k_max, u)
    }
}

/// Draw a fresh episode: tracker at rest, its start thrust, domain parameters, target trajectory.
pub fn reset_env(sim: &SimParams, env: u32, episode: u32) -> (EnvState, EpisodeParams) {
    let k = key(sim, env, episode, 0);
    let u = uniforms(k, Stream::TrackerInit, 0);
    let p = [
        sim.spawn_box * (2.0 * u[0] - 1.0),
        sim.spawn_box * (2.0 * u[1] - 1.0),
        sim.spawn_box * (2.0 * u[2] - 1.0),
    ];
    let q = quat_from_yaw(lerp(sim.yaw_min, sim.yaw_max, u[3]));
    let state = EnvState::start(p, [0.0; 3], q, sim.initial_thrust, episode);

    let d = uniforms(k, Stream::Domain, 0);
    let d1 = uniforms(k, Stream::Domain, 1);
    // The box of this episode's alpha and delay: the inner one with probability inner_fraction.
    let (alpha_min, alpha_max, delay_min, delay_max) = if d1[1] < sim.inner_fraction {
        (
            sim.inner_alpha_min,
            sim.inner_alpha_max,
            sim.inner_delay_min,
            sim.inner_delay_max,
        )
    } else {
        (sim.alpha_min, sim.alpha_max, sim.delay_min, sim.delay_max)
    };
    let alpha = lerp(alpha_min, alpha_max, d[0]);
    let delay = if sim.model != 1 {
        lerp(delay_min, delay_max, d[1])
    } else {
        // Authors' model: a whole number of steps, uniform over those in the range.
        let lo = (delay_min / sim.ts).ceil();
        let hi = (delay_max / sim.ts).floor();
        let n = (lo + (d[1] * (hi - lo + 1.0)).floor()).min(hi);
        n * sim.ts
    };
    let fam = if d[2] < sim.cdf_fixed {
        family::FIXED
    } else if d[2] < sim.cdf_sinusoid {
        family::SINUSOID
    } else {
        family::RAMP
    };
    let mut ep = EpisodeParams {
        alpha,
        delay,
        family: fam,
        stop_start: 0.0,
        stop_duration: 0.0,
        target_p0: [0.0; 3],
        amplitude: [0.0; 3],
        frequency: [0.0; 3],
        phase: [0.0; 3],
        ramp_velocity: [0.0; 3],
    };
    if d[3] < sim.stop_probability && sim.stop_duration > 0.0 {
        let horizon = sim.max_steps as f32 * sim.ts;
        ep.stop_start =
            uniforms(k, Stream::TargetStop, 0)[0] * (horizon - sim.stop_duration).max(0.0);
        ep.stop_duration = sim.stop_duration;
    }
    if fam == family::SINUSOID {
        let ua = uniforms(k, Stream::TargetShape, 0);
        let uk = uniforms(k, Stream::TargetShape, 1);
        let up = uniforms(k, Stream::TargetShape, 2);
        for i in 0..3 {
            let (lo, hi) = if i < 2 {
                (sim.amp_xy_min, sim.amp_xy_max)
            } else {
                (sim.amp_z_min, sim.amp_z_max)
            };
            ep.amplitude[i] = lerp(lo, hi, ua[i]);
            ep.frequency[i] = 1.0 / (ep.amplitude[i] * period_factor(sim, uk[i]));
            ep.phase[i] = lerp(sim.phase_min, sim.phase_max, up[i]);
        }
    } else if fam == family::RAMP {
        let n = normals(k, Stream::TargetShape, 3);
        let speed = lerp(
            sim.ramp_speed_min,
            sim.ramp_speed_max,
            uniforms(k, Stream::TargetShape, 4)[0],
        );
        let dir = [n[0], n[1], n[2]];
        let len = norm(dir);
        let dir = if len > 1e-6 {
            scale(dir, 1.0 / len)
        } else {
            [1.0, 0.0, 0.0]
        };
        ep.ramp_velocity = scale(dir, speed);
    }

    let nominal = rotate(q, sim.set_point());
    let spawn_std = if d1[0] < sim.far_spawn_fraction {
        sim.far_spawn_std
    } else {
        sim.spawn_std
    };
    let mut offset = nominal;
    for attempt in 0..MAX_SPAWN_ATTEMPTS {
        let w = normals(k, Stream::Spawn, attempt);
        let cand = add(nominal, scale([w[0], w[1], w[2]], spawn_std));
        let r = norm(cand);
        if r > sim.min_distance && r < sim.lost_distance {
            offset = cand;
            break;
        }
    }
    ep.target_p0 = add(p, offset);
    (state, ep)
}

/// Advance one environment by one step under a finite normalised action. Pure: returns the
/// next state and the body rate acting at its end (for y'). The observed thrust's low-pass
/// filter moves once per step towards the new thrust.
#[inline]
pub fn step_env(
    sim: &SimParams,
    state: &EnvState,
    ep: &EpisodeParams,
    action: [f32; 4],
) -> (EnvState, Vec3) {
    let (mut next, w) = advance(sim, ep, state, action_to_command(sim, action, state.thrust));
    next.thrust_lp = state.thrust_lp + sim.thrust_washout_gain * (next.thrust - state.thrust_lp);
    (next, w)
}

/// Where one environment writes its part of a batched step.
pub struct EnvOut<'a> {
    /// Actor observation after any auto-reset (`SimParams::actor_obs_dim`).
    pub actor_obs: &'a mut [f32],
    /// Critic observation after any auto-reset (9).
    pub critic_obs: &'a mut [f32],
    /// Actor observation reached by this step, before any reset: the s' of the transition.
    pub final_actor_obs: &'a mut [f32],
    /// Critic observation reached by this step, before any reset (9).
    pub final_critic_obs: &'a mut [f32],
    /// Reward, flags and metrics.
    pub info: &'a mut StepInfo,
}

/// One environment's part of a batch: its state, its episode and its observation history
/// (the ring of 3 H values whose oldest entry is at `state.hist_head`).
pub struct EnvSlot<'a> {
    /// Dynamic state.
    pub state: &'a mut EnvState,
    /// The episode's draws.
    pub ep: &'a mut EpisodeParams,
    /// The noisy error history ring.
    pub hist: &'a mut [f32],
}

/// Reset one environment into `episode` and write its first observation into its history,
/// `actor_obs` and `critic_obs`.
pub fn env_reset(
    sim: &SimParams,
    env: u32,
    episode: u32,
    slot: &mut EnvSlot,
    actor_obs: &mut [f32],
    critic_obs: &mut [f32],
) {
    let (s, p) = reset_env(sim, env, episode);
    *slot.state = s;
    *slot.ep = p;
    let obs = observe(sim, slot.ep, slot.state, [0.0; 3]);
    let first = noisy_error(sim, key(sim, env, episode, 0), obs.e);
    slot.state.hist_head = fill_history(slot.hist, clip_reading(sim, first));
    if sim.observe_filter != 0 {
        filter_start(sim, slot.state, first);
    }
    actor_observation(sim, slot.hist, slot.state, actor_obs);
    critic_obs.copy_from_slice(&obs.critic);
}

/// What one step of one environment gives before any termination or reset.
#[derive(Clone, Copy, Debug)]
pub struct Stepped {
    /// The noise-free observation of the state reached (y, e, y', the critic's o_c).
    pub obs: Observation,
    /// The noisy error e + w (what a sensor reported; the history holds its clipped reading).
    pub noisy_error: Vec3,
    /// The reward terms and the termination flags of the state reached.
    pub terms: RewardTerms,
}

/// One step of one environment, without termination or reset: the physics (`step_env`), the
/// observation, the noisy error pushed into the history ring `hist` (and into the filter with
/// `observe_filter`), the reward, and the new
/// actor observation written into `actor_obs`. The batched step ([`env_step`]), the Monte Carlo
/// evaluation and the open-loop replay all step through it.
pub fn observe_step(
    sim: &SimParams,
    env: u32,
    slot: &mut EnvSlot,
    action: [f32; 4],
    actor_obs: &mut [f32],
) -> Stepped {
    let (next, w) = step_env(sim, slot.state, slot.ep, action);
    let obs = observe(sim, slot.ep, &next, w);
    let terms = reward(sim, &obs, action, next.step);
    let state = &mut *slot.state;
    *state = next;
    let noisy = noisy_error(sim, key(sim, env, state.episode, state.step), obs.e);
    state.hist_head = push_history(slot.hist, state.hist_head, clip_reading(sim, noisy));
    if sim.observe_filter != 0 {
        filter_update(sim, state, noisy);
    }
    actor_observation(sim, slot.hist, state, actor_obs);
    Stepped {
        obs,
        noisy_error: noisy,
        terms,
    }
}

/// One batched-step element: [`observe_step`] on the saturated action, the episode's sums,
/// termination and auto-reset (the reset happens in the same step; the pre-reset observation
/// goes to the `final_*` outputs).
pub fn env_step(sim: &SimParams, env: u32, mut slot: EnvSlot, action: [f32; 4], out: EnvOut) {
    let a = action.map(|x| x.clamp(-1.0, 1.0));
    let Stepped { obs, terms, .. } = observe_step(sim, env, &mut slot, a, out.final_actor_obs);
    let err = norm(obs.e);
    let state = &mut *slot.state;
    state.ep_return += terms.reward;
    state.ep_err_sum += err;
    out.final_critic_obs.copy_from_slice(&obs.critic);
    let mut info = StepInfo {
        reward: terms.reward,
        r_e: terms.r_e,
        r_v: terms.r_v,
        r_u: terms.r_u,
        track_err: err,
        dist: terms.dist,
        flags: terms.flags,
        ..StepInfo::default()
    };
    if info.done() {
        info.ep_len = state.step;
        info.ep_return = state.ep_return;
        info.ep_mean_err = state.ep_err_sum / state.step as f32;
        let next_episode = state.episode.wrapping_add(1);
        env_reset(
            sim,
            env,
            next_episode,
            &mut slot,
            out.actor_obs,
            out.critic_obs,
        );
    } else {
        out.actor_obs.copy_from_slice(out.final_actor_obs);
        out.critic_obs.copy_from_slice(&obs.critic);
    }
    *out.info = info;
}

const _: () = assert!(CRITIC_OBS_DIM == 9);
