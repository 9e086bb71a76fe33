//! The model-based baseline: feedback linearisation of the tracker's translation into a
//! triple integrator, LQR on the relative state, a steady-state Kalman filter on the noisy
//! relative position, and a separate heading loop (paper section IV-B). Like the paper's, it
//! is given the true attitude.
//!
//! Relative error in the world frame: `eps = (p_r - p) - R y_r = -R e`, measured as
//! `-R (e + w)`. Per axis `x = [eps, eps', eps'']` obeys `eps''' = j_r - j` (target jerk
//! `j_r` as process noise, tracker jerk `j` as input), discretised exactly at t_s. The jerk
//! `j = -K x_hat` is realised by feedback linearisation at the nominal mass: with
//! `p''' = (f/m0) R [w_y, -w_x, 0]' + (lambda/m0) R e3`, `b = m0 R' j` gives
//! `w_x = -b_y / f`, `w_y = b_x / f`, `lambda = b_z`. The yaw rate turns the body x axis
//! toward the target: `w_z = k_psi atan2(y_y, y_x)`. Commands saturate like the policy's.

use super::riccati::{kalman_gain, lqr_gain, spectral_radius};
use crate::config::LqgConfig;
use crate::env::SimParams;
use crate::math::{rotate, rotate_inv, Quat, Vec3};
use anyhow::Result;
use nalgebra::DMatrix;

/// The designed gains (the same for the three axes).
#[derive(Clone, Debug, PartialEq)]
pub struct LqgDesign {
    /// Discrete triple integrator `A`.
    pub a: DMatrix<f64>,
    /// Input matrix for the tracker jerk (`eps''' = -j`).
    pub b: DMatrix<f64>,
    /// LQR gain, `j = -K x_hat`.
    pub k: DMatrix<f64>,
    /// Kalman gain of the filtered estimate.
    pub l: DMatrix<f64>,
    /// Heading gain.
    pub yaw_gain: f64,
}

impl LqgDesign {
    /// Solve the Riccati equations for sampling time `sim.ts`.
    pub fn new(cfg: &LqgConfig, sim: &SimParams) -> Result<Self> {
        let t = sim.ts as f64;
        let a = DMatrix::from_row_slice(3, 3, &[1.0, t, t * t / 2.0, 0.0, 1.0, t, 0.0, 0.0, 1.0]);
        let b_jerk = DMatrix::from_row_slice(3, 1, &[t * t * t / 6.0, t * t / 2.0, t]);
        let b = -&b_jerk;
        let q = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
            cfg.q_pos, cfg.q_vel, cfg.q_acc,
        ]));
        let r = DMatrix::from_element(1, 1, cfg.r_jerk);
        let k = lqr_gain(&a, &b, &q, &r)?;
        // Process noise: a target jerk held over a step enters like the input does.
        let w = &b_jerk * b_jerk.transpose() * cfg.target_jerk_std.powi(2)
            + DMatrix::identity(3, 3) * 1e-12;
        let c = DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]);
        let v = DMatrix::from_element(1, 1, cfg.meas_std.powi(2));
        let l = kalman_gain(&a, &c, &w, &v)?;
        Ok(LqgDesign {
            a,
            b,
            k,
            l,
            yaw_gain: cfg.yaw_gain,
        })
    }

    /// Spectral radius of the nominal closed loop (plant, LQR, filtered estimator) of one
    /// axis: by separation, the larger of those of `A - B K` and `(I - L C) A`.
    pub fn closed_loop_spectral_radius(&self) -> f64 {
        let c = DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]);
        let ctrl = &self.a - &self.b * &self.k;
        let est = (DMatrix::identity(3, 3) - &self.l * c) * &self.a;
        spectral_radius(&ctrl).max(spectral_radius(&est))
    }

    /// The full 6x6 closed loop of one axis in (x, x_hat) coordinates, for tests.
    pub fn closed_loop_matrix(&self) -> DMatrix<f64> {
        // x+ = A x - B K x_hat;  x_hat+ = (I - L C)(A x_hat - B K x_hat) + L C x+.
        let c = DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]);
        let i = DMatrix::identity(3, 3);
        let bk = &self.b * &self.k;
        let top_l = self.a.clone();
        let top_r = -&bk;
        let lc = &self.l * &c;
        let bot_l = &lc * &self.a;
        let bot_r = (&i - &lc) * (&self.a - &bk) - &lc * &bk;
        let mut m = DMatrix::zeros(6, 6);
        m.view_mut((0, 0), (3, 3)).copy_from(&top_l);
        m.view_mut((0, 3), (3, 3)).copy_from(&top_r);
        m.view_mut((3, 0), (3, 3)).copy_from(&bot_l);
        m.view_mut((3, 3), (3, 3)).copy_from(&bot_r);
        m
    }
}

