//! Observations, derived from the state and never stored: the output y (eq. 4), the error e
//! (eq. 5), its noisy version for the actor history (eq. 6), the critic's privileged
//! observation (eq. 9) and the analytic output rate y' used by the reward. With
//! `observe_command` the actor observation also carries the tracker's own command state, with
//! `observe_attitude` its attitude before it, and with `observe_filter` the filter's relative
//! velocity and acceleration ([`super::filter`]) between the two.

use super::dynamics::acceleration;
use super::filter::{filter_features, FILTER_OBS_DIM};
use super::params::SimParams;
use super::state::{EnvState, EpisodeParams};
use super::target::target_at;
use crate::math::{cross, norm, rotate_inv, scale, sub, Vec3};
use crate::rng::{normals, RngKey, Stream};

/// Width of the critic observation o_c.
pub const CRITIC_OBS_DIM: usize = 9;
/// Command-state values appended to the actor observation with `observe_command`.
pub const COMMAND_OBS_DIM: usize = 5;
/// Attitude values before the command state with `observe_attitude`: R^T e3.
pub const ATTITUDE_OBS_DIM: usize = 3;

/// Values after the history in the actor observation, the tracker's own state: with
/// `command` the [`COMMAND_OBS_DIM`] command-state values, preceded by the [`ATTITUDE_OBS_DIM`]
/// attitude values with `attitude` too, and by the [`FILTER_OBS_DIM`] filter estimates after
/// the attitude with `filter` as well; else 0.
pub fn own_state_dim(command: bool, attitude: bool, filter: bool) -> usize {
    match (command, attitude, filter) {
        (false, _, _) => 0,
        (true, false, _) => COMMAND_OBS_DIM,
        (true, true, false) => ATTITUDE_OBS_DIM + COMMAND_OBS_DIM,
        (true, true, true) => ATTITUDE_OBS_DIM + FILTER_OBS_DIM + COMMAND_OBS_DIM,
    }
}

/// Everything derived from one state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// y = R^T (p_r - p), eq. 4, m.
    pub y: Vec3,
    /// e = y_r - y, eq. 5, m.
    pub e: Vec3,
    /// y' = -w x y + R^T (v_r - v), m/s.
    pub y_dot: Vec3,
    /// o_c = [e, R^T (v - v_r), R^T (a - a_r)], eq. 9.
    pub critic: [f32; CRITIC_OBS_DIM],
}

/// Observe `s` with body rate `w` acting.
#[inline]
pub fn observe(sim: &SimParams, ep: &EpisodeParams, s: &EnvState, w: Vec3) -> Observation {
    let t = s.step as f32 * sim.ts;
    let tgt = target_at(ep, t);
    let y = rotate_inv(s.q, sub(tgt.p, s.p));
    let e = sub(sim.set_point(), y);
    let v_rel = rotate_inv(s.q, sub(s.v, tgt.v));
    let a = acceleration(sim, ep.alpha, s.q, s.thrust);
    let a_rel = rotate_inv(s.q, sub(a, tgt.a));
    let y_dot = sub(scale(cross(w, y), -1.0), v_rel);
    Observation {
        y,
        e,
        y_dot,
        critic: [
            e[0], e[1], e[2], v_rel[0], v_rel[1], v_rel[2], a_rel[0], a_rel[1], a_rel[2],
        ],
    }
}

/// e + w with w ~ N(0, sigma_w^2 I), keyed by the step the observation belongs to.
#[inline]
pub fn noisy_error(sim: &SimParams, key: RngKey, e: Vec3) -> Vec3 {
    let n = normals(key, Stream::ObsNoise, 0);
    [
        e[0] + sim.noise_std * n[0],
        e[1] + sim.noise_std * n[1],
        e[2] + sim.noise_std * n[2],
    ]
}

