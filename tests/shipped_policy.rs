//! The shipped policy (`policies/paper.safetensors`, run X at 200 k updates, trimmed, thrust
//! washout 0.5 s, thrust rate relative above hover) and the kept alternatives
//! (`policies/paper_runT_52min_trimmed.safetensors`, shipped before run X, thrust rate in N/s,
//! `paper_runO_52min_trimmed.safetensors`, shipped before run T, `paper_runN_57min_trimmed.safetensors`,
//! `paper_runL_60min_trimmed.safetensors` and `paper_runM_53min_trimmed.safetensors`, trimmed,
//! washout 2 s; `paper_runP_60min.safetensors`, washout 2 s, untrimmed;
//! `paper_runJ_60min.safetensors` and `paper_runK_54min.safetensors`, which observe the
//! absolute thrust; `paper_runI_60min.safetensors` and `paper_runH_54min.safetensors`, both
//! with the paper's history-only observation) still load, fit the environment's
//! observation/action contract, and track as well as docs/RESULTS.md says: a small seeded
//! evaluation of a few cells, against bounds set from the full table with margin. A broken
//! policy file, or a change that breaks the env-policy contract (observation layout, action
//! scaling, dynamics), fails here.

use mavtrack::config::Config;
use mavtrack::eval::{cell_config, run_cell, Controller};
use mavtrack::sac::policy::Policy;

fn load(file: &str) -> Policy {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("policies").join(file);
    Policy::load(&p).unwrap_or_else(|e| panic!("policies/{file} must load: {e:#}"))
}

fn shipped() -> Policy {
    load("paper.safetensors")
}

#[test]
fn shipped_policy_fits_the_paper_config() {
    let c = Config::default();
    shipped().check_compatible(&mavtrack::env::SimParams::from_config(&c)).unwrap();
    assert_eq!(shipped().meta.actor_sizes, vec![45 + 5, 256, 256, 256, 8]);
    assert!(shipped().observes_command(), "trained with task.observe_command, the default");
    assert_eq!(shipped().meta.thrust_washout_gain, mavtrack::env::SimParams::from_config(&c).thrust_washout_gain, "and the default washout");
    assert_eq!(shipped().meta.action_scale, c.sac.action_scale.map(|x| x as f32), "trained with the config's action scale");
    assert!(shipped().meta.action_trim.iter().any(|&t| t != 0.0), "shipped trimmed");
    let mapping = mavtrack::env::SimParams::from_config(&c).thrust_rate_mapping;
    assert_eq!(mapping, mavtrack::env::params::thrust_rate_mapping::RELATIVE_ABOVE_HOVER);
    assert_eq!(shipped().thrust_rate_mapping(), Some(mapping), "and the default thrust-rate mapping");
}

/// The shipped policy is trimmed: at the equilibrium observation it commands nothing, at every
/// hover thrust (its washed-out thrust reads 0 in every hover); untrimmed it would command
/// exactly the stored trim there.
#[test]
fn shipped_policy_is_at_rest_in_equilibrium_at_every_mass() {
    let c = Config::default();
    let sim = mavtrack::env::SimParams::from_config(&c);
    let mut p = shipped();
    for &alpha in &c.eval.alphas {
        let u = p.equilibrium_action(&sim, c.dynamics.hover_thrust(alpha) as f32);
        assert!(u.iter().all(|x| x.abs() < 1e-6), "alpha {alpha}: {u:?}");
    }
    let trim = p.meta.action_trim;
    p.meta.action_trim = [0.0; 4];
    let mut a = [0.0f32; 4];
    p.act(&p.equilibrium_observation(&sim, 9.8), &mut a);
    assert_eq!(a, trim);
}

