//! The shipped policy (`policies/paper.safetensors`, run J) and the kept alternatives
//! (`policies/paper_runK_54min.safetensors`; `paper_runI_60min.safetensors` and
//! `paper_runH_54min.safetensors`, both with the paper's history-only observation) still load, fit the environment's
//! observation/action contract, and track as well as docs/RESULTS.md says: a small seeded
//! evaluation of a few cells, against bounds set from the full table with margin. A broken policy file, or a change that breaks the env-policy contract
//! (observation layout, action scaling, dynamics), fails here.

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
    assert_eq!(shipped().meta.action_scale, c.sac.action_scale.map(|x| x as f32), "trained with the config's action scale");
}

/// The equilibrium action (zero error history, no last command) depends on the thrust for
/// the shipped policy, which reads it, and not for run I's, which does not; `act` and
/// `equilibrium_action` agree on the observation they build.
#[test]
fn equilibrium_action_reads_the_thrust_only_when_the_policy_observes_it() {
    let c = Config::default();
    let sim = mavtrack::env::SimParams::from_config(&c);
    let (light, heavy) = (c.dynamics.hover_thrust(0.6) as f32, c.dynamics.hover_thrust(1.4) as f32);
    let mut j = shipped();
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

/// A kept policy of the paper's observation layout (error history only) fits the paper
/// config with `task.observe_command = false` and tracks within `bounds`.
fn kept_history_only_policy(file: &str, bounds: &[(f64, f64, f64)]) {
    let mut c = Config::default();
    c.task.observe_command = false;
    let p = load(file);
    assert!(!p.observes_command());
    p.check_compatible(&mavtrack::env::SimParams::from_config(&c)).unwrap();
    assert_eq!(p.meta.action_scale, c.sac.action_scale.map(|x| x as f32));
    tracks_within(p, bounds);
}

#[test]
fn run_i_policy_fits_and_tracks_within_its_documented_error() {
    kept_history_only_policy("paper_runI_60min.safetensors", &BOUNDS_RUN_I);
}

#[test]
fn run_h_policy_fits_and_tracks_within_its_documented_error() {
    kept_history_only_policy("paper_runH_54min.safetensors", &BOUNDS_RUN_H);
}

#[test]
fn run_k_policy_fits_and_tracks_within_its_documented_error() {
    let c = Config::default();
    let p = load("paper_runK_54min.safetensors");
    assert!(p.observes_command());
    assert_eq!(p.meta.actor_sizes, vec![45 + 5, 256, 256, 256, 8]);
    p.check_compatible(&mavtrack::env::SimParams::from_config(&c)).unwrap();
    tracks_within(p, &BOUNDS_RUN_K);
}

/// (alpha, delay, bound in cm) for 4 runs of 40 s: the nominal cell, the light corner at no
/// delay and (0.8, 50 ms). docs/RESULTS.md (20 runs) has 6.1, 12.4 and 6.6 cm there; these 4
/// runs measured 6.61, 13.19 and 7.32 cm. About 25% margin; a broken contract sends the error to metres.
const BOUNDS: [(f64, f64, f64); 3] = [(1.0, 0.0, 8.3), (0.6, 0.0, 16.5), (0.8, 0.05, 9.2)];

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
