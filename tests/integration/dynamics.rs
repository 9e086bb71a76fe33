//! Closed forms and invariants of the training model (paper eqs. 1-3).

use crate::common::*;
use mavtrack::config::{Config, ModelVariant, ThrustRateMapping};
use mavtrack::env::dynamics::{action_to_command, advance, integrate_segment};
use mavtrack::env::kernel::step_env;
use mavtrack::env::SimParams;
use mavtrack::math::{quat_to_matrix, Quat};

/// The defaults with the paper's thrust-rate mapping, lambda = a lambda_max: what the closed
/// forms, the fine reference and the delay tests (whose shifted action sequences see another
/// thrust than the delayed commands were issued at) are written for.
fn absolute_config() -> Config {
    let mut c = Config::default();
    c.task.thrust_rate_mapping = ThrustRateMapping::Absolute;
    c
}

fn sim() -> SimParams {
    SimParams::from_config(&absolute_config())
}

#[test]
fn hover_equilibrium_stays_put() {
    let sim = sim();
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.0, 0.0);
    let mut s = hover_state(&sim);
    for _ in 0..800 {
        s = step_env(&sim, &s, &ep, [0.0; 4]).0;
    }
    assert_eq!(s.p, [0.0; 3], "hover drifted");
    assert_eq!(s.v, [0.0; 3]);
    assert_eq!(s.q, [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(s.thrust, 9.8);
}

#[test]
fn free_fall_at_minimum_thrust_matches_closed_form() {
    let sim = sim();
    for alpha in [0.6f32, 1.0, 1.4] {
        let ep = fixed_episode([0.75, 0.0, 0.0], alpha, 0.0);
        let mut s = hover_state(&sim);
        s.thrust = sim.thrust_min;
        let steps = 40;
        for _ in 0..steps {
            // lambda = -20 N/s keeps the thrust at its lower limit.
            s = step_env(&sim, &s, &ep, [0.0, 0.0, 0.0, -1.0]).0;
        }
        let t = steps as f64 * 0.05;
        let a = 0.1 / alpha as f64 - 9.8;
        let z = 0.5 * a * t * t;
        assert_eq!(s.thrust, sim.thrust_min);
        assert!(
            (s.p[2] as f64 - z).abs() < 1e-4 * z.abs(),
            "alpha {alpha}: z {} vs closed form {z}",
            s.p[2]
        );
        assert!((s.v[2] as f64 - a * t).abs() < 1e-4 * (a * t).abs());
        assert_eq!(s.p[0], 0.0);
    }
}

fn closed_form_rotation(w: [f64; 3], t: f64) -> [[f64; 3]; 3] {
    // Rodrigues: exp(t [w]x).
    let th = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt() * t;
    let n = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let k = [w[0] / n, w[1] / n, w[2] / n];
    let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let kk: f64 = (0..3).map(|m| kx[i][m] * kx[m][j]).sum();
            r[i][j] = if i == j { 1.0 } else { 0.0 } + th.sin() * kx[i][j] + (1.0 - th.cos()) * kk;
        }
    }
    r
}

#[test]
fn constant_body_rate_matches_closed_form_rotation() {
    let sim = sim();
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.0, 0.0);
    let a = [0.3f32, -0.6, 0.9, 0.0];
    let w = [a[0] as f64 * 4.0, a[1] as f64 * 4.0, a[2] as f64 * 4.0];
    let mut s = hover_state(&sim);
    for k in 1..=100 {
        s = step_env(&sim, &s, &ep, a).0;
        if k % 25 == 0 {
            let want = closed_form_rotation(w, k as f64 * 0.05);
            let got = quat_to_matrix(s.q);
            for i in 0..3 {
                for j in 0..3 {
                    assert!(
                        (got[i][j] as f64 - want[i][j]).abs() < 2e-5,
                        "step {k}: R[{i}][{j}] {} vs {}",
                        got[i][j],
                        want[i][j]
                    );
                }
            }
        }
    }
}

fn orthonormality_error(q: Quat) -> f32 {
    let r = quat_to_matrix(q);
    let mut worst = 0.0f32;
    for i in 0..3 {
        for j in 0..3 {
            let d: f32 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
            worst = worst.max((d - if i == j { 1.0 } else { 0.0 }).abs());
        }
    }
    worst
}

#[test]
fn attitude_stays_orthonormal_over_1e5_steps() {
    let sim = sim();
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.0, 0.03);
    let mut s = hover_state(&sim);
    let acts = wobble_actions(1000, 1.0);
    for k in 0..100_000 {
        s = step_env(&sim, &s, &ep, acts[k % acts.len()]).0;
    }
    let n = s.q.iter().map(|x| x * x).sum::<f32>().sqrt();
    assert!((n - 1.0).abs() < 1e-6, "|q| = {n}");
    assert!(
        orthonormality_error(s.q) < 1e-5,
        "R^T R - I = {}",
        orthonormality_error(s.q)
    );
}

