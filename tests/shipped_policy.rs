//! The shipped policy (`policies/paper.safetensors`) still loads, fits the environment's
//! observation/action contract, and tracks as well as docs/RESULTS.md says: a small seeded
//! evaluation of the nominal cell and one corner, against bounds set from the full table
//! with margin. A broken policy file, or a change that breaks the env-policy contract
//! (observation layout, action scaling, dynamics), fails here.

use mavtrack::config::Config;
use mavtrack::eval::{cell_config, run_cell, Controller};
use mavtrack::sac::policy::Policy;

fn shipped() -> Policy {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("policies/paper.safetensors");
    Policy::load(&p).expect("policies/paper.safetensors must load")
}

#[test]
fn shipped_policy_fits_the_paper_config() {
    let c = Config::default();
    shipped().check_compatible(&mavtrack::env::SimParams::from_config(&c)).unwrap();
    assert_eq!(shipped().meta.actor_sizes, vec![45, 256, 256, 256, 8]);
    assert_eq!(shipped().meta.action_scale, c.sac.action_scale.map(|x| x as f32), "trained with the config's action scale");
}

#[test]
fn shipped_policy_tracks_within_its_documented_error() {
    let mut c = Config::default();
    c.eval.runs = 4;
    c.eval.duration = 40.0;
    let policy = Controller::Policy(Box::new(shipped()));
    for (alpha, delay, bound_cm) in BOUNDS {
        let (r, _) = run_cell(&cell_config(&c, alpha, delay), &policy, c.eval.runs, None).unwrap();
        eprintln!("alpha {alpha}, delay {delay}: {:.2} cm (bound {bound_cm})", r.mean_cm);
        assert!(r.mean_cm < bound_cm, "alpha {alpha}, delay {delay}: mean error {:.2} cm exceeds {bound_cm} cm", r.mean_cm);
        assert_eq!(r.diverged, 0);
    }
}

/// (alpha, delay, bound in cm) for 4 runs of 40 s: the nominal cell and the 50 ms corner of
/// the alpha = 1.0 column. docs/RESULTS.md (20 runs) has 3.9 and 5.8 cm there, no run
/// diverging; these 4 runs measured 4.0 and 5.0 cm. The bounds leave about 40% margin; a
/// broken contract sends the error to metres, and the 52-minute policy (10 cm at the
/// nominal cell) fails the first bound.
const BOUNDS: [(f64, f64, f64); 2] = [(1.0, 0.0, 5.5), (1.0, 0.05, 7.0)];
