//! The tracker's own estimate of the relative velocity and acceleration (`task.observe_filter`):
//! a Kalman filter per world axis on the noisy relative position, the same model as the LQG
//! baseline's estimator ([`crate::control::lqg`]), run inside the environment so
//! that the actor can read its estimates.
//!
//! Per world axis, state `x = [d, d', b]` with `d = p_r - p` the relative position,
//! `d'' = b - a`, `a = (f / m0) R e3 - g e3` the tracker's acceleration at the nominal mass
//! (known from its attitude and thrust) and `b` what `a` does not explain (the target's
//! acceleration, and the mass error). With `a` linear between samples,
//!
//! ```text
//! predict:  d-  = d + t d' + t^2 (b / 2 - a_k / 3 - a_{k+1} / 6)
//!           d'- = d' + t (b - (a_k + a_{k+1}) / 2)
//!           b-  = b
//! correct:  x   = x- + L (z - d-),   z = R (y_r - (e + w)), the measured d
//! ```
//!
//! `L` is the steady-state gain of the dual Riccati equation for a jerk of std
//! `task.filter_jerk_std` held over each step and a measurement noise of std `task.noise_std`.
//! At a reset the filter starts at `x = [z, 0, 0]`. With a prior (`task.filter_prior`) the gain
//! is the time-varying filter's instead, as our LQG's: the covariance `P` (the same for the
//! three axes) starts at `diag(sigma_w^2, sigma_v^2, sigma_b^2)` and each step
//! `P- = A P A' + W`, `L = P-[:, 0] / (P-[0, 0] + sigma_w^2)`, `P = P- - L P-[0, :]`, with
//! `W = sigma_j^2 g g'`, `g = [t^3 / 6, t^2 / 2, t]`; it converges to the steady-state `L`.
//! The actor reads `R^T (v - v_r) = -R^T d'` and `R^T (a - a_r) = R^T (a - b)`: the critic's
//! relative velocity and acceleration (eq. 9), estimated.

use super::params::SimParams;
use super::state::EnvState;
use crate::control::riccati::kalman_gain;
use crate::math::{rotate, rotate_inv, sub, Vec3};
use anyhow::Result;
use nalgebra::DMatrix;

/// Values the filter adds to the actor observation: `R^T (v - v_r)`, then `R^T (a - a_r)`.
pub const FILTER_OBS_DIM: usize = 6;

/// The filter's model of one axis, `x+ = A x + g j`, `z = C x + n`: the estimator of the LQG
/// baseline and of `task.observe_filter` alike.
#[derive(Clone, Debug, PartialEq)]
pub struct FilterModel {
    /// The triple integrator over one step `t`.
    pub a: DMatrix<f64>,
    /// How a jerk held over the step enters: `g = [t^3 / 6, t^2 / 2, t]`.
    pub g: DMatrix<f64>,
    /// Process noise covariance per step, `sigma_j^2 g g'`.
    pub w: DMatrix<f64>,
    /// Measurement matrix `C = [1, 0, 0]`.
    pub c: DMatrix<f64>,
    /// Measurement noise variance, m^2.
    pub v: DMatrix<f64>,
}

impl FilterModel {
    /// The model for sampling time `ts` s, process jerk std `jerk_std` m/s^3 and measurement
    /// std `meas_std` m.
    pub fn new(ts: f64, jerk_std: f64, meas_std: f64) -> Self {
        let t = ts;
        let a = DMatrix::from_row_slice(3, 3, &[1.0, t, t * t / 2.0, 0.0, 1.0, t, 0.0, 0.0, 1.0]);
        let g = DMatrix::from_row_slice(3, 1, &[t * t * t / 6.0, t * t / 2.0, t]);
        let w = &g * g.transpose() * jerk_std.powi(2);
        FilterModel {
            a,
            g,
            w,
            c: DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]),
            v: DMatrix::from_element(1, 1, meas_std.powi(2)),
        }
    }

    /// The steady-state Kalman gain `L = [L_d, L_v, L_b]` (a column).
    pub fn steady_state_gain(&self) -> Result<DMatrix<f64>> {
        kalman_gain(&self.a, &self.c, &self.w, &self.v)
    }
}

/// The steady-state Kalman gain `L = [L_d, L_v, L_b]` of [`FilterModel::new`]`(ts, jerk_std,
/// meas_std)`.
pub fn steady_state_gain(ts: f64, jerk_std: f64, meas_std: f64) -> Result<[f64; 3]> {
    let l = FilterModel::new(ts, jerk_std, meas_std).steady_state_gain()?;
    Ok([l[(0, 0)], l[(1, 0)], l[(2, 0)]])
}

/// The tracker's acceleration at the nominal mass, `(f / m0) R e3 - g e3`, world frame, m/s^2.
#[inline]
pub fn nominal_acceleration(sim: &SimParams, s: &EnvState) -> Vec3 {
    let up = rotate(s.q, [0.0, 0.0, 1.0]);
    let k = s.thrust / sim.nominal_mass;
    [k * up[0], k * up[1], k * up[2] - sim.gravity]
}