/// One LQG controller instance (its estimate and last jerk), per environment.
#[derive(Clone, Debug)]
pub struct Lqg {
    design: LqgDesign,
    x_hat: [[f64; 3]; 3],
    last_jerk: [f64; 3],
    started: bool,
}

impl Lqg {
    /// A controller with a fresh estimate.
    pub fn new(design: LqgDesign) -> Self {
        Lqg {
            design,
            x_hat: [[0.0; 3]; 3],
            last_jerk: [0.0; 3],
            started: false,
        }
    }

    /// Normalised action from the noisy error measurement `e_meas` (= y_r - y + w), the true
    /// attitude `q` and the current thrust `thrust`.
    pub fn act(&mut self, sim: &SimParams, e_meas: Vec3, q: Quat, thrust: f32) -> [f32; 4] {
        let d = &self.design;
        let z = rotate(q, e_meas).map(|x| -(x as f64)); // eps measured in the world frame
        let (k, l, a) = (&d.k, &d.l, &d.a);
        let mut jerk = [0.0f64; 3];
        for ax in 0..3 {
            let x = &mut self.x_hat[ax];
            if !self.started {
                *x = [z[ax], 0.0, 0.0];
            } else {
                // Predict with the jerk applied last step, then correct with the measurement.
                let u = self.last_jerk[ax];
                let mut pr = [0.0; 3];
                for r in 0..3 {
                    pr[r] = (0..3).map(|c| a[(r, c)] * x[c]).sum::<f64>() + d.b[(r, 0)] * u;
                }
                let innov = z[ax] - pr[0];
                for r in 0..3 {
                    x[r] = pr[r] + l[(r, 0)] * innov;
                }
            }
            jerk[ax] = -(0..3).map(|c| k[(0, c)] * x[c]).sum::<f64>();
        }
        self.started = true;

        // Feedback linearisation at the nominal mass.
        let m0 = sim.nominal_mass as f64;
        let f = (thrust as f64).max(sim.thrust_min as f64);
        let bj =
            rotate_inv(q, [jerk[0] as f32, jerk[1] as f32, jerk[2] as f32]).map(|x| x as f64 * m0);
        let y = [
            sim.set_point_x - e_meas[0],
            sim.set_point_y - e_meas[1],
            sim.set_point_z - e_meas[2],
        ];
        let bearing = (y[1] as f64).atan2(y[0] as f64);
        let (wr, tr) = (sim.max_body_rate as f64, sim.max_thrust_rate as f64);
        let w_x = (-bj[1] / f).clamp(-wr, wr);
        let w_y = (bj[0] / f).clamp(-wr, wr);
        let w_z = (d.yaw_gain * bearing).clamp(-wr, wr);
        let lambda = bj[2].clamp(-tr, tr);
        // The jerk actually commanded after saturation, for the next prediction.
        let applied = rotate(
            q,
            [
                (f * w_y / m0) as f32,
                (-f * w_x / m0) as f32,
                (lambda / m0) as f32,
            ],
        );
        self.last_jerk = applied.map(|x| x as f64);
        [
            (w_x / wr) as f32,
            (w_y / wr) as f32,
            (w_z / wr) as f32,
            (lambda / tr) as f32,
        ]
    }
}