/// A fine f64 reference: RK4 on the full state (p, v, quaternion, thrust) with 2000 steps per
/// sampling period; saturation applied to the thrust derivative.
fn fine_reference(alpha: f64, actions: &[[f32; 4]]) -> ([f64; 3], [f64; 4]) {
    let (g, m0, fmin, fmax) = (9.8, 1.0, 0.1, 19.6);
    let mut x = [0.0f64; 11]; // p, v, q, f
    x[6] = 1.0;
    x[10] = 9.8;
    let deriv = |x: &[f64; 11], u: [f64; 4]| {
        let (qw, qx, qy, qz) = (x[6], x[7], x[8], x[9]);
        let f = x[10];
        let bz = [
            2.0 * (qx * qz + qw * qy),
            2.0 * (qy * qz - qw * qx),
            1.0 - 2.0 * (qx * qx + qy * qy),
        ];
        let (w0, w1, w2) = (u[0], u[1], u[2]);
        let mut d = [0.0; 11];
        d[..3].copy_from_slice(&x[3..6]);
        for i in 0..3 {
            d[3 + i] = bz[i] * f / (alpha * m0);
        }
        d[5] -= g;
        d[6] = 0.5 * (-qx * w0 - qy * w1 - qz * w2);
        d[7] = 0.5 * (qw * w0 + qy * w2 - qz * w1);
        d[8] = 0.5 * (qw * w1 - qx * w2 + qz * w0);
        d[9] = 0.5 * (qw * w2 + qx * w1 - qy * w0);
        let lam = u[3];
        d[10] = if (f >= fmax && lam > 0.0) || (f <= fmin && lam < 0.0) {
            0.0
        } else {
            lam
        };
        d
    };
    let n = 2000;
    let h = 0.05 / n as f64;
    for a in actions {
        let u = [
            a[0] as f64 * 4.0,
            a[1] as f64 * 4.0,
            a[2] as f64 * 4.0,
            a[3] as f64 * 20.0,
        ];
        for _ in 0..n {
            let k1 = deriv(&x, u);
            let mut t = x;
            (0..11).for_each(|i| t[i] = x[i] + 0.5 * h * k1[i]);
            let k2 = deriv(&t, u);
            (0..11).for_each(|i| t[i] = x[i] + 0.5 * h * k2[i]);
            let k3 = deriv(&t, u);
            (0..11).for_each(|i| t[i] = x[i] + h * k3[i]);
            let k4 = deriv(&t, u);
            (0..11).for_each(|i| x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
            x[10] = x[10].clamp(fmin, fmax);
        }
    }
    let qn = (x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9]).sqrt();
    (
        [x[0], x[1], x[2]],
        [x[6] / qn, x[7] / qn, x[8] / qn, x[9] / qn],
    )
}

/// Integration error of the default 4 sub-steps against the fine reference, over 2 s of
/// aggressive commands that also drive the thrust into saturation. Measured (f32 kernel,
/// `cargo test --release --test integration dynamics:: -- --nocapture`): 1.6e-5 m with 1
/// sub-step, 3e-6 m with 2, 7e-6 m with 4, 1e-5 m with 16: past 2 sub-steps f32 rounding, not
/// truncation, dominates (rotation and thrust are exact per segment). The default is 2.
#[test]
fn integration_error_against_fine_reference_is_small() {
    let actions = wobble_actions(40, 0.9);
    let (p_ref, q_ref) = fine_reference(0.8, &actions);
    for substeps in [1u32, 2, 4, 16] {
        let mut c = absolute_config();
        c.dynamics.substeps = substeps;
        let sim = SimParams::from_config(&c);
        let ep = fixed_episode([0.75, 0.0, 0.0], 0.8, 0.0);
        let mut s = hover_state(&sim);
        for a in &actions {
            s = step_env(&sim, &s, &ep, *a).0;
        }
        let err = (0..3)
            .map(|i| (s.p[i] as f64 - p_ref[i]).abs())
            .fold(0.0, f64::max);
        let qerr = (0..4)
            .map(|i| (s.q[i] as f64 - q_ref[i]).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "substeps {substeps}: position error {err:.2e} m, quaternion error {qerr:.2e} over 2 s"
        );
        assert!(qerr < 1e-5, "rotation is exact per segment; error {qerr}");
        if substeps >= 2 {
            assert!(err < 5e-4, "substeps {substeps}: position error {err} m");
        }
    }
}

