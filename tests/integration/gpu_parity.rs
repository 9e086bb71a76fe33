//! The WGSL kernel against the CPU reference, on whatever adapter wgpu finds (lavapipe in
//! CI). With `CI` set, a missing adapter fails the tests instead of skipping them.
//!
//! Tolerance: the kernels run the same f32 operations in the same order, but the GPU compiler
//! may fuse multiply-adds and its transcendentals (sin, cos, log, pow) are not bit-exact, so
//! floats are compared relative to their magnitude: |a - b| <= TOL * max(1, |a|, |b|) with
//! TOL = 2e-5 after one step (a few f32 ulps of the largest term). Integer fields (episode,
//! step, family, flags) must agree exactly except where a value lies within tolerance of a
//! threshold; such cases are counted and reported.

use crate::common::*;
use mavtrack::config::Config;
use mavtrack::env::{flags, BatchedEnv, CpuEnv, EnvState, EpisodeParams, SimParams, StepOut};
use mavtrack::gpu::{GpuContext, GpuEnv};
use mavtrack::rng::CounterRng;

const TOL: f32 = 2e-5;

fn context() -> Option<GpuContext> {
    gpu_context("GPU parity")
}

/// Worst |a - b| / max(1, |a|, |b|) over two slices.
fn worst_rel(a: &[f32], b: &[f32]) -> (f32, usize) {
    assert_eq!(a.len(), b.len());
    let mut worst = (0.0f32, 0usize);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let r = (x - y).abs() / 1f32.max(x.abs()).max(y.abs());
        if r > worst.0 || r.is_nan() {
            worst = (r, i);
        }
    }
    worst
}

/// Every `f32` of every record, found from the shared field table (`mavtrack::wgsl`): a new
/// float field of a shared struct is compared without an edit here.
fn floats<T: mavtrack::wgsl::WgslStruct + bytemuck::Pod>(xs: &[T]) -> Vec<f32> {
    floats_except(xs, &[])
}

/// [`floats`] without the fields named in `skip`.
fn floats_except<T: mavtrack::wgsl::WgslStruct + bytemuck::Pod>(
    xs: &[T],
    skip: &[&str],
) -> Vec<f32> {
    let fields = T::fields();
    let mut out = Vec::new();
    for x in xs {
        let bytes = bytemuck::bytes_of(x);
        for (name, ty, off) in &fields {
            if skip.contains(name) {
                continue;
            }
            let n = match ty.as_str() {
                "f32" => 1,
                t if t.starts_with("array<f32, ") => {
                    t["array<f32, ".len()..t.len() - 1].parse().unwrap()
                }
                _ => 0,
            };
            for k in 0..n {
                let at = off + 4 * k;
                out.push(f32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()));
            }
        }
    }
    out
}

/// How far a difference of `tol` relative in the state moves the filter's estimates of one
/// environment: the innovation `z - d-` (two values of the order of the relative distance
/// |d|) enters the velocity estimate times L_v and the acceleration estimate times L_b, so
/// those may differ by `tol (max(1, |x|) + L max(1, |d|))`, L the largest gain the filter
/// uses (`gains`, from [`largest_gains`]). `d` bounds |d| (|y| <= |y_r| + |e|).
fn filter_allowed(gains: [f32; 3], x: f32, d: f32, tol: f32, acceleration: bool) -> f32 {
    let gain = if acceleration { gains[2] } else { gains[1] };
    tol * (x.abs().max(1.0) + gain * d.max(1.0))
}

/// The filter's largest gains: the steady-state ones, or with a prior the largest of the
/// time-varying gains over an episode from the prior on.
fn largest_gains(sim: &SimParams) -> [f32; 3] {
    let mut largest = [sim.filter_gain_d, sim.filter_gain_v, sim.filter_gain_b];
    if sim.filter_prior_v > 0.0 {
        let mut p = mavtrack::env::filter::prior_covariance(sim);
        for _ in 0..sim.max_steps {
            let (l, next) = mavtrack::env::filter::covariance_step(sim, p);
            largest.iter_mut().zip(l).for_each(|(m, g)| *m = m.max(g));
            p = next;
        }
    }
    largest
}

