//! The batched API: reproducibility, reset distributions, and refusal of bad actions.

use crate::common::*;
use mavtrack::config::{Config, PeriodDraw};
use mavtrack::env::kernel::reset_env;
use mavtrack::env::params::family;
use mavtrack::env::{BatchedEnv, CpuEnv, EnvError, SimParams, StepOut};
use mavtrack::math::{norm, rotate_inv, sub};

fn run(c: &Config, seed: u32, threads: usize, n: usize, steps: usize) -> (StepOut, Vec<StepOut>) {
    let mut env = CpuEnv::new(c, n, Some(threads)).unwrap();
    let mut out = StepOut::new(n, env.sim());
    env.reset(seed, &mut out).unwrap();
    let first = out.clone();
    let acts = wobble_actions(steps + n, 1.0);
    let mut all = Vec::new();
    for k in 0..steps {
        let batch: Vec<f32> = (0..n).flat_map(|i| acts[k + i]).collect();
        env.step(&batch, &mut out).unwrap();
        all.push(out.clone());
    }
    (first, all)
}

#[test]
fn identical_seeds_give_identical_batches_on_any_thread_count() {
    let c = Config::default();
    let (a0, a) = run(&c, 42, 1, 300, 200);
    let (b0, b) = run(&c, 42, 2, 300, 200);
    assert_eq!(a0, b0);
    assert_eq!(a, b, "1 and 2 threads must agree bit for bit");
    let (c0, _) = run(&c, 43, 2, 300, 1);
    assert_ne!(a0.actor_obs, c0.actor_obs, "another seed gives other draws");
    assert!(
        a.iter().any(|o| o.info.iter().any(|i| i.done())),
        "the run should cross an auto-reset"
    );
}

#[test]
fn reset_draws_stay_inside_their_ranges() {
    let mut c = Config::default();
    c.target.weights.fixed = 1.0;
    c.target.weights.ramp = 1.0;
    c.task.initial_yaw = [-0.5, 0.5];
    c.task.far_spawn_fraction = 0.0; // Table I's spawn (the far one has its own test below)
    let sim = SimParams::from_config(&c);
    let mut counts = [0usize; 3];
    let (mut amin, mut amax) = (f32::MAX, f32::MIN);
    let (alpha, delay) = (
        c.domain.alpha.map(|x| x as f32),
        c.domain.delay.map(|x| x as f32),
    );
    let k_range = c.target.period_factor.map(|x| x as f32);
    for env in 0..3000u32 {
        let (s, ep) = reset_env(&sim, env, env % 7);
        assert!(
            ep.alpha >= alpha[0] && ep.alpha <= alpha[1],
            "alpha {}",
            ep.alpha
        );
        assert!(
            ep.delay >= delay[0] && ep.delay <= delay[1],
            "delay {}",
            ep.delay
        );
        amin = amin.min(ep.alpha);
        amax = amax.max(ep.alpha);
        assert!(s.p.iter().all(|x| x.abs() <= 2.0));
        assert_eq!(s.v, [0.0; 3]);
        assert_eq!(
            s.thrust, 9.8,
            "every episode starts at dynamics.initial_thrust"
        );
        let yaw = 2.0 * s.q[3].atan2(s.q[0]);
        assert!((-0.5..=0.5).contains(&yaw), "yaw {yaw}");
        let y = rotate_inv(s.q, sub(ep.target_p0, s.p));
        let d = norm(y);
        assert!(d > 0.4 && d < 10.0, "spawn distance {d}");
        assert!(
            norm(sub(y, [0.75, 0.0, 0.0])) < 0.1 * 6.0,
            "spawn noise is sigma_s = 0.1 m"
        );
        counts[ep.family as usize] += 1;
        let (stop, horizon) = (
            c.target.stop_duration as f32,
            c.task.episode_duration as f32,
        );
        assert!(
            ep.stop_duration == stop && ep.stop_start >= 0.0 && ep.stop_start <= horizon - stop,
            "stop {} at {}",
            ep.stop_duration,
            ep.stop_start
        );
        match ep.family {
            family::SINUSOID => {
                for i in 0..3 {
                    let a = ep.amplitude[i];
                    assert!((1.0..=30.0).contains(&a));
                    let k = 1.0 / (a * ep.frequency[i]);
                    assert!(
                        (k_range[0] - 1e-3..=k_range[1] + 1e-3).contains(&k),
                        "k {k}"
                    );
                    // f = 1 / (A k) between 1 / (31 k_max) and 1 / (1 k_min).
                    let f = ep.frequency[i];
                    assert!(f >= 1.0 / (31.0 * k_range[1]) && f <= 1e-6 + 1.0 / k_range[0]);
                    assert!((0.0..=std::f32::consts::TAU).contains(&ep.phase[i]));
                    // Peak speed per axis: 2 pi A f = 2 pi / k <= 2 pi / k_min.
                    assert!(
                        std::f32::consts::TAU * a * f <= 1e-4 + std::f32::consts::TAU / k_range[0]
                    );
                }
            }
            family::RAMP => {
                let sp = norm(ep.ramp_velocity);
                assert!((0.2 - 1e-5..=1.2 + 1e-5).contains(&sp), "ramp speed {sp}");
            }
            _ => {}
        }
    }
    // Each family appears about a third of the time, and alpha spans its range.
    assert!(counts.iter().all(|&n| n > 850 && n < 1150), "{counts:?}");
    assert!(amin < alpha[0] + 0.01 && amax > alpha[1] - 0.01);
}