/// The actor's reading of a measurement `x` (e + w): `x` scaled down to norm
/// `sim.error_clip` where it is longer, its direction kept; `x` itself with no clip (0).
#[inline]
pub fn clip_reading(sim: &SimParams, x: Vec3) -> Vec3 {
    if sim.error_clip == 0.0 {
        return x; // no clip: no norm on the step's path
    }
    let n = norm(x);
    if n > sim.error_clip {
        scale(x, sim.error_clip / n)
    } else {
        x
    }
}

/// The history is a ring of H entries of 3 values; `head` is the slot of the oldest entry.
/// Overwrite the oldest entry with `x` and return the new head.
#[inline]
pub fn push_history(hist: &mut [f32], head: u32, x: Vec3) -> u32 {
    let h = (hist.len() / 3) as u32;
    let s = 3 * head as usize;
    hist[s..s + 3].copy_from_slice(&x);
    (head + 1) % h
}

/// Fill every slot with `x` (at reset); the head goes to slot 0.
#[inline]
pub fn fill_history(hist: &mut [f32], x: Vec3) -> u32 {
    for c in hist.chunks_exact_mut(3) {
        c.copy_from_slice(&x);
    }
    0
}

/// The actor observation: the ring unrolled oldest first (eq. 6 in time order).
#[inline]
pub fn unroll_history(hist: &[f32], head: u32, out: &mut [f32]) {
    let h = hist.len() / 3;
    let head = head as usize;
    out[..3 * (h - head)].copy_from_slice(&hist[3 * head..]);
    out[3 * (h - head)..].copy_from_slice(&hist[..3 * head]);
}

/// The command state the tracker knows without sensing: its thrust as a fraction over the
/// nominal hover thrust, `f / (m0 g) - 1` (with a thrust washout: over its own low-pass,
/// `(f - f_lp) / (m0 g)`), and the last command u(k-1) as a fraction of the saturation, in
/// [-1, 1]^4 (the action the environment applied; with a relative thrust-rate mapping the
/// last component is the applied lambda / lambda_max, which differs from the action above hover).
#[inline]
pub fn command_features(sim: &SimParams, s: &EnvState) -> [f32; COMMAND_OBS_DIM] {
    let c = &s.cmd_hist;
    let hover = sim.nominal_hover_thrust();
    let thrust = if sim.thrust_washout_gain > 0.0 {
        (s.thrust - s.thrust_lp) / hover
    } else {
        s.thrust / hover - 1.0
    };
    [
        thrust,
        c[0] / sim.max_body_rate,
        c[1] / sim.max_body_rate,
        c[2] / sim.max_body_rate,
        c[3] / sim.max_thrust_rate,
    ]
}

/// The attitude as the tracker's attitude estimate gives it: R^T e3, the world's up axis in
/// the body frame ([0, 0, 1] level, whatever the yaw).
#[inline]
pub fn attitude_features(s: &EnvState) -> [f32; ATTITUDE_OBS_DIM] {
    rotate_inv(s.q, [0.0, 0.0, 1.0])
}

/// Write the actor observation of state `s` into `out`: the history ring `hist` unrolled
/// oldest first, then (with `observe_command`) [`attitude_features`] with `observe_attitude`,
/// [`filter_features`] with `observe_filter` too, and [`command_features`].
#[inline]
pub fn actor_observation(sim: &SimParams, hist: &[f32], s: &EnvState, out: &mut [f32]) {
    let h = hist.len();
    unroll_history(hist, s.hist_head, &mut out[..h]);
    if sim.observe_command != 0 {
        let mut k = h;
        if sim.observe_attitude != 0 {
            out[k..k + ATTITUDE_OBS_DIM].copy_from_slice(&attitude_features(s));
            k += ATTITUDE_OBS_DIM;
            if sim.observe_filter != 0 {
                out[k..k + FILTER_OBS_DIM].copy_from_slice(&filter_features(s));
                k += FILTER_OBS_DIM;
            }
        }
        out[k..].copy_from_slice(&command_features(sim, s));
    }
}