/// `a` and `b` (actor observations, `dim` values per environment, `critic` the matching
/// critic observations) agree within `tol` relative, the filter's entries within
/// [`filter_allowed`]; returns the worst ratio of a difference to its allowance.
fn worst_actor(sim: &SimParams, a: &[f32], b: &[f32], critic: &[f32], tol: f32) -> (f32, usize) {
    let dim = sim.actor_obs_dim();
    let start = sim.history_dim() + 3; // after the attitude
    let rates = if sim.observe_filter != 0 {
        start..start + mavtrack::env::filter::FILTER_OBS_DIM
    } else {
        0..0
    };
    let y_r = sim.set_point();
    let gains = largest_gains(sim);
    let mut worst = (0.0f32, 0usize);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let (env, k) = (i / dim, i % dim);
        let allowed = if rates.contains(&k) {
            let e = &critic[env * mavtrack::env::CRITIC_OBS_DIM..][..3];
            let d = (0..3).map(|j| (y_r[j] - e[j]).powi(2)).sum::<f32>().sqrt();
            filter_allowed(gains, x.abs().max(y.abs()), d, tol, k >= rates.start + 3)
        } else {
            tol * 1f32.max(x.abs()).max(y.abs())
        };
        let r = (x - y).abs() / allowed;
        if r > worst.0 || r.is_nan() {
            worst = (r, i);
        }
    }
    worst
}

/// CPU and GPU outputs of one step agree within `tol` (the filter's estimates within
/// [`filter_allowed`]), the reward relative to its conditioning under the reward exponent beta.
fn check_out(cpu: &StepOut, gpu: &StepOut, sim: &SimParams, tol: f32, what: &str) {
    let beta = sim.beta;
    for (name, a, b, critic) in [
        ("actor_obs", &cpu.actor_obs, &gpu.actor_obs, &cpu.critic_obs),
        (
            "final_actor_obs",
            &cpu.final_actor_obs,
            &gpu.final_actor_obs,
            &cpu.final_critic_obs,
        ),
    ] {
        let (r, i) = worst_actor(sim, a, b, critic, tol);
        eprintln!("{what}: {name} worst difference {r:.2} of its allowance");
        assert!(
            r <= 1.0,
            "{what}: {name}[{i}] cpu {} vs gpu {} ({r} of the allowance)",
            a[i],
            b[i]
        );
    }
    for (name, a, b) in [
        ("critic_obs", &cpu.critic_obs, &gpu.critic_obs),
        (
            "final_critic_obs",
            &cpu.final_critic_obs,
            &gpu.final_critic_obs,
        ),
    ] {
        let (r, i) = worst_rel(a, b);
        eprintln!("{what}: {name} worst relative difference {r:.2e}");
        assert!(
            r <= tol,
            "{what}: {name}[{i}] cpu {} vs gpu {} (rel {r:e})",
            a[i],
            b[i]
        );
    }
    // The reward, relative to its conditioning: r_e = (r_x r_y r_z)^beta with r_i = 1 - |e_i|
    // amplifies an error in e_i by beta r_e / r_i, so near |e_i| = 1 an f32 difference in the
    // state within `tol` moves it by more than `tol`. The worst ratio to the allowed difference:
    let mut worst = (-1.0f32, 0usize, 0.0f32);
    for (i, (c, g)) in cpu.info.iter().zip(&gpu.info).enumerate() {
        let e = &cpu.critic_obs[i * mavtrack::env::CRITIC_OBS_DIM..][..3];
        let amplification: f32 = e
            .iter()
            .map(|x| x.abs().max(1.0) / (1.0 - x.abs()).max(1e-6))
            .sum();
        let allowed = tol * c.reward.abs().max(1.0) * (1.0 + beta * c.r_e * amplification);
        let ratio = (c.reward - g.reward).abs() / allowed;
        if ratio > worst.0 || ratio.is_nan() {
            worst = (ratio, i, allowed);
        }
    }
    let (ratio, i, allowed) = worst;
    eprintln!("{what}: reward worst difference {ratio:.2} of its allowed {allowed:.1e}");
    assert!(
        ratio <= 1.0,
        "{what}: reward[{i}] {} vs {} (allowed {allowed:e})",
        cpu.info[i].reward,
        gpu.info[i].reward
    );
}

