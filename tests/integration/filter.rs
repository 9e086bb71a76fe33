//! The relative-position filter of `task.observe_filter` (`env::filter`): its estimates in
//! the actor observation against the critic's noise-free relative velocity and acceleration,
//! and against the LQG baseline's own estimator fed the same readings.

use crate::common::OneEnv;
use mavtrack::config::Config;
use mavtrack::control::lqg::{Lqg, LqgDesign};
use mavtrack::env::filter::FILTER_OBS_DIM;
use mavtrack::env::{BatchedEnv, CpuEnv, SimParams, StepOut};

/// A filtered-rates config whose tracker hovers at mass `alpha m0` under the zero action,
/// without delay, the target on sinusoids and ramps within reach.
fn hovering(alpha: f64) -> Config {
    let mut c = Config::default();
    c.task.observe_filter = true;
    c.domain.alpha = [alpha, alpha];
    c.domain.delay = [0.0, 0.0];
    c.dynamics.initial_thrust = c.dynamics.hover_thrust(alpha);
    c.task.far_spawn_fraction = 0.0;
    // Targets that stay within the lost distance of a tracker that does not follow.
    c.target.amplitude_xy = [1.0, 3.0];
    c.target.amplitude_z = [1.0, 3.0];
    c.target.ramp_speed = [0.2, 1.0];
    c.target.stop_probability = 0.0;
    c.target.weights.sinusoid = 1.0;
    c.target.weights.ramp = 1.0;
    c
}

/// Over steps 100-300 of 64 hovering trackers, the RMS of (estimate - truth) and of the
/// truth, for the relative velocity and acceleration in the body frame.
fn estimate_errors(c: &Config) -> ([f64; 2], [f64; 2]) {
    let n = 64;
    let mut env = CpuEnv::new(c, n, Some(1)).unwrap();
    let sim = *env.sim();
    let mut out = StepOut::new(n, &sim);
    env.reset(5, &mut out).unwrap();
    let at = sim.history_dim() + 3; // after the attitude
    let zero = vec![0.0f32; 4 * n];
    let (mut err, mut truth, mut count) = ([0.0f64; 2], [0.0f64; 2], 0usize);
    // A target that runs into the tracker ends its episode (a collision): that tracker's
    // filter restarts, and it is left out.
    let mut ended = vec![false; n];
    for k in 0..300 {
        env.step(&zero, &mut out).unwrap();
        for (e, info) in ended.iter_mut().zip(&out.info) {
            *e |= info.done();
        }
        if k < 100 {
            continue;
        }
        for i in (0..n).filter(|&i| !ended[i]) {
            let est = &out.actor(i)[at..at + FILTER_OBS_DIM];
            let real = &out.critic(i)[3..9];
            for j in 0..FILTER_OBS_DIM {
                err[j / 3] += f64::from(est[j] - real[j]).powi(2);
                truth[j / 3] += f64::from(real[j]).powi(2);
            }
            count += 1;
        }
    }
    let kept = ended.iter().filter(|e| !**e).count();
    assert!(kept >= n / 2, "only {kept} of {n} episodes ran 300 steps");
    let rms = |s: [f64; 2]| s.map(|x| (x / (3 * count) as f64).sqrt());
    (rms(err), rms(truth))
}

/// At the nominal mass the filter reads the relative velocity to a few cm/s and the relative
/// acceleration to half its size (the sinusoids' jerk makes it lag); with no correction
/// (zero gains) the errors would be the truth's own size.
#[test]
fn the_filter_estimates_the_critics_relative_velocity_and_acceleration() {
    let (err, truth) = estimate_errors(&hovering(1.0));
    eprintln!(
        "alpha 1.0: error RMS v {:.4} m/s, a {:.4} m/s^2; truth RMS v {:.4}, a {:.4}",
        err[0], err[1], truth[0], truth[1]
    );
    assert!(
        err[0] < 0.05 && err[0] < 0.1 * truth[0],
        "velocity {err:?} vs {truth:?}"
    );
    assert!(err[1] < 0.6 * truth[1], "acceleration {err:?} vs {truth:?}");
}

/// At 1.3 m0 the own acceleration the filter computes at the nominal mass is off by 0.3 g
/// (hovering, the real one is zero);
/// the unexplained-acceleration state `b` absorbs that, and the estimates stay as good.
#[test]
fn the_filter_absorbs_a_mass_error() {
    let (nominal, _) = estimate_errors(&hovering(1.0));
    let (heavy, truth) = estimate_errors(&hovering(1.3));
    eprintln!(
        "alpha 1.3: error RMS v {:.4} m/s, a {:.4} m/s^2 (alpha 1.0: {:.4}, {:.4})",
        heavy[0], heavy[1], nominal[0], nominal[1]
    );
    // Not absorbed, the 0.3 g offset alone would be an acceleration error of 2.9 m/s^2.
    assert!(
        heavy[0] <= 1.05 * nominal[0] + 1e-3,
        "velocity {heavy:?} vs {nominal:?}"
    );
    assert!(
        heavy[1] <= 1.05 * nominal[1] + 1e-2,
        "acceleration {heavy:?} vs {nominal:?}"
    );
    assert!(heavy[1] < 0.6 * truth[1]);
}

/// The LQG's time-varying filter (f64) fed the same readings, attitude and thrust converges
/// to the environment's steady-state filter (f32): the two estimates of [d, d', b] agree.
#[test]
fn the_filter_is_the_lqg_estimator_in_steady_state() {
    agrees_with_the_lqg_estimator([0.0, 0.0], 200);
}

/// With the LQG's prior (`task.filter_prior`) the environment's filter is the LQG's
/// time-varying one from the first reading on.
#[test]
fn the_filter_with_a_prior_is_the_lqg_estimator_from_the_first_reading() {
    let lqg = Config::default().lqg;
    agrees_with_the_lqg_estimator([lqg.initial_velocity_std, lqg.initial_accel_std], 0);
}

/// The environment filter with prior `prior` and the LQG's estimator, fed the same readings
/// while the LQG flies, agree on [d, d', b] from step `from` on, in 4 environments.
fn agrees_with_the_lqg_estimator(prior: [f64; 2], from: usize) {
    let mut c = Config::default();
    (c.task.observe_filter, c.task.filter_prior) = (true, prior);
    c.lqg.meas_std = c.task.noise_std;
    c.lqg.accel_jerk_std = c.task.filter_jerk_std;
    let sim = SimParams::from_config(&c);
    let design = LqgDesign::new(&c.lqg, &sim).unwrap();
    for env in 0..4u32 {
        let mut one = OneEnv::reset(&sim, env);
        let mut lqg = Lqg::new(&design, &sim);
        let mut worst = [0.0f64; 3];
        for k in 0..300 {
            let a = lqg.act(&sim, one.reading, one.state.q, one.state.thrust);
            if k >= from {
                for (theirs, ours) in lqg.estimate().iter().zip(one.state.kf.chunks_exact(3)) {
                    for (w, (t, o)) in worst.iter_mut().zip(theirs.iter().zip(ours)) {
                        *w = w.max((f64::from(*o) - t).abs());
                    }
                }
            }
            one.step(&sim, a);
        }
        eprintln!(
            "env {env}: worst |difference| d {:.2e} m, d' {:.2e} m/s, b {:.2e} m/s^2",
            worst[0], worst[1], worst[2]
        );
        assert!(worst[0] < 1e-5, "d: {worst:?}");
        assert!(worst[1] < 1e-4, "d': {worst:?}");
        assert!(worst[2] < 1e-3, "b: {worst:?}");
    }
}