/// The equilibrium action (zero error history, no last command) depends on the thrust for
/// run J's policy, which reads the absolute thrust, and not for run I's, which does not read
/// it; `act` and `equilibrium_action` agree on the observation they build.
#[test]
fn equilibrium_action_reads_the_thrust_only_when_the_policy_observes_it() {
    let mut c = Config::default();
    c.task.thrust_washout = 0.0; // run J's sensors (the probe fits them anyway)
    let sim = mavtrack::env::SimParams::from_config(&c);
    let (light, heavy) = (c.dynamics.hover_thrust(0.6) as f32, c.dynamics.hover_thrust(1.4) as f32);
    let mut j = load("paper_runJ_60min.safetensors");
    assert_ne!(j.equilibrium_action(&sim, light), j.equilibrium_action(&sim, heavy));
    let mut obs = vec![0.0f32; 50];
    obs[45] = light / 9.8 - 1.0;
    let mut a = [0.0f32; 4];
    j.act(&obs, &mut a);
    let u = j.equilibrium_action(&sim, light);
    assert!((u[3] - a[3] * 20.0).abs() < 1e-5 && (u[0] - a[0] * 4.0).abs() < 1e-6);
    let mut i = load("paper_runI_60min.safetensors");
    assert_eq!(i.equilibrium_action(&sim, light), i.equilibrium_action(&sim, heavy));
}

/// 4 seeded runs of 40 s in each cell of `bounds`: no run diverges and the mean is below the bound.
fn tracks_within(policy: Policy, bounds: &[(f64, f64, f64)]) {
    let mut c = Config::default();
    c.eval.runs = 4;
    c.eval.duration = 40.0;
    let policy = Controller::Policy(Box::new(policy));
    for &(alpha, delay, bound_cm) in bounds {
        let (r, _) = run_cell(&cell_config(&c, alpha, delay), &policy, c.eval.runs, None).unwrap();
        eprintln!("alpha {alpha}, delay {delay}: {:.2} cm (bound {bound_cm})", r.mean_cm);
        assert!(r.mean_cm < bound_cm, "alpha {alpha}, delay {delay}: mean error {:.2} cm exceeds {bound_cm} cm", r.mean_cm);
        assert_eq!(r.diverged, 0);
    }
}

#[test]
fn shipped_policy_tracks_within_its_documented_error() {
    tracks_within(shipped(), &BOUNDS);
}

/// A kept policy fits the paper config with the sensors `sensors` sets, passes `layout`'s
/// checks of its file, and tracks within `bounds`.
fn kept_policy(file: &str, bounds: &[(f64, f64, f64)], sensors: impl FnOnce(&mut Config), layout: impl FnOnce(&Policy, &Config)) {
    let mut c = Config::default();
    c.task.thrust_rate_mapping = mavtrack::config::ThrustRateMapping::Absolute; // every kept policy commands N/s
    sensors(&mut c);
    let p = load(file);
    layout(&p, &c);
    p.check_compatible(&mavtrack::env::SimParams::from_config(&c)).unwrap();
    tracks_within(p, bounds);
}

/// A kept policy of the paper's observation layout (error history only) fits the paper
/// config with `task.observe_command = false` and tracks within `bounds`.
fn kept_history_only_policy(file: &str, bounds: &[(f64, f64, f64)]) {
    let sensors = |c: &mut Config| c.task.observe_command = false;
    kept_policy(file, bounds, sensors, |p, c| {
        assert!(!p.observes_command());
        assert_eq!(p.meta.action_scale, c.sac.action_scale.map(|x| x as f32));
    });
}

#[test]
fn run_i_policy_fits_and_tracks_within_its_documented_error() {
    kept_history_only_policy("paper_runI_60min.safetensors", &BOUNDS_RUN_I);
}

#[test]
fn run_h_policy_fits_and_tracks_within_its_documented_error() {
    kept_history_only_policy("paper_runH_54min.safetensors", &BOUNDS_RUN_H);
}

/// A kept policy that observes the absolute thrust fits the paper config with
/// `task.thrust_washout = 0` and tracks within `bounds`.
fn kept_absolute_thrust_policy(file: &str, bounds: &[(f64, f64, f64)]) {
    let sensors = |c: &mut Config| c.task.thrust_washout = 0.0;
    kept_policy(file, bounds, sensors, |p, _| {
        assert!(p.observes_command() && p.meta.thrust_washout_gain == 0.0);
        assert_eq!(p.meta.actor_sizes, vec![45 + 5, 256, 256, 256, 8]);
    });
}

#[test]
fn run_k_policy_fits_and_tracks_within_its_documented_error() {
    kept_absolute_thrust_policy("paper_runK_54min.safetensors", &BOUNDS_RUN_K);
}

/// The sensors of the policies trained before run T: the thrust washed out over 2 s.
fn washout_2s(c: &mut Config) {
    c.task.thrust_washout = 2.0;
}