/// The filter's estimates `[d, d', b]` of two batches agree: `d` within `tol` relative, `d'`
/// and `b` within [`filter_allowed`] of their axis's `d`.
fn check_filter_states(sim: &SimParams, cpu: &[EnvState], gpu: &[EnvState], tol: f32) {
    let gains = largest_gains(sim);
    let mut worst = 0.0f32;
    for (k, (c, g)) in cpu.iter().zip(gpu).enumerate() {
        for axis in 0..3 {
            let d = c.kf[3 * axis].abs().max(g.kf[3 * axis].abs());
            for j in 0..3 {
                let (x, y) = (c.kf[3 * axis + j], g.kf[3 * axis + j]);
                let allowed = match j {
                    0 => tol * d.max(1.0),
                    _ => filter_allowed(gains, x.abs().max(y.abs()), d, tol, j == 2),
                };
                let r = (x - y).abs() / allowed;
                assert!(
                    r <= 1.0,
                    "env {k}: kf[{}] cpu {x} vs gpu {y} ({r} of the allowance)",
                    3 * axis + j
                );
                worst = worst.max(r);
            }
        }
    }
    eprintln!("filter states: worst difference {worst:.2} of its allowance");
}

fn random_actions(rng: &mut CounterRng, n: usize) -> Vec<f32> {
    let mut a = vec![0.0f32; n * 4];
    rng.fill_uniform(&mut a);
    a.iter_mut().for_each(|x| *x = 2.0 * *x - 1.0);
    a
}

#[test]
fn same_seed_gives_the_same_reset_draws() {
    let mut c = Config::default();
    c.target.weights.fixed = 1.0;
    c.target.weights.ramp = 1.0;
    c.task.initial_yaw = [-3.0, 3.0];
    same_reset_draws(&c);
}

/// The filter starts from the first reading at a reset.
#[test]
fn same_reset_draws_with_the_filter_observed() {
    let mut c = Config::default();
    c.task.observe_filter = true;
    c.task.initial_yaw = [-3.0, 3.0];
    same_reset_draws(&c);
}

#[test]
fn same_reset_draws_with_log_uniform_periods() {
    let mut c = Config::default();
    c.target.period_draw = mavtrack::config::PeriodDraw::LogUniform;
    same_reset_draws(&c);
}

#[test]
fn same_reset_draws_with_a_far_spawn_for_some_episodes() {
    let mut c = Config::default();
    c.task.far_spawn_fraction = 0.5;
    c.task.far_spawn_std = 1.5;
    same_reset_draws(&c);
}

#[test]
fn same_reset_draws_with_an_inner_box_for_some_episodes() {
    let mut c = Config::default();
    c.domain.inner_fraction = 0.5;
    c.domain.inner_alpha = [0.9, 1.1];
    c.domain.inner_delay = [0.01, 0.02];
    same_reset_draws(&c);
    c.dynamics.model = mavtrack::config::ModelVariant::Authors;
    c.domain.inner_delay = [0.0, 0.05];
    same_reset_draws(&c);
}

