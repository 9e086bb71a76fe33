//! Observation history (eq. 6), the optional command state after it, critic observation
//! (eq. 9), noise, and the final observation reported across an auto-reset.

use crate::common::*;
use mavtrack::config::Config;
use mavtrack::env::kernel::key;
use mavtrack::env::observe::{noisy_error, observe};
use mavtrack::env::{BatchedEnv, CpuEnv, StepOut};

#[test]
fn history_is_oldest_first_and_filled_at_reset() {
    let mut c = Config::default();
    c.task.observe_command = false; // eq. 6 alone: the observation is the history

    let mut env = CpuEnv::new(&c, 4, Some(1)).unwrap();
    let mut out = StepOut::new(4, env.sim());
    env.reset(3, &mut out).unwrap();
    let h = 15;
    for i in 0..4 {
        let o = out.actor(i);
        assert_eq!(o.len(), 3 * h);
        for j in 1..h {
            assert_eq!(
                &o[3 * j..3 * j + 3],
                &o[0..3],
                "reset fills every slot with the first observation"
            );
        }
    }
    let mut prev = out.actor_obs.clone();
    let acts = wobble_actions(5, 0.2);
    for (k, a) in acts.iter().enumerate() {
        let batch: Vec<f32> = (0..4).flat_map(|_| *a).collect();
        env.step(&batch, &mut out).unwrap();
        for i in 0..4 {
            if out.info[i].done() {
                continue;
            }
            let o = out.actor(i);
            // Shifted by one entry: the old entries 1..H are now 0..H-1.
            assert_eq!(&o[..3 * (h - 1)], &prev[i * 3 * h + 3..(i + 1) * 3 * h]);
            // The newest entry is this step's noisy error.
            let s = &env.states[i];
            let sim = *env.sim();
            let w = [a[0] * 4.0, a[1] * 4.0, a[2] * 4.0];
            let e = observe(&sim, &env.episodes[i], s, w).e;
            let want = noisy_error(&sim, key(&sim, i as u32, s.episode, (k + 1) as u32), e);
            assert_eq!(&o[3 * (h - 1)..], &want);
            // The critic gets the noise-free error.
            assert_eq!(&out.critic(i)[..3], &e);
        }
        prev = out.actor_obs.clone();
    }
}

#[test]
fn observed_command_state_is_the_thrust_and_the_last_applied_action() {
    let mut base = Config::default();
    base.domain.delay = [0.0, 0.0];
    // The paper's layout, to compare the history part against.
    base.task.observe_command = false;
    // lambda = a lambda_max: the applied command is the clamped action (a relative mapping
    // observes its own lambda / lambda_max; tests/integration/dynamics.rs checks the mappings).
    base.task.thrust_rate_mapping = mavtrack::config::ThrustRateMapping::Absolute;
    let mut c = base.clone();
    c.task.observe_command = true;
    c.task.observe_attitude = false; // the command state right after the history (its own test)
    c.task.observe_filter = false;
    c.task.thrust_washout = 0.0; // the absolute thrust (the washout has its own test)
    let n = 3;
    let mut env = CpuEnv::new(&c, n, Some(1)).unwrap();
    let sim = *env.sim();
    assert_eq!(sim.actor_obs_dim(), 45 + 5);
    let mut out = StepOut::new(n, &sim);
    env.reset(3, &mut out).unwrap();
    let mut plain = CpuEnv::new(&base, n, Some(1)).unwrap();
    let mut out_plain = StepOut::new(n, plain.sim());
    plain.reset(3, &mut out_plain).unwrap();
    for i in 0..n {
        // At reset: the history of the plain layout, 9.8 N = hover at m0 (0), no command yet.
        assert_eq!(&out.actor(i)[..45], out_plain.actor(i));
        assert_eq!(&out.actor(i)[45..], &[0.0; 5]);
    }
    // Out-of-range actions are clamped before they act, and the observation says what acted.
    let acts = [
        0.5f32, -0.25, 1.0, 0.8, -2.0, 0.0, 0.1, -0.6, 0.0, 0.3, 0.0, 3.0,
    ];
    for k in 0..4 {
        env.step(&acts, &mut out).unwrap();
        plain.step(&acts, &mut out_plain).unwrap();
        for i in 0..n {
            assert!(!out.info[i].done());
            let o = out.actor(i);
            assert_eq!(
                &o[..45],
                out_plain.actor(i),
                "the history does not depend on the layout"
            );
            let applied: Vec<f32> = acts[4 * i..4 * i + 4]
                .iter()
                .map(|a| a.clamp(-1.0, 1.0))
                .collect();
            for j in 0..4 {
                assert!(
                    (o[46 + j] - applied[j]).abs() < 1e-6,
                    "step {k} env {i}: u[{j}] {} vs {}",
                    o[46 + j],
                    applied[j]
                );
            }
            let f = env.states[i].thrust;
            assert_eq!(o[45], f / 9.8 - 1.0);
            assert_eq!(f, plain.states[i].thrust);
        }
    }
    // Env 1 commands -0.6 of 20 N/s: after 4 steps of 50 ms the thrust is 2.4 N lower.
    assert!(
        (env.states[1].thrust - (9.8 - 2.4)).abs() < 1e-4,
        "{}",
        env.states[1].thrust
    );
}