/// A kept policy of run O's layout (thrust washed out over 2 s, trimmed) fits the paper config
/// with those sensors and tracks within `bounds`.
fn kept_trimmed_policy(file: &str, bounds: &[(f64, f64, f64)]) {
    kept_policy(file, bounds, washout_2s, |p, _| assert!(p.meta.action_trim.iter().any(|&t| t != 0.0)));
}

/// Run T's best checkpoint (230 k updates), trimmed: shipped before run X. It commands the
/// thrust rate in N/s and reads the default sensors.
#[test]
fn run_t_policy_fits_and_tracks_within_its_documented_error() {
    kept_policy("paper_runT_52min_trimmed.safetensors", &BOUNDS_RUN_T, |_| {}, |p, c| {
        assert!(p.meta.action_trim.iter().any(|&t| t != 0.0));
        assert_eq!(p.meta.thrust_washout_gain, mavtrack::env::SimParams::from_config(c).thrust_washout_gain);
        assert_eq!(p.thrust_rate_mapping(), Some(mavtrack::env::params::thrust_rate_mapping::ABSOLUTE));
    });
}

/// Run O's best checkpoint (250 k updates), trimmed: shipped before run T.
#[test]
fn run_o_policy_fits_and_tracks_within_its_documented_error() {
    kept_trimmed_policy("paper_runO_52min_trimmed.safetensors", &BOUNDS_RUN_O);
}

/// Run M's best checkpoint, trimmed (the critics also read the command state), the worst
/// corner included.
#[test]
fn run_m_policy_fits_and_tracks_within_its_documented_error() {
    kept_trimmed_policy("paper_runM_53min_trimmed.safetensors", &BOUNDS_RUN_M);
}

/// Run N's policy at 300 k updates, trimmed (shipped before run O), the worst corner included.
#[test]
fn run_n_policy_fits_and_tracks_within_its_documented_error() {
    kept_trimmed_policy("paper_runN_57min_trimmed.safetensors", &BOUNDS_RUN_N);
}

/// Run L's final policy, trimmed (shipped before run N).
#[test]
fn run_l_policy_fits_and_tracks_within_its_documented_error() {
    kept_trimmed_policy("paper_runL_60min_trimmed.safetensors", &BOUNDS_RUN_L);
}

/// Run P's final policy (10 s training episodes), untrimmed: trimming made every checkpoint
/// of run P worse. Its worst corner included.
#[test]
fn run_p_policy_fits_and_tracks_within_its_documented_error() {
    kept_policy("paper_runP_60min.safetensors", &BOUNDS_RUN_P, washout_2s, |p, c| {
        assert!(p.meta.action_trim.iter().all(|&t| t == 0.0), "kept untrimmed");
        assert_eq!(p.meta.thrust_washout_gain, mavtrack::env::SimParams::from_config(c).thrust_washout_gain);
    });
}

#[test]
fn run_j_policy_fits_and_tracks_within_its_documented_error() {
    kept_absolute_thrust_policy("paper_runJ_60min.safetensors", &BOUNDS_RUN_J);
}

/// (alpha, delay, bound in cm) for 4 runs of 40 s: the nominal cell, the light corner at no
/// delay, (0.8, 50 ms) and the worst corner (0.6, 50 ms). docs/RESULTS.md (20 runs) has 2.4,
/// 4.9, 4.2 and 7.1 cm there (no run diverging in 2160); these 4 runs (harder than the cells'
/// average) measured 3.93, 6.68, 5.97 and 9.25 cm. About 25% margin; a broken contract sends
/// the error to metres.
const BOUNDS: [(f64, f64, f64); 4] = [(1.0, 0.0, 4.9), (0.6, 0.0, 8.4), (0.8, 0.05, 7.5), (0.6, 0.05, 11.6)];

/// Run T's policy at 230 k updates, trimmed, at the same cells (20 runs: 2.4, 4.6, 3.7 cm and a
/// 6.2 cm median run at the worst corner, one of whose 20 runs diverges; not one of these 4);
/// these 4 runs measured 4.10, 5.62, 5.03 and 7.01 cm. About 25% margin; run O's policy
/// (shipped before run T: 4.73, 7.45, 6.55, 9.21 cm) fails the last three.
const BOUNDS_RUN_T: [(f64, f64, f64); 4] = [(1.0, 0.0, 5.2), (0.6, 0.0, 7.1), (0.8, 0.05, 6.3), (0.6, 0.05, 8.8)];