fn same_reset_draws(c: &Config) {
    let Some(ctx) = context() else { return };
    let n = 4096;
    let mut gpu = GpuEnv::new(ctx, c, n, 1).unwrap();
    let mut cpu = CpuEnv::new(c, n, None).unwrap();
    let (mut og, mut oc) = (StepOut::new(n, gpu.sim()), StepOut::new(n, cpu.sim()));
    gpu.reset(11, &mut og).unwrap();
    cpu.reset(11, &mut oc).unwrap();
    check_out(&oc, &og, cpu.sim(), TOL, "reset");
    let (sg, eg, hg) = gpu.read_state().unwrap();
    let fam_mismatch = eg
        .iter()
        .zip(&cpu.episodes)
        .filter(|(a, b)| a.family != b.family)
        .count();
    assert_eq!(fam_mismatch, 0, "trajectory families must agree");
    let (r, i) = worst_rel(&floats(&cpu.episodes), &floats(&eg));
    eprintln!("reset: episode parameters worst relative difference {r:.2e}");
    assert!(r <= TOL, "episode float {i}");
    let (r, _) = worst_rel(&floats(&cpu.states), &floats(&sg));
    assert!(r <= TOL, "reset states differ by {r}");
    let (r, _) = worst_rel(&cpu.history, &hg);
    assert!(r <= TOL, "reset noise differs by {r}");
    // The noise itself (history minus noise-free error) agrees: same noise sequence.
    assert!(sg
        .iter()
        .zip(&cpu.states)
        .all(|(a, b)| a.episode == b.episode && a.step == b.step && a.hist_head == b.hist_head));
}

#[test]
fn one_step_from_identical_states_agrees() {
    one_step_agrees(&Config::default());
}

#[test]
fn one_step_agrees_with_lost_as_a_truncation() {
    let mut c = Config::default();
    c.task.lost_terminal = false;
    one_step_agrees(&c);
}

#[test]
fn one_step_agrees_with_the_papers_observation_layout() {
    let mut c = Config::default();
    c.task.observe_command = false;
    one_step_agrees(&c);
}

/// The default observes the attitude (`one_step_from_identical_states_agrees`); here without.
#[test]
fn one_step_agrees_without_the_attitude_observed() {
    let mut c = Config::default();
    assert!(c.task.observe_attitude, "the default reads it");
    (c.task.observe_attitude, c.task.observe_filter) = (false, false);
    one_step_agrees(&c);
}

/// The default observes the filter's estimates (`one_step_from_identical_states_agrees`, with
/// its state compared by `check_filter_states`); here without.
#[test]
fn one_step_agrees_without_the_filter_observed() {
    let mut c = Config::default();
    assert!(c.task.observe_filter, "the default reads it");
    c.task.observe_filter = false;
    one_step_agrees(&c);
}

/// The time-varying filter (`task.filter_prior`): its covariance and gains in the state.
#[test]
fn one_step_agrees_with_the_filters_prior() {
    let mut c = Config::default();
    (c.task.observe_filter, c.task.filter_prior) = (true, [0.5, 10.0]);
    one_step_agrees(&c);
}

#[test]
fn one_step_agrees_with_the_absolute_thrust_observed() {
    let mut c = Config::default();
    assert!(
        c.task.thrust_washout > 0.0,
        "the default washes the thrust out"
    );
    c.task.thrust_washout = 0.0;
    one_step_agrees(&c);
}

/// The default mapping ("relative_above_hover") is `one_step_from_identical_states_agrees`'s.
#[test]
fn one_step_agrees_with_the_papers_absolute_thrust_rate() {
    let mut c = Config::default();
    c.task.thrust_rate_mapping = mavtrack::config::ThrustRateMapping::Absolute;
    one_step_agrees(&c);
}

#[test]
fn one_step_agrees_with_the_error_readings_clipped() {
    let mut c = Config::default();
    c.task.error_clip = 0.5; // below many of the random-action errors
    one_step_agrees(&c);
}