#[test]
fn log_uniform_periods_draw_each_factor_of_k_alike() {
    // Per axis, the share of k below a point is its share of [ln k_min, ln k_max] under the
    // log-uniform draw, of [k_min, k_max] under the uniform one; both stay inside the range.
    let share_below = |draw: PeriodDraw, point: f32| {
        let mut c = Config::default();
        c.target.period_draw = draw;
        let sim = SimParams::from_config(&c);
        let ks: Vec<f32> = (0..4000u32)
            .flat_map(|env| {
                let ep = reset_env(&sim, env, 0).1;
                (0..3).map(move |i| 1.0 / (ep.amplitude[i] * ep.frequency[i]))
            })
            .collect();
        let [lo, hi] = c.target.period_factor.map(|x| x as f32);
        assert!(ks.iter().all(|k| (lo * 0.999..=hi * 1.001).contains(k)));
        ks.iter().filter(|&&k| k < point).count() as f64 / ks.len() as f64
    };
    let [lo, hi] = Config::default().target.period_factor;
    let log_share = (5.0 / lo).ln() / (hi / lo).ln();
    let uniform_share = (5.0 - lo) / (hi - lo);
    let got = share_below(PeriodDraw::LogUniform, 5.0);
    assert!((got - log_share).abs() < 0.02, "{got} vs {log_share}");
    let got = share_below(PeriodDraw::Uniform, 5.0);
    assert!(
        (got - uniform_share).abs() < 0.02,
        "{got} vs {uniform_share}"
    );
}

#[test]
fn non_finite_or_missized_actions_are_refused_and_change_nothing() {
    let c = Config::default();
    let mut env = CpuEnv::new(&c, 5, Some(1)).unwrap();
    let mut out = StepOut::new(5, env.sim());
    env.reset(0, &mut out).unwrap();
    let before = (env.states.clone(), env.history.clone(), out.clone());
    let mut acts = vec![0.1f32; 20];
    acts[3 * 4 + 2] = f32::NAN;
    match env.step(&acts, &mut out) {
        Err(EnvError::NonFiniteAction {
            env: 3,
            channel: 2,
            value,
        }) => assert!(value.is_nan()),
        other => panic!("expected NonFiniteAction for env 3, got {other:?}"),
    }
    acts[3 * 4 + 2] = f32::INFINITY;
    let err = env.step(&acts, &mut out).unwrap_err();
    assert!(
        err.to_string().contains("environment 3") && err.to_string().contains("inf"),
        "{err}"
    );
    assert_eq!(
        env.step(&acts[..19], &mut out),
        Err(EnvError::ActionLength {
            expected: 20,
            got: 19
        })
    );
    let mut wrong = StepOut::new(4, env.sim());
    assert!(matches!(
        env.step(&[0.0; 20], &mut wrong),
        Err(EnvError::OutputShape { .. })
    ));
    assert_eq!(
        (env.states.clone(), env.history.clone(), out.clone()),
        before
    );
}