#[test]
fn thrust_saturates_at_both_limits() {
    let sim = sim();
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.0, 0.0);
    let mut s = hover_state(&sim);
    for _ in 0..20 {
        s = step_env(&sim, &s, &ep, [0.0, 0.0, 0.0, 1.0]).0;
    }
    assert_eq!(s.thrust, sim.thrust_max);
    for _ in 0..40 {
        s = step_env(&sim, &s, &ep, [0.0, 0.0, 0.0, -1.0]).0;
    }
    assert_eq!(s.thrust, sim.thrust_min);
    // Out-of-range actions saturate at the actuator limits: 5 x full scale acts as full scale.
    let s0 = hover_state(&sim);
    let big = step_env(&sim, &s0, &ep, [5.0, 0.0, 0.0, 5.0]).0;
    let full = step_env(&sim, &s0, &ep, [1.0, 0.0, 0.0, 1.0]).0;
    assert_eq!(big, full);
    // One step of full thrust rate: +20 N/s x 0.05 s.
    assert!((full.thrust - (9.8 + 1.0)).abs() < 1e-5);
}

/// The two thrust-rate mappings' parameters: absolute, relative above hover.
fn mapped_sims() -> [SimParams; 2] {
    let mut c = Config::default();
    assert_eq!(
        c.task.thrust_rate_mapping,
        ThrustRateMapping::RelativeAboveHover,
        "the shipped recipe's mapping is the default"
    );
    [
        ThrustRateMapping::Absolute,
        ThrustRateMapping::RelativeAboveHover,
    ]
    .map(|m| {
        c.task.thrust_rate_mapping = m;
        SimParams::from_config(&c)
    })
}

/// `task.thrust_rate_mapping = "relative_above_hover"`: the absolute mapping at or below the
/// nominal hover thrust m0 g, the relative one above it (the heavy end's hover), saturated at
/// lambda_max; and the step integrates it.
#[test]
fn relative_above_hover_scales_the_thrust_rate_only_above_the_nominal_hover() {
    let [abs, above] = mapped_sims();
    assert_eq!((abs.thrust_rate_mapping, above.thrust_rate_mapping), (0, 1));
    let hover0 = above.nominal_hover_thrust();
    for a in [
        [0.3, -0.2, 0.1, 0.5],
        [0.0, 0.0, 0.0, -1.0],
        [0.0, 0.0, 0.0, 0.02],
    ] {
        for f in [0.3 * hover0, 0.6 * hover0, hover0] {
            assert_eq!(
                action_to_command(&above, a, f),
                action_to_command(&abs, a, f),
                "below hover at {f} N, action {a:?}"
            );
        }
        for f in [1.2 * hover0, 1.4 * hover0, 3.0 * hover0] {
            // lambda_max a f / (m0 g), saturated at lambda_max; the body rates as absolute.
            let (u, u_abs) = (
                action_to_command(&above, a, f),
                action_to_command(&abs, a, f),
            );
            let want = (a[3] * above.max_thrust_rate * f / hover0)
                .clamp(-above.max_thrust_rate, above.max_thrust_rate);
            assert_eq!(u[3], want, "above hover at {f} N, action {a:?}");
            assert_eq!(
                u[..3],
                u_abs[..3],
                "body rates do not depend on the thrust mapping"
            );
        }
    }
    // The heavy end's hover: 1.4 times the absolute command, the same acceleration rate as nominal.
    let u = action_to_command(&above, [0.0, 0.0, 0.0, 0.5], 1.4 * hover0);
    assert!(
        (u[3] - 0.7 * above.max_thrust_rate).abs() < 1e-5,
        "{}",
        u[3]
    );
    assert_eq!(
        action_to_command(&above, [0.0, 0.0, 0.0, 0.9], 1.4 * hover0)[3],
        above.max_thrust_rate
    );
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.4, 0.0);
    let s0 = mavtrack::env::EnvState {
        thrust: 1.4 * hover0,
        ..hover_state(&above)
    };
    let s1 = step_env(&above, &s0, &ep, [0.0, 0.0, 0.0, 0.5]).0;
    assert!(
        (s1.thrust - s0.thrust - 0.7 * above.max_thrust_rate * above.ts).abs() < 1e-4,
        "{} -> {}",
        s0.thrust,
        s1.thrust
    );
}

fn run(sim: &SimParams, delay: f32, actions: &[[f32; 4]]) -> Vec<mavtrack::env::EnvState> {
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.0, delay);
    let mut s = hover_state(sim);
    actions
        .iter()
        .map(|a| {
            s = step_env(sim, &s, &ep, *a).0;
            s
        })
        .collect()
}

fn shifted(actions: &[[f32; 4]], by: usize) -> Vec<[f32; 4]> {
    (0..actions.len())
        .map(|k| if k < by { [0.0; 4] } else { actions[k - by] })
        .collect()
}

