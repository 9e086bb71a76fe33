//! Reward values at known states (eqs. 7-11), termination and truncation.

use crate::common::*;
use mavtrack::config::Config;
use mavtrack::env::observe::observe;
use mavtrack::env::reward::reward;
use mavtrack::env::{flags, BatchedEnv, CpuEnv, SimParams, StepOut};

fn sim() -> SimParams {
    SimParams::from_config(&Config::default())
}

#[test]
fn zero_error_at_rest_gives_full_tracking_reward() {
    let sim = sim();
    let s = hover_state(&sim);
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.0, 0.0);
    let o = observe(&sim, &ep, &s, [0.0; 3]);
    assert_eq!(o.e, [0.0; 3]);
    let r = reward(&sim, &o, [0.0; 4], 1);
    assert_eq!(r.r_e, 1.0);
    assert_eq!(r.r_v, 0.0);
    assert_eq!(r.r_u, 0.0);
    assert_eq!(r.reward, 1.0);
    assert_eq!(r.flags, 0);
}

#[test]
fn reward_terms_match_the_equations() {
    let sim = sim();
    let mut s = hover_state(&sim);
    // y = (0.65, -0.2, 0): e = (0.1, 0.2, 0).
    let ep = fixed_episode([0.65, -0.2, 0.0], 1.0, 0.0);
    s.v = [0.0, 0.0, 0.3]; // y' = -v (at w = 0): |y'| = 0.3
    let o = observe(&sim, &ep, &s, [0.0; 3]);
    let a = [0.6, 0.0, 0.0, -0.8]; // |u| = 1
    let r = reward(&sim, &o, a, 5);
    let r_e = (0.9f32 * 0.8 * 1.0).powf(1.0 / 3.0);
    assert!((r.r_e - r_e).abs() < 1e-6, "{} vs {r_e}", r.r_e);
    assert!((r.r_v - 0.3 / 1.3).abs() < 1e-6);
    assert!((r.r_u - 0.5).abs() < 1e-6);
    assert!((r.reward - (r_e - 0.4 * 0.3 / 1.3 - 0.4 * 0.5)).abs() < 1e-6);
    // The rotation term of y' = -w x y: spinning about z at 1 rad/s moves the target sideways.
    let o2 = observe(&sim, &ep, &hover_state(&sim), [0.0, 0.0, 1.0]);
    assert!((o2.y_dot[1] + 0.65).abs() < 1e-6, "y' = {:?}", o2.y_dot);
    // An axis error beyond 1 m clips r_e to 0.
    let far = fixed_episode([0.75, 1.5, 0.0], 1.0, 0.0);
    assert_eq!(
        reward(
            &sim,
            &observe(&sim, &far, &hover_state(&sim), [0.0; 3]),
            [0.0; 4],
            1
        )
        .r_e,
        0.0
    );
}

#[test]
fn collision_gives_minus_c_and_terminates() {
    let sim = sim();
    let ep = fixed_episode([0.3, 0.0, 0.0], 1.0, 0.0);
    let r = reward(
        &sim,
        &observe(&sim, &ep, &hover_state(&sim), [0.0; 3]),
        [0.0; 4],
        3,
    );
    assert_eq!(r.reward, -10.0);
    assert_eq!(r.flags, flags::TERMINATED | flags::COLLISION);
}

#[test]
fn losing_the_target_terminates_by_default_and_truncates_when_configured() {
    let mut sim = sim();
    let ep = fixed_episode([sim.lost_distance + 0.5, 0.0, 0.0], 1.0, 0.0);
    let obs = observe(&sim, &ep, &hover_state(&sim), [0.0; 3]);
    // Default (authors' rule): terminal with -lost_penalty.
    let r = reward(&sim, &obs, [0.0; 4], 3);
    assert_eq!(r.reward, -10.0);
    assert_eq!(r.flags, flags::TERMINATED | flags::LOST);
    // Off: a truncation with the shaped reward (r_e = 0 this far out).
    sim.lost_terminal = 0;
    let r = reward(&sim, &obs, [0.0; 4], 3);
    assert_eq!(r.flags, flags::TRUNCATED | flags::LOST);
    assert_eq!(r.reward, r.r_e - 0.4 * r.r_v - 0.4 * r.r_u);
    assert!(r.reward > -1.0);
}

#[test]
fn time_limit_is_a_truncation_not_a_termination() {
    let c = easy_config();
    let mut env = CpuEnv::new(&c, 3, Some(1)).unwrap();
    let mut out = StepOut::new(3, env.sim());
    env.reset(7, &mut out).unwrap();
    let zeros = vec![0.0; 12];
    let n = c.max_episode_steps();
    assert_eq!(n, 400, "20 s at 50 ms");
    for k in 1..=n {
        env.step(&zeros, &mut out).unwrap();
        for inf in &out.info {
            if k < n {
                assert!(!inf.done(), "ended early at step {k}");
                assert_eq!(
                    inf.reward, 1.0,
                    "hovering at the set point earns full reward"
                );
            } else {
                assert!(inf.truncated(), "the last step must truncate");
                assert!(!inf.terminated(), "the time limit is not terminal");
                assert_eq!(inf.ep_len, n);
                assert!((inf.ep_return - n as f32).abs() < 1e-2);
                assert!(inf.ep_mean_err < 1e-6);
            }
        }
    }
    // Auto-reset: the next episode started in the same step.
    assert!(env.states.iter().all(|s| s.step == 0 && s.episode == 1));
}

#[test]
fn collision_on_the_last_step_is_a_termination_only() {
    let mut sim = sim();
    sim.max_steps = 1;
    let ep = fixed_episode([0.3, 0.0, 0.0], 1.0, 0.0);
    let r = reward(
        &sim,
        &observe(&sim, &ep, &hover_state(&sim), [0.0; 3]),
        [0.0; 4],
        1,
    );
    assert_eq!(r.flags & flags::TRUNCATED, 0);
    assert_ne!(r.flags & flags::TERMINATED, 0);
}