/// Run O's policy at 250 k updates, trimmed, at the same cells (20 runs: 2.8, 6.4, 5.3 and 8.1
/// cm); these 4 runs measured 4.73, 7.45, 6.55 and 9.21 cm. About 25% margin; run L's policy
/// (shipped before run N) diverges in one of these 4 corner runs, run J's (6.61 and 13.19 cm)
/// fails the first two.
const BOUNDS_RUN_O: [(f64, f64, f64); 4] = [(1.0, 0.0, 5.9), (0.6, 0.0, 9.3), (0.8, 0.05, 8.2), (0.6, 0.05, 11.5)];

/// Run N's policy at 300 k updates, trimmed, at the same cells (20 runs: 2.9, 6.8, 5.1 and 7.4
/// cm); these 4 runs measured 5.25, 8.46, 6.93 and 8.84 cm. About 25% margin.
const BOUNDS_RUN_N: [(f64, f64, f64); 4] = [(1.0, 0.0, 6.5), (0.6, 0.0, 10.6), (0.8, 0.05, 8.7), (0.6, 0.05, 11.0)];

/// Run P's final policy, untrimmed, at the nominal cell and the worst corner (20 runs: 6.6 and
/// 8.5 cm, no run diverging in 1080); these 4 runs measured 6.83 and 9.45 cm. About 25%
/// margin; it fails the shipped policy's nominal bound (5.9 cm).
const BOUNDS_RUN_P: [(f64, f64, f64); 2] = [(1.0, 0.0, 8.5), (0.6, 0.05, 11.8)];

/// Run L's final policy, trimmed, at the first three cells (20 runs: 2.8, 7.3 and 5.2 cm);
/// these 4 runs measured 5.25, 8.76 and 7.11 cm. About 25% margin.
const BOUNDS_RUN_L: [(f64, f64, f64); 3] = [(1.0, 0.0, 6.5), (0.6, 0.0, 11.0), (0.8, 0.05, 8.9)];

/// Run J's policy (shipped before run L) at the same cells (20 runs: 6.1, 12.4 and 6.6 cm);
/// these 4 runs measured 6.61, 13.19 and 7.32 cm. About 25% margin.
const BOUNDS_RUN_J: [(f64, f64, f64); 3] = [(1.0, 0.0, 8.3), (0.6, 0.0, 16.5), (0.8, 0.05, 9.2)];

/// Run I's policy at the same cells (20 runs: 5.3, 532 with one diverging run, median 8.9, and
/// 7.3 cm); these 4 runs measured 5.57, 9.76 and 9.10 cm. About 25% margin; run F's policy
/// (11 cm) fails the first bound.
const BOUNDS_RUN_I: [(f64, f64, f64); 3] = [(1.0, 0.0, 7.0), (0.6, 0.0, 12.5), (0.8, 0.05, 11.5)];

/// Run H's policy (20 runs: 3.6 cm nominal, 4.4 cm at (0.8, 30 ms)); these 4 runs measured
/// 4.19 and 4.80 cm. About 30% margin; run F's policy (11 cm) fails both.
const BOUNDS_RUN_H: [(f64, f64, f64); 2] = [(1.0, 0.0, 5.5), (0.8, 0.03, 6.2)];

/// Run K's best policy (20 runs: 3.1 cm nominal, 3.6 cm at (0.9, 0 ms)); these 4 runs measured
/// 4.49 and 5.16 cm. About 30% margin; run J's policy (6.61 cm on the same 4 nominal runs)
/// fails the first bound.
const BOUNDS_RUN_K: [(f64, f64, f64); 2] = [(1.0, 0.0, 5.8), (0.9, 0.0, 6.7)];

/// Run M's best policy, trimmed (20 runs: 2.6 cm nominal, 12.3 cm at the worst corner with no
/// run diverging); these 4 runs measured 5.11 and 13.19 cm. About 25% margin; run L's policy
/// diverges in one of these 4 corner runs.
const BOUNDS_RUN_M: [(f64, f64, f64); 2] = [(1.0, 0.0, 6.4), (0.6, 0.05, 16.5)];
