//! The model-based baseline: feedback linearisation of the tracker's translation into a
//! triple integrator, LQR on the relative state, a Kalman filter on the noisy relative
//! position, and a separate heading loop (paper section IV-B). Like the paper's, it is given
//! the true attitude; it also reads its own thrust, so it knows its own acceleration at the
//! nominal mass.
//!
//! Relative position in the world frame `d = p_r - p = R y`, measured as `R (y_r - e - w)`;
//! the error is `eps = d - R y_r = -R e`. Per axis:
//!
//! - Estimator state `x = [d, d', b]` with `d'' = b - a`, where `a = (f / m0) R e3 - g e3` is
//!   the tracker's acceleration at the nominal mass (known from `R` and `f`) and `b` is the
//!   relative acceleration it does not explain: the target's acceleration plus the error of
//!   `a` when the mass is not `m0`. `b` is a random walk driven by a jerk held over each step.
//!   Between samples `a` is taken linear from `a_k` to `a_{k+1}`, which gives the exact
//!   discretisation `x+ = A x + G0 a_k + G1 a_{k+1}`. The filter is time-varying from a prior
//!   at the first measurement (the relative velocity and `b` unknown) and converges to the
//!   steady-state gain of the dual Riccati equation.
//! - Control state `s = [eps, eps', eps''] = [d - R y_r, d', b - a]`, `eps''' = j_r - j`
//!   (target jerk as disturbance, tracker jerk `j` as input), LQR `j = -K s_hat`.
//! - Feedback linearisation at the nominal mass: with
//!   `p''' = (f/m0) R [w_y, -w_x, 0]' + (lambda/m0) R e3`, `b_j = m0 R' j` gives
//!   `w_x = -b_j,y / f`, `w_y = b_j,x / f`, `lambda = b_j,z`.
//! - Heading: the yaw rate turns the body x axis toward the target, `w_z = k_psi atan2(y_y, y_x)`.
//!
//! Commands saturate like the policy's.

use super::riccati::{lqr_gain, spectral_radius};
use crate::config::LqgConfig;
use crate::env::filter::FilterModel;
use crate::env::SimParams;
use crate::math::{rotate, rotate_inv, Quat, Vec3};
use anyhow::Result;
use nalgebra::{DMatrix, Matrix3, RowVector3, Vector3};

/// The designed gains (the same for the three axes).
#[derive(Clone, Debug, PartialEq)]
pub struct LqgDesign {
    /// Discrete triple integrator `A` (control and estimator models alike).
    pub a: DMatrix<f64>,
    /// Input matrix of the tracker jerk in the control model (`eps''' = -j`).
    pub b: DMatrix<f64>,
    /// LQR weights `Q` (diagonal) and `R`.
    pub q: DMatrix<f64>,
    /// LQR weight on the jerk.
    pub r: DMatrix<f64>,
    /// LQR gain, `j = -K s_hat`.
    pub k: DMatrix<f64>,
    /// Kalman process noise covariance per step.
    pub w: DMatrix<f64>,
    /// Measurement noise variance of one axis, m^2.
    pub v: DMatrix<f64>,
    /// Measurement matrix `C = [1, 0, 0]`.
    pub c: DMatrix<f64>,
    /// Estimator covariance after the first measurement.
    pub p0: DMatrix<f64>,
    /// Steady-state Kalman gain (the limit of the time-varying filter's gain).
    pub l: DMatrix<f64>,
    /// Heading gain.
    pub yaw_gain: f64,
}

impl LqgDesign {
    /// Solve the Riccati equations for sampling time `sim.ts`.
    pub fn new(cfg: &LqgConfig, sim: &SimParams) -> Result<Self> {
        let t = sim.ts as f64;
        // The estimator's model, the environment filter's (`task.observe_filter`): the jerk of
        // `b`, held over a step, enters like the control input does.
        let model = FilterModel::new(t, cfg.accel_jerk_std, cfg.meas_std);
        let l = model.steady_state_gain()?;
        let FilterModel { a, g, w, c, v } = model;
        let b = -g;
        let q = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
            cfg.q_pos, cfg.q_vel, cfg.q_acc,
        ]));
        let r = DMatrix::from_element(1, 1, cfg.r_jerk);
        let k = lqr_gain(&a, &b, &q, &r)?;
        let p0 = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
            cfg.meas_std.powi(2),
            cfg.initial_velocity_std.powi(2),
            cfg.initial_accel_std.powi(2),
        ]));
        Ok(LqgDesign {
            a,
            b,
            q,
            r,
            k,
            w,
            v,
            c,
            p0,
            l,
            yaw_gain: cfg.yaw_gain,
        })
    }

    /// The LQR closed loop `A - B K` of one axis.
    pub fn controller_matrix(&self) -> DMatrix<f64> {
        &self.a - &self.b * &self.k
    }

    /// The steady-state estimation-error dynamics `(I - L C) A` of one axis.
    pub fn estimator_matrix(&self) -> DMatrix<f64> {
        (DMatrix::identity(3, 3) - &self.l * &self.c) * &self.a
    }

    /// Spectral radius of the nominal closed loop of one axis: by separation, the larger of
    /// those of the controller and of the estimator.
    pub fn closed_loop_spectral_radius(&self) -> f64 {
        spectral_radius(&self.controller_matrix()).max(spectral_radius(&self.estimator_matrix()))
    }
}