fn one_step_agrees(c: &Config) {
    let Some(ctx) = context() else { return };
    let n = 2048;
    let mut cpu = CpuEnv::new(c, n, None).unwrap();
    let mut oc = StepOut::new(n, cpu.sim());
    cpu.reset(3, &mut oc).unwrap();
    let mut rng = CounterRng::new(3, 3);
    let mut gpu = GpuEnv::new(ctx, c, n, 1).unwrap();
    let mut og = StepOut::new(n, gpu.sim());
    gpu.reset(3, &mut og).unwrap(); // same seed as the CPU batch
    let (mut worst, mut lost) = (0.0f32, 0usize);
    // Many random states: snapshot after 0, 7, 30, 120 random steps, then one step each.
    let mut taken = 0;
    for target in [0usize, 7, 30, 120] {
        while taken < target {
            cpu.step(&random_actions(&mut rng, n), &mut oc).unwrap();
            taken += 1;
        }
        gpu.write_state(&cpu.states, &cpu.episodes, &cpu.history)
            .unwrap();
        let a = random_actions(&mut rng, n);
        let mut cpu2 = CpuEnv::new(c, n, None).unwrap();
        cpu2.reset(3, &mut StepOut::new(n, cpu2.sim())).unwrap();
        cpu2.states = cpu.states.clone();
        cpu2.episodes = cpu.episodes.clone();
        cpu2.history = cpu.history.clone();
        let mut oc2 = StepOut::new(n, cpu2.sim());
        cpu2.step(&a, &mut oc2).unwrap();
        gpu.step(&a, &mut og).unwrap();
        let mut near = 0;
        let lost_flag = if c.task.lost_terminal {
            flags::TERMINATED
        } else {
            flags::TRUNCATED
        };
        lost += oc2
            .info
            .iter()
            .filter(|inf| inf.flags & flags::LOST != 0 && inf.flags & lost_flag != 0)
            .count();
        for i in 0..n {
            let (fc, fg) = (oc2.info[i].flags, og.info[i].flags);
            if fc != fg {
                let d = oc2.info[i].dist;
                let sim = cpu2.sim();
                let near_threshold = (d - sim.min_distance).abs() <= TOL * 10.0
                    || (d - sim.lost_distance).abs() <= TOL * 10.0;
                assert!(near_threshold, "env {i}: flags {fc} vs {fg} at |y| = {d}");
                near += 1;
            }
        }
        eprintln!("after {target} steps: {near} flag disagreements at thresholds");
        let (sg, _, hg) = gpu.read_state().unwrap();
        // The return adds this step's reward, whose difference `check_out` bounds by the
        // reward's conditioning; every other state float within TOL.
        let (r, i) = worst_rel(
            &floats_except(&cpu2.states, &["ep_return", "kf"]),
            &floats_except(&sg, &["ep_return", "kf"]),
        );
        assert!(r <= TOL, "state float {i} (ep_return, kf skipped): rel {r}");
        check_filter_states(cpu2.sim(), &cpu2.states, &sg, TOL);
        for (k, (c, g)) in cpu2.states.iter().zip(&sg).enumerate() {
            let step_diff = (oc2.info[k].reward - og.info[k].reward).abs();
            let diff = (c.ep_return - g.ep_return).abs();
            assert!(
                diff <= step_diff + TOL * c.ep_return.abs().max(1.0),
                "env {k}: return {} vs {}, this step's rewards differ by {step_diff}",
                c.ep_return,
                g.ep_return
            );
        }
        let (rh, _) = worst_rel(&cpu2.history, &hg);
        assert!(rh <= TOL);
        check_out(&oc2, &og, cpu2.sim(), TOL, &format!("step after {target}"));
        worst = worst.max(r);
    }
    assert!(
        lost > 0,
        "no step lost the target: the lost rule went untested"
    );
    eprintln!("one step: worst state relative difference {worst:.2e}, {lost} lost-target steps");
}