/// With `task.thrust_washout = tau` the thrust feature is `(f - f_lp) / (m0 g)`: zero at the
/// start, and once the thrust stops changing it decays by exp(-t_s / tau) per step, to zero
/// whatever the thrust settled at (the mass-dependent hover no longer shows).
#[test]
fn washed_out_thrust_decays_to_zero_at_any_constant_thrust() {
    let mut c = Config::default();
    c.domain.delay = [0.0, 0.0];
    c.domain.alpha = [0.6, 1.4]; // Table I's masses: the 30 steps below end no episode
    c.task.thrust_washout = 2.0;
    c.task.observe_attitude = false; // the thrust right after the history
    c.task.observe_filter = false;
    c.task.thrust_rate_mapping = mavtrack::config::ThrustRateMapping::Absolute; // the ramps' N/s below
    let n = 2;
    let mut env = CpuEnv::new(&c, n, Some(1)).unwrap();
    let sim = *env.sim();
    let decay = (-0.05f32 / 2.0).exp();
    assert!((1.0 - sim.thrust_washout_gain - decay).abs() < 1e-6);
    let mut out = StepOut::new(n, &sim);
    env.reset(3, &mut out).unwrap();
    assert!(
        (0..n).all(|i| out.actor(i)[45] == 0.0),
        "the filter starts at the start thrust"
    );
    // Env 0 lowers the thrust at 4 N/s, env 1 raises it at 4 N/s, for 6 steps; then both hold.
    let ramp = [0.0, 0.0, 0.0, -0.2, 0.0, 0.0, 0.0, 0.2];
    let hold = [0.0f32; 8];
    let mut f_lp = [9.8f32; 2];
    let mut prev = [0.0f32; 2];
    for k in 0..30 {
        env.step(if k < 6 { &ramp } else { &hold }, &mut out)
            .unwrap();
        for i in 0..n {
            assert!(
                !out.info[i].done(),
                "step {k} env {i}: the episode must go on"
            );
            let f = env.states[i].thrust;
            f_lp[i] += sim.thrust_washout_gain * (f - f_lp[i]);
            let x = out.actor(i)[45];
            assert!(
                (x - (f - f_lp[i]) / 9.8).abs() < 1e-6,
                "step {k} env {i}: {x}"
            );
            if k >= 7 {
                assert!(
                    (x - decay * prev[i]).abs() < 1e-5 * (1.0 + prev[i].abs()),
                    "step {k} env {i}: {x} after {}",
                    prev[i]
                );
            }
            prev[i] = x;
        }
    }
    assert!(
        (env.states[0].thrust - 8.6).abs() < 1e-3 && (env.states[1].thrust - 11.0).abs() < 1e-3
    );
    // 24 steps of hold after the 1.2 N ramp: at most exp(-24 t_s / tau) of it (less, as the
    // filter moved during the ramp).
    assert!(
        prev[0] < 0.0 && prev[1] > 0.0 && prev.iter().all(|x| x.abs() < decay.powi(24) * 1.2 / 9.8),
        "{prev:?}"
    );
}