/// The relative position the reading `x` (= e + w, unclipped) measures, world frame:
/// `R (y_r - x)`, m.
#[inline]
pub fn measured_offset(sim: &SimParams, s: &EnvState, x: Vec3) -> Vec3 {
    rotate(s.q, sub(sim.set_point(), x))
}

/// Start the filter of `s` at its first reading `x`: `[z, 0, 0]` per axis, with a prior its
/// covariance at the prior's.
#[inline]
pub fn filter_start(sim: &SimParams, s: &mut EnvState, x: Vec3) {
    let z = measured_offset(sim, s, x);
    for (axis, d) in s.kf.chunks_exact_mut(3).zip(z) {
        axis.copy_from_slice(&[d, 0.0, 0.0]);
    }
    s.kf_acc = nominal_acceleration(sim, s);
    s.kf_p = prior_covariance(sim);
}

/// The covariance at the first reading, `diag(sigma_w^2, sigma_v^2, sigma_b^2)` as
/// `[dd, dd', db, d'd', d'b, bb]` (zero velocity and acceleration terms without a prior).
#[inline]
pub fn prior_covariance(sim: &SimParams) -> [f32; 6] {
    let (w, v, b) = (sim.filter_meas_var, sim.filter_prior_v, sim.filter_prior_b);
    [w, 0.0, 0.0, v, 0.0, b]
}

/// The time-varying filter's step of the covariance `p` (`[dd, dd', db, d'd', d'b, bb]`, after
/// the last update): the gain of this step and the covariance after it.
#[inline]
pub fn covariance_step(sim: &SimParams, p: [f32; 6]) -> ([f32; 3], [f32; 6]) {
    let t = sim.ts;
    let h = 0.5 * t * t;
    let [dd, dv, db, vv, vb, bb] = p;
    // A P, row by row.
    let r0 = [
        dd + t * dv + h * db,
        dv + t * vv + h * vb,
        db + t * vb + h * bb,
    ];
    let r1 = [dv + t * db, vv + t * vb, vb + t * bb];
    // (A P) A' + W.
    let g = [t * t * t / 6.0, h, t];
    let w = |i: usize, j: usize| sim.filter_jerk_var * g[i] * g[j];
    let m = [
        r0[0] + t * r0[1] + h * r0[2] + w(0, 0),
        r0[1] + t * r0[2] + w(0, 1),
        r0[2] + w(0, 2),
        r1[1] + t * r1[2] + w(1, 1),
        r1[2] + w(1, 2),
        bb + w(2, 2),
    ];
    let s = m[0] + sim.filter_meas_var;
    let l = [m[0] / s, m[1] / s, m[2] / s];
    let next = [
        m[0] - l[0] * m[0],
        m[1] - l[0] * m[1],
        m[2] - l[0] * m[2],
        m[3] - l[1] * m[1],
        m[4] - l[1] * m[2],
        m[5] - l[2] * m[2],
    ];
    (l, next)
}

/// One predict-correct step of the filter of `s` (already advanced to the new step) with its
/// new reading `x`; the own acceleration moves from `s.kf_acc` (the last step's) to the new one.
#[inline]
pub fn filter_update(sim: &SimParams, s: &mut EnvState, x: Vec3) {
    let t = sim.ts;
    let z = measured_offset(sim, s, x);
    let a1 = nominal_acceleration(sim, s);
    let gain = if sim.filter_prior_v > 0.0 {
        let (l, p) = covariance_step(sim, s.kf_p);
        s.kf_p = p;
        l
    } else {
        [sim.filter_gain_d, sim.filter_gain_v, sim.filter_gain_b]
    };
    for i in 0..3 {
        let (d, v, b) = (s.kf[3 * i], s.kf[3 * i + 1], s.kf[3 * i + 2]);
        let a0 = s.kf_acc[i];
        let d_pred = d + t * v + t * t * (0.5 * b - a0 / 3.0 - a1[i] / 6.0);
        let v_pred = v + t * (b - 0.5 * (a0 + a1[i]));
        let innovation = z[i] - d_pred;
        s.kf[3 * i] = d_pred + gain[0] * innovation;
        s.kf[3 * i + 1] = v_pred + gain[1] * innovation;
        s.kf[3 * i + 2] = b + gain[2] * innovation;
    }
    s.kf_acc = a1;
}

/// What the actor reads of the filter: the estimated `R^T (v - v_r)` and `R^T (a - a_r)`.
#[inline]
pub fn filter_features(s: &EnvState) -> [f32; FILTER_OBS_DIM] {
    let v_rel = rotate_inv(s.q, [-s.kf[1], -s.kf[4], -s.kf[7]]);
    let a_rel = rotate_inv(
        s.q,
        [
            s.kf_acc[0] - s.kf[2],
            s.kf_acc[1] - s.kf[5],
            s.kf_acc[2] - s.kf[8],
        ],
    );
    [v_rel[0], v_rel[1], v_rel[2], a_rel[0], a_rel[1], a_rel[2]]
}