#[test]
fn whole_episodes_under_a_fixed_action_sequence_stay_close() {
    let Some(ctx) = context() else { return };
    let mut c = Config::default();
    c.target.stop_probability = 0.5;
    let n = 256;
    let mut cpu = CpuEnv::new(&c, n, None).unwrap();
    let mut gpu = GpuEnv::new(ctx, &c, n, 1).unwrap();
    let (mut oc, mut og) = (StepOut::new(n, cpu.sim()), StepOut::new(n, gpu.sim()));
    cpu.reset(5, &mut oc).unwrap();
    gpu.reset(5, &mut og).unwrap();
    let seq = wobble_actions(800, 0.05);
    let (mut reward_mismatch, mut flag_mismatch, mut worst_reward) = (0usize, 0usize, 0.0f32);
    for (k, a) in seq.iter().enumerate() {
        let batch: Vec<f32> = (0..n).flat_map(|_| *a).collect();
        cpu.step(&batch, &mut oc).unwrap();
        gpu.step(&batch, &mut og).unwrap();
        for i in 0..n {
            let (ic, ig) = (oc.info[i], og.info[i]);
            let rel = (ic.reward - ig.reward).abs() / 1f32.max(ic.reward.abs());
            worst_reward = worst_reward.max(rel);
            if ic.flags != ig.flags {
                flag_mismatch += 1;
                let near = (ic.dist - 0.4).abs() < 1e-3 || (ic.dist - 10.0).abs() < 1e-3;
                assert!(
                    near,
                    "step {k} env {i}: flags {} vs {} at |y| = {} / {}",
                    ic.flags, ig.flags, ic.dist, ig.dist
                );
            }
            if rel > 1e-3 {
                reward_mismatch += 1;
            }
        }
    }
    let (sg, _, _) = gpu.read_state().unwrap();
    let (r, i) = worst_rel(&floats(&cpu.states), &floats(&sg));
    eprintln!("800 steps: worst state relative difference {r:.2e}, worst reward relative difference {worst_reward:.2e}, {flag_mismatch} flag and {reward_mismatch} reward disagreements");
    assert!(r < 1e-3, "state float {i} drifted by {r}");
    assert!(flag_mismatch <= 2 && reward_mismatch <= 2 * flag_mismatch + 2);
    assert!(cpu
        .states
        .iter()
        .zip(&sg)
        .all(|(a, b)| a.episode == b.episode));
    let done = cpu.states.iter().filter(|s| s.episode > 0).count();
    assert!(done > 0, "the run must cross episode ends");
}

#[test]
fn auto_reset_keeps_episode_counters_and_draws_in_lockstep() {
    let Some(ctx) = context() else { return };
    let mut c = Config::default();
    c.task.episode_duration = 1.0;
    let n = 512;
    let mut cpu = CpuEnv::new(&c, n, None).unwrap();
    let mut gpu = GpuEnv::new(ctx, &c, n, 1).unwrap();
    let (mut oc, mut og) = (StepOut::new(n, cpu.sim()), StepOut::new(n, gpu.sim()));
    cpu.reset(9, &mut oc).unwrap();
    gpu.reset(9, &mut og).unwrap();
    let mut rng = CounterRng::new(9, 9);
    let mut ended = 0usize;
    for _ in 0..300 {
        let a = random_actions(&mut rng, n);
        cpu.step(&a, &mut oc).unwrap();
        gpu.step(&a, &mut og).unwrap();
        ended += oc.info.iter().filter(|i| i.done()).count();
    }
    let (sg, eg, _) = gpu.read_state().unwrap();
    let lockstep = cpu
        .states
        .iter()
        .zip(&sg)
        .filter(|(a, b)| a.episode == b.episode)
        .count();
    eprintln!(
        "auto-reset: {ended} episodes ended; {lockstep}/{n} environments on the same episode"
    );
    assert!(
        ended > 3 * n,
        "short episodes: several resets per environment"
    );
    assert!(
        lockstep >= n - 2,
        "episode counters diverged in {} environments",
        n - lockstep
    );
    let same: Vec<usize> = (0..n)
        .filter(|&i| cpu.states[i].episode == sg[i].episode)
        .collect();
    let ec: Vec<EpisodeParams> = same.iter().map(|&i| cpu.episodes[i]).collect();
    let egs: Vec<EpisodeParams> = same.iter().map(|&i| eg[i]).collect();
    let (r, _) = worst_rel(&floats(&ec), &floats(&egs));
    assert!(r <= TOL, "reset draws differ by {r}");
}