#[test]
fn measurement_noise_has_the_configured_std() {
    let c = Config::default();
    let sim = mavtrack::env::SimParams::from_config(&c);
    let n = 20_000;
    let (mut s1, mut s2) = (0.0f64, 0.0f64);
    for k in 0..n {
        let x = noisy_error(&sim, key(&sim, k % 97, k / 97, k), [0.0; 3]);
        for v in x {
            s1 += v as f64;
            s2 += (v as f64) * (v as f64);
        }
    }
    let m = s1 / (3 * n) as f64;
    let sd = (s2 / (3 * n) as f64 - m * m).sqrt();
    assert!(m.abs() < 1e-4, "mean {m}");
    assert!((sd - 0.003).abs() < 0.003 * 0.03, "std {sd}");
}

#[test]
fn final_observation_is_reported_separately_across_auto_reset() {
    let mut c = easy_config();
    c.task.episode_duration = 0.5; // 10 steps
    c.task.noise_std = 0.003;
    c.task.observe_command = false; // eq. 6 alone: the observation is the history
    let mut env = CpuEnv::new(&c, 2, Some(1)).unwrap();
    let mut out = StepOut::new(2, env.sim());
    env.reset(1, &mut out).unwrap();
    let acts = vec![0.3, 0.0, 0.0, 0.1, 0.3, 0.0, 0.0, 0.1];
    for k in 1..=10 {
        env.step(&acts, &mut out).unwrap();
        if k < 10 {
            assert_eq!(out.final_actor_obs, out.actor_obs);
            assert_eq!(out.final_critic_obs, out.critic_obs);
        }
    }
    assert!(out.info.iter().all(|i| i.truncated()));
    assert_ne!(out.final_actor_obs, out.actor_obs);
    // The post-reset observation is a freshly filled history at hover; the final one is not.
    for i in 0..2 {
        let o = out.actor(i);
        assert!((1..15).all(|j| o[3 * j..3 * j + 3] == o[0..3]));
        let f = &out.final_actor_obs[i * 45..(i + 1) * 45];
        assert!((1..15).any(|j| f[3 * j..3 * j + 3] != f[0..3]));
        // Critic: the rotated tracker had a velocity; the fresh one is at rest.
        assert_ne!(&out.final_critic_obs[i * 9 + 3..i * 9 + 6], &[0.0; 3]);
        assert_eq!(&out.critic(i)[3..6], &[0.0; 3]);
    }
}

/// With `task.error_clip = r` every history entry is the unclipped run's entry, scaled down to
/// norm r where it is longer (direction kept); the states and the critic's errors are the
/// unclipped run's, since the clip is the actor's sensor alone.
#[test]
fn error_readings_longer_than_the_clip_are_scaled_to_it_direction_kept() {
    let mut c = Config::default();
    c.task.observe_command = false; // the observation is the history alone
    c.task.far_spawn_fraction = 1.0;
    c.task.far_spawn_std = 3.0; // targets from ~0.5 to ~8 m away: both sides of the clip
    let mut clipped = c.clone();
    clipped.task.error_clip = 2.0;
    let n = 32;
    let mut plain_env = CpuEnv::new(&c, n, Some(1)).unwrap();
    let mut clip_env = CpuEnv::new(&clipped, n, Some(1)).unwrap();
    let (mut po, mut co) = (
        StepOut::new(n, plain_env.sim()),
        StepOut::new(n, clip_env.sim()),
    );
    plain_env.reset(5, &mut po).unwrap();
    clip_env.reset(5, &mut co).unwrap();
    let (mut longer, mut shorter) = compare_clipped(&po, &co, 2.0);
    for a in wobble_actions(20, 0.2) {
        let batch: Vec<f32> = (0..n).flat_map(|_| a).collect();
        plain_env.step(&batch, &mut po).unwrap();
        clip_env.step(&batch, &mut co).unwrap();
        assert_eq!(clip_env.states, plain_env.states);
        assert_eq!(co.critic_obs, po.critic_obs);
        let (l, s) = compare_clipped(&po, &co, 2.0);
        (longer, shorter) = (longer + l, shorter + s);
    }
    assert!(longer > 0 && shorter > 0, "{longer} clipped, {shorter} not");
}