fn mat3(m: &DMatrix<f64>) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| m[(r, c)])
}

/// One LQG controller instance (its estimates and covariance), per environment.
#[derive(Clone, Debug)]
pub struct Lqg {
    yaw_gain: f64,
    a: Matrix3<f64>,
    /// Inputs of `a_k` and `a_{k+1}` in the estimator's prediction.
    g0: Vector3<f64>,
    g1: Vector3<f64>,
    w: Matrix3<f64>,
    v: f64,
    p0: Matrix3<f64>,
    k: RowVector3<f64>,
    /// `[d, d', b]` per world axis.
    x_hat: [Vector3<f64>; 3],
    /// Estimate covariance (the same for the three axes: same model, same noise).
    p: Matrix3<f64>,
    /// Own acceleration at the previous sample, m/s^2.
    last_acc: [f64; 3],
    started: bool,
}

impl Lqg {
    /// A controller with no measurement yet.
    pub fn new(design: &LqgDesign, sim: &SimParams) -> Self {
        let t = sim.ts as f64;
        Lqg {
            yaw_gain: design.yaw_gain,
            a: mat3(&design.a),
            g0: -Vector3::new(t * t / 3.0, t / 2.0, 0.0),
            g1: -Vector3::new(t * t / 6.0, t / 2.0, 0.0),
            w: mat3(&design.w),
            v: design.v[(0, 0)],
            p0: mat3(&design.p0),
            k: RowVector3::new(design.k[(0, 0)], design.k[(0, 1)], design.k[(0, 2)]),
            x_hat: [Vector3::zeros(); 3],
            p: Matrix3::zeros(),
            last_acc: [0.0; 3],
            started: false,
        }
    }

    /// The estimate `[d, d', b]` of each world axis (zero before the first measurement).
    pub fn estimate(&self) -> [[f64; 3]; 3] {
        self.x_hat.map(|x| [x[0], x[1], x[2]])
    }

    /// The current Kalman gain: the covariance after the last update times `C' / V`.
    pub fn kalman_gain(&self) -> Vector3<f64> {
        self.p.column(0) / self.v
    }

    /// Normalised action from the noisy error measurement `e_meas` (= y_r - y + w), the true
    /// attitude `q` and the current thrust `thrust`.
    pub fn act(&mut self, sim: &SimParams, e_meas: Vec3, q: Quat, thrust: f32) -> [f32; 4] {
        let y_r = sim.set_point();
        let y_meas: Vec3 = std::array::from_fn(|i| y_r[i] - e_meas[i]);
        let z = rotate(q, y_meas).map(|x| x as f64); // d measured
        let ry = rotate(q, y_r).map(|x| x as f64);
        let m0 = sim.nominal_mass as f64;
        let f = thrust as f64;
        // `dynamics::acceleration` at alpha = 1, in f64 like the rest of the estimator.
        let acc_dir = rotate(q, [0.0, 0.0, 1.0]);
        let acc: [f64; 3] = std::array::from_fn(|i| {
            f / m0 * acc_dir[i] as f64 - if i == 2 { sim.gravity as f64 } else { 0.0 }
        });

        if !self.started {
            self.p = self.p0;
            self.x_hat = z.map(|d| Vector3::new(d, 0.0, 0.0));
            self.started = true;
        } else {
            // Predict over the step with the own acceleration at both ends, then correct.
            let p_pred = self.a * self.p * self.a.transpose() + self.w;
            let gain = p_pred.column(0) / (p_pred[(0, 0)] + self.v);
            self.p = p_pred - gain * p_pred.row(0);
            for ax in 0..3 {
                let pred =
                    self.a * self.x_hat[ax] + self.g0 * self.last_acc[ax] + self.g1 * acc[ax];
                self.x_hat[ax] = pred + gain * (z[ax] - pred[0]);
            }
        }
        self.last_acc = acc;

        let jerk: [f64; 3] = std::array::from_fn(|ax| {
            let x = &self.x_hat[ax];
            let s = Vector3::new(x[0] - ry[ax], x[1], x[2] - acc[ax]);
            -(self.k * s)[0]
        });

        // Feedback linearisation at the nominal mass.
        let f = f.max(sim.thrust_min as f64);
        let bj =
            rotate_inv(q, [jerk[0] as f32, jerk[1] as f32, jerk[2] as f32]).map(|x| x as f64 * m0);
        let bearing = (y_meas[1] as f64).atan2(y_meas[0] as f64);
        let (wr, tr) = (sim.max_body_rate as f64, sim.max_thrust_rate as f64);
        let w_x = (-bj[1] / f).clamp(-wr, wr);
        let w_y = (bj[0] / f).clamp(-wr, wr);
        let w_z = (self.yaw_gain * bearing).clamp(-wr, wr);
        let lambda = bj[2].clamp(-tr, tr);
        [
            (w_x / wr) as f32,
            (w_y / wr) as f32,
            (w_z / wr) as f32,
            (lambda / tr) as f32,
        ]
    }
}