#[test]
fn k_steps_per_submission_equals_k_single_steps() {
    let Some(ctx) = context() else { return };
    // With the command state in the actor observation (the default): the K-step loop writes it too.
    let c = Config::default();
    assert!(c.task.observe_command);
    let n = 300;
    let mut a_env = GpuEnv::new(ctx, &c, n, 8).unwrap();
    let mut o = StepOut::new(n, a_env.sim());
    a_env.reset(2, &mut o).unwrap();
    let mut rng = CounterRng::new(2, 2);
    let rows: Vec<f32> = (0..8).flat_map(|_| random_actions(&mut rng, n)).collect();
    a_env.step_k(&rows, 8, Some(&mut o)).unwrap();
    let (s_k, _, _) = a_env.read_state().unwrap();
    let mut cpu = CpuEnv::new(&c, n, None).unwrap();
    let mut oc = StepOut::new(n, cpu.sim());
    cpu.reset(2, &mut oc).unwrap();
    for r in 0..8 {
        cpu.step(&rows[r * n * 4..(r + 1) * n * 4], &mut oc)
            .unwrap();
    }
    // The filter's estimates within their conditioning (`check_filter_states`), the rest plain.
    let (r, _) = worst_rel(
        &floats_except(&cpu.states, &["kf"]),
        &floats_except(&s_k, &["kf"]),
    );
    eprintln!("8 steps in one submission: worst state relative difference {r:.2e}");
    assert!(r < 1e-4);
    check_filter_states(cpu.sim(), &cpu.states, &s_k, 1e-4);
    check_out(&oc, &o, cpu.sim(), 1e-4, "k-step");
}

#[test]
fn too_many_environments_is_a_clear_error() {
    let Some(ctx) = context() else { return };
    let limit = ctx.device.limits().max_storage_buffer_binding_size as usize;
    let n = limit / 64 + 1; // 128-byte states overflow the binding limit
    let err = GpuEnv::new(ctx, &Config::default(), n, 1)
        .err()
        .expect("must refuse")
        .to_string();
    assert!(err.contains("use at most"), "{err}");
}

#[test]
fn training_runs_on_the_wgpu_backend_and_resumes() {
    let Some(_ctx) = context() else { return };
    let mut c = Config {
        backend: mavtrack::config::Backend::Wgpu,
        ..Config::default()
    };
    c.train.members = 1;
    c.sac.actor_hidden = vec![16];
    c.sac.critic_hidden = vec![16];
    c.sac.batch_size = 32;
    c.sac.smooth_rows = 16; // at most the batch (validated)
    c.sac.buffer_size = 2_000;
    c.train.num_envs = 8;
    c.train.warmup_steps = 64;
    c.train.budget_minutes = 0.0;
    c.train.budget_updates = 60;
    c.train.eval_every_updates = 0;
    c.train.checkpoint_every_updates = 0;
    c.train.log_every_updates = 20;
    let root = std::env::temp_dir().join(format!("mavtrack-gpu-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let stop = std::sync::atomic::AtomicBool::new(false);
    let opts = |d: &str, resume: bool, session: Option<u64>| mavtrack::train::TrainOptions {
        out: root.join(d),
        resume,
        progress: false,
        session_updates: session,
    };
    mavtrack::train::train(&c, &opts("straight", false, None), &stop).unwrap();
    mavtrack::train::train(&c, &opts("staged", false, Some(30)), &stop).unwrap();
    let s = mavtrack::train::train(&c, &opts("staged", true, None), &stop).unwrap();
    assert_eq!(s.progress.updates, 60);
    let p = |d: &str| {
        mavtrack::sac::policy::Policy::load(&root.join(d).join("policy.safetensors"))
            .unwrap()
            .actor
            .params
    };
    // One adapter and driver: the GPU run is deterministic too, so resume is exact.
    assert_eq!(p("straight"), p("staged"));
}
