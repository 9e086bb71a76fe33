//! The LQG baseline's gains checked independently of our Riccati solver: the DARE residuals,
//! the closed-loop eigenvalues, SciPy's `solve_discrete_are` (numbers printed by
//! `tools/lqg_reference.py` and pinned here), and the time-varying filter's limit.

use mavtrack::config::Config;
use mavtrack::control::riccati::{dare, spectral_radius};
use mavtrack::control::{Lqg, LqgDesign};
use mavtrack::env::SimParams;
use nalgebra::DMatrix;

// `python3 tools/lqg_reference.py` on configs/default.toml (t_s = 0.05 s).
const SCIPY_K: [f64; 3] = [
    -1.588107589491e+01,
    -1.380486540733e+01,
    -5.205990225430e+00,
];
const SCIPY_L: [f64; 3] = [4.998217853873e-01, 3.428420380619e+00, 1.178721311201e+01];
const SCIPY_CTRL_EIG: [f64; 3] = [0.889840819110, 0.922113513443, 0.922113513443];
const SCIPY_EST_EIG: [f64; 3] = [0.706619135742, 0.841336419403, 0.841336419403];

fn design() -> (Config, SimParams, LqgDesign) {
    let c = Config::default();
    let sim = SimParams::from_config(&c);
    let d = LqgDesign::new(&c.lqg, &sim).unwrap();
    (c, sim, d)
}

fn sorted_eig_norms(m: &DMatrix<f64>) -> Vec<f64> {
    let mut v: Vec<f64> = m.complex_eigenvalues().iter().map(|z| z.norm()).collect();
    v.sort_by(f64::total_cmp);
    v
}

fn assert_close(what: &str, ours: &[f64], theirs: &[f64], rel: f64) {
    for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
        assert!(
            (a - b).abs() <= rel * b.abs(),
            "{what}[{i}]: ours {a:.12e}, SciPy {b:.12e}; if configs/default.toml's [lqg] or \
             t_s changed, rerun tools/lqg_reference.py and update the pinned numbers"
        );
    }
}

/// `A'PA - A'PB (R + B'PB)^-1 B'PA + Q - P`, relative to the largest entry of `P`.
fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> f64 {
    let s_inv = (r + b.transpose() * p * b).try_inverse().unwrap();
    let resid =
        a.transpose() * p * a - a.transpose() * p * b * s_inv * b.transpose() * p * a + q - p;
    resid.abs().max() / p.abs().max()
}

#[test]
fn both_riccati_solutions_solve_their_equations() {
    let (_, _, d) = design();
    let p = dare(&d.a, &d.b, &d.q, &d.r).unwrap();
    let ctrl = dare_residual(&d.a, &d.b, &d.q, &d.r, &p);
    let (at, ct) = (d.a.transpose(), d.c.transpose());
    let m = dare(&at, &ct, &d.w, &d.v).unwrap();
    let est = dare_residual(&at, &ct, &d.w, &d.v, &m);
    eprintln!("relative DARE residuals: LQR {ctrl:.1e}, Kalman {est:.1e}");
    assert!(ctrl < 1e-10 && est < 1e-10, "{ctrl} {est}");
    // Both solutions are symmetric positive definite.
    for x in [&p, &m] {
        assert!((x - x.transpose()).abs().max() < 1e-9 * x.abs().max());
        assert!(x
            .clone()
            .symmetric_eigen()
            .eigenvalues
            .iter()
            .all(|&e| e > 0.0));
    }
}

#[test]
fn gains_and_closed_loop_eigenvalues_match_scipy() {
    let (_, _, d) = design();
    assert_close("K", d.k.as_slice(), &SCIPY_K, 1e-6);
    assert_close("L", d.l.as_slice(), &SCIPY_L, 1e-6);
    let ctrl = sorted_eig_norms(&d.controller_matrix());
    let est = sorted_eig_norms(&d.estimator_matrix());
    assert_close("|eig(A - B K)|", &ctrl, &SCIPY_CTRL_EIG, 1e-6);
    assert_close("|eig((I - L C) A)|", &est, &SCIPY_EST_EIG, 1e-6);
    assert!(d.closed_loop_spectral_radius() < 1.0);
    assert_eq!(
        d.closed_loop_spectral_radius(),
        spectral_radius(&d.controller_matrix()).max(spectral_radius(&d.estimator_matrix()))
    );
}

/// A fresh controller on a tracker held level at the nominal hover thrust (own acceleration
/// zero), and a function feeding it one error measurement.
fn hovering() -> (SimParams, LqgDesign, Lqg, impl Fn(&mut Lqg, [f32; 3])) {
    let (_, sim, d) = design();
    let lqg = Lqg::new(&d, &sim);
    let s = sim;
    let measure = move |lqg: &mut Lqg, e: [f32; 3]| {
        lqg.act(&s, e, [1.0, 0.0, 0.0, 0.0], s.nominal_mass * s.gravity);
    };
    (sim, d, lqg, measure)
}

/// The filter starts from its prior and its gain converges to the steady-state gain.
#[test]
fn time_varying_filter_converges_to_the_steady_state_gain() {
    let (_, d, mut lqg, measure) = hovering();
    measure(&mut lqg, [0.0; 3]);
    let first = lqg.kalman_gain();
    // The first measurement is taken as the position: P0 C' / V = [1, 0, 0].
    assert!(
        (first - nalgebra::Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12,
        "{first}"
    );
    for _ in 0..400 {
        measure(&mut lqg, [0.0; 3]);
    }
    let gain = lqg.kalman_gain();
    assert_close("converged L", gain.as_slice(), d.l.as_slice(), 1e-9);
}

/// Noise-free measurements of a relative motion with constant velocity and acceleration, the
/// tracker hovering level: the estimate finds the velocity and the unexplained acceleration.
#[test]
fn estimator_recovers_relative_velocity_and_acceleration() {
    let (sim, _, mut lqg, measure) = hovering();
    let (v, b) = ([0.3, -0.2, 0.1], [0.05, 0.02, -0.04]);
    let y_r = sim.set_point();
    let t_s = sim.ts as f64;
    for k in 0..600 {
        let t = k as f64 * t_s;
        let y: [f32; 3] =
            std::array::from_fn(|i| (y_r[i] as f64 + v[i] * t + 0.5 * b[i] * t * t) as f32);
        let e = std::array::from_fn(|i| y_r[i] - y[i]);
        measure(&mut lqg, e);
    }
    let t = 599.0 * t_s;
    let est = lqg.estimate();
    for i in 0..3 {
        let vel = v[i] + b[i] * t;
        assert!(
            (est[i][1] - vel).abs() < 2e-3,
            "axis {i}: d' {} vs {vel}",
            est[i][1]
        );
        assert!(
            (est[i][2] - b[i]).abs() < 2e-3,
            "axis {i}: b {} vs {}",
            est[i][2],
            b[i]
        );
    }
}