#[test]
fn delay_zero_is_no_delay_and_one_period_is_one_step_exactly() {
    let sim = sim();
    let acts = wobble_actions(60, 0.8);
    let no_delay = run(&sim, 0.0, &acts);
    // delta = 0: the first step already moves under the first command.
    assert!(no_delay[0].q != [1.0, 0.0, 0.0, 0.0]);
    let one_step = run(&sim, sim.ts, &acts);
    let shifted_no_delay = run(&sim, 0.0, &shifted(&acts, 1));
    for k in 0..acts.len() {
        let (a, b) = (one_step[k], shifted_no_delay[k]);
        assert_eq!(
            (a.p, a.v, a.q, a.thrust),
            (b.p, b.v, b.q, b.thrust),
            "step {k}"
        );
    }
    // And the first step under a one-period delay does nothing from hover.
    assert_eq!(one_step[0].p, [0.0; 3]);
    assert_eq!(one_step[0].q, [1.0, 0.0, 0.0, 0.0]);
}

#[test]
fn half_period_delay_splits_the_step() {
    let sim = sim();
    let acts = wobble_actions(10, 0.8);
    let half = run(&sim, 0.5 * sim.ts, &acts);
    // By hand: u(k-1) for t_s/2, then u(k) for t_s/2.
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.0, 0.0);
    let mut s = hover_state(&sim);
    let mut prev = [0.0f32; 4];
    for (k, a) in acts.iter().enumerate() {
        let cmd = |x: [f32; 4]| [x[0] * 4.0, x[1] * 4.0, x[2] * 4.0, x[3] * 20.0];
        integrate_segment(&sim, 1.0, &mut s, cmd(prev), 0.5 * sim.ts, false);
        integrate_segment(&sim, 1.0, &mut s, cmd(*a), 0.5 * sim.ts, false);
        prev = *a;
        let d = max_diff(&[s.p, s.v].concat(), &[half[k].p, half[k].v].concat());
        assert!(d < 1e-6, "step {k}: {d}");
        assert!(max_diff(&s.q, &half[k].q) < 1e-6);
    }
    let _ = ep;
}

#[test]
fn delay_longer_than_a_period_uses_the_command_buffer() {
    let sim = sim();
    let acts = wobble_actions(60, 0.8);
    // 1.5 t_s of delay is 1 step of shift plus half a period.
    let long = run(&sim, 1.5 * sim.ts, &acts);
    let equiv = run(&sim, 0.5 * sim.ts, &shifted(&acts, 1));
    // 2.5 t_s: 2 steps plus half a period.
    let longer = run(&sim, 2.5 * sim.ts, &acts);
    let equiv2 = run(&sim, 0.5 * sim.ts, &shifted(&acts, 2));
    for k in 0..acts.len() {
        // Equal up to f32 rounding of the split times, relative to how far the tracker flew.
        let tol = |p: [f32; 3]| 1e-5 * (1.0 + p.iter().map(|x| x.abs()).fold(0.0, f32::max));
        assert!(
            max_diff(&long[k].p, &equiv[k].p) < tol(equiv[k].p),
            "step {k}: {:?} vs {:?}",
            long[k].p,
            equiv[k].p
        );
        assert!(max_diff(&long[k].q, &equiv[k].q) < 1e-5, "step {k}");
        assert!(
            max_diff(&longer[k].p, &equiv2[k].p) < tol(equiv2[k].p),
            "step {k}"
        );
    }
}

#[test]
fn authors_model_has_one_step_thrust_lag_and_whole_step_delay() {
    let mut c = Config::default();
    c.dynamics.model = ModelVariant::Authors;
    let sim = SimParams::from_config(&c);
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.0, 0.0);
    let s0 = hover_state(&sim);
    // Full thrust rate: the thrust rises by 1 N but the step still flew at the old 9.8 N.
    let (s1, _) = advance(&sim, &ep, &s0, [0.0, 0.0, 0.0, 20.0]);
    assert!((s1.thrust - 10.8).abs() < 1e-5);
    assert_eq!(s1.p, [0.0; 3]);
    let (s2, _) = advance(&sim, &ep, &s1, [0.0; 4]);
    assert!(s2.p[2] > 0.0, "the raised thrust acts one step later");
    // Delay 0.05 s in this model is exactly one step.
    let ep1 = fixed_episode([0.75, 0.0, 0.0], 1.0, 0.05);
    let (d1, _) = advance(&sim, &ep1, &s0, [0.5, 0.0, 0.0, 0.0]);
    assert_eq!(d1.q, s0.q);
    let (d2, _) = advance(&sim, &ep1, &d1, [0.0; 4]);
    assert!(d2.q[1] > 0.0);
}