/// `task.far_spawn_fraction` of the episodes spawn the target with `task.far_spawn_std`, the
/// rest with `task.spawn_std`, and the other draws (alpha, delay, target path) do not move.
#[test]
fn a_far_spawn_fraction_spawns_that_share_of_the_targets_far_away() {
    let mut c = Config::default();
    c.task.far_spawn_fraction = 0.25;
    c.task.far_spawn_std = 2.0;
    let mut table_i = c.clone();
    table_i.task.far_spawn_fraction = 0.0;
    let (near, far) = (SimParams::from_config(&table_i), SimParams::from_config(&c));
    let n = 4000;
    let (mut far_ones, mut far_sum) = (0, 0.0);
    for env in 0..n {
        let (s0, e0) = reset_env(&near, env, 3);
        let (s1, e1) = reset_env(&far, env, 3);
        assert_eq!(s0, s1);
        assert_eq!(
            (e0.alpha, e0.delay, e0.frequency),
            (e1.alpha, e1.delay, e1.frequency)
        );
        let offset = |s: &mavtrack::env::EnvState, e: &mavtrack::env::EpisodeParams| {
            norm(sub(sub(e.target_p0, s.p), near.set_point()))
        };
        assert!(
            offset(&s0, &e0) < 0.6,
            "Table I's spawn stays within 6 sigma_s"
        );
        if e1.target_p0 != e0.target_p0 {
            far_ones += 1;
            far_sum += offset(&s1, &e1);
        }
    }
    let share = f64::from(far_ones) / f64::from(n);
    assert!((share - 0.25).abs() < 0.03, "far spawns: {share}");
    // A 3-D normal's norm averages 1.6 sigma.
    let mean = far_sum / far_ones as f32;
    assert!(
        (mean / 2.0 - 1.6).abs() < 0.2,
        "far spawns' mean offset {mean} m"
    );
}

/// `domain.inner_fraction` of the episodes draw alpha and delay from the inner box, the rest
/// from the outer box exactly as without it; the target's draws do not move.
#[test]
fn an_inner_fraction_draws_that_share_of_the_domains_from_the_inner_box() {
    let mut c = Config::default();
    c.domain.alpha = [0.4, 1.6];
    c.domain.delay = [0.0, 0.1];
    c.domain.inner_fraction = 0.5;
    c.domain.inner_alpha = [0.6, 1.4];
    c.domain.inner_delay = [0.0, 0.05];
    let mut one_box = c.clone();
    one_box.domain.inner_fraction = 0.0;
    let (outer, mixed) = (SimParams::from_config(&one_box), SimParams::from_config(&c));
    let n = 4000;
    let mut inner = 0;
    for env in 0..n {
        let (s0, e0) = reset_env(&outer, env, 5);
        let (s1, e1) = reset_env(&mixed, env, 5);
        assert_eq!(s0, s1);
        assert_eq!(
            (e0.family, e0.frequency, e0.target_p0),
            (e1.family, e1.frequency, e1.target_p0)
        );
        if (e0.alpha, e0.delay) != (e1.alpha, e1.delay) {
            inner += 1;
            assert!((0.6..=1.4).contains(&e1.alpha), "alpha {}", e1.alpha);
            assert!((0.0..=0.05).contains(&e1.delay), "delay {}", e1.delay);
        }
    }
    let share = f64::from(inner) / f64::from(n);
    assert!((share - 0.5).abs() < 0.03, "inner-box episodes: {share}");
}