/// Check every entry of the clipped observations `co` against the unclipped `po` at clip `r`;
/// how many were longer than `r` and how many not.
fn compare_clipped(po: &StepOut, co: &StepOut, r: f32) -> (usize, usize) {
    let (mut longer, mut shorter) = (0, 0);
    for (p, q) in po.actor_obs.chunks(3).zip(co.actor_obs.chunks(3)) {
        let len = p.iter().map(|x| x * x).sum::<f32>().sqrt();
        if len > r {
            longer += 1;
            for j in 0..3 {
                assert!(
                    (q[j] - p[j] * r / len).abs() <= 1e-6 * len,
                    "{q:?} vs {p:?}"
                );
            }
        } else {
            shorter += 1;
            assert_eq!(p, q);
        }
    }
    (longer, shorter)
}

#[test]
fn observed_attitude_is_the_up_axis_in_the_body_frame_before_the_command_state() {
    let mut base = Config::default();
    base.domain.delay = [0.0, 0.0];
    base.task.observe_attitude = false;
    base.task.observe_filter = false; // the attitude right before the command state
    let mut c = base.clone();
    c.task.observe_attitude = true;
    let n = 4;
    let mut env = CpuEnv::new(&c, n, Some(1)).unwrap();
    let sim = *env.sim();
    assert_eq!(sim.actor_obs_dim(), 45 + 3 + 5);
    assert_eq!(sim.command_obs_dim(), 3 + 5);
    let mut out = StepOut::new(n, &sim);
    env.reset(5, &mut out).unwrap();
    let mut plain = CpuEnv::new(&base, n, Some(1)).unwrap();
    let mut out_plain = StepOut::new(n, plain.sim());
    plain.reset(5, &mut out_plain).unwrap();
    let mut rng = mavtrack::rng::CounterRng::new(5, 6);
    let mut tilted = 0;
    for k in 0..20 {
        for i in 0..n {
            let (o, p) = (out.actor(i), out_plain.actor(i));
            assert_eq!(&o[..45], &p[..45], "step {k} env {i}: the history");
            assert_eq!(&o[48..], &p[45..], "step {k} env {i}: the command state");
            let up = mavtrack::math::rotate_inv(env.states[i].q, [0.0, 0.0, 1.0]);
            assert_eq!(&o[45..48], &up, "step {k} env {i}: R^T e3");
            let norm = up.iter().map(|x| x * x).sum::<f32>().sqrt();
            assert!((norm - 1.0).abs() < 1e-5, "a unit vector: {norm}");
            if k == 0 {
                // The start is level (initial yaw 0 by default): up is the body z axis.
                assert!((up[2] - 1.0).abs() < 1e-6 && up[0].abs() < 1e-6, "{up:?}");
            } else if up[2] < 0.999 {
                tilted += 1;
            }
        }
        let mut acts = vec![0.0f32; 4 * n];
        for a in acts.iter_mut() {
            *a = 2.0 * rng.uniform() - 1.0;
        }
        env.step(&acts, &mut out).unwrap();
        plain.step(&acts, &mut out_plain).unwrap();
    }
    assert!(
        tilted > 0,
        "random body rates tilt the tracker, and the reading follows"
    );
}
