//! The shipped policy (`policies/default.safetensors`, trained with configs/default.toml) and
//! the hour recipe's (`policies/hour.safetensors`):
//! it loads, fits the default config's observation/action contract, is at rest in equilibrium,
//! and tracks as well as docs/RESULTS.md says (a small seeded evaluation of a few cells,
//! against bounds set from the full table with margin). A broken policy file, or a change that
//! breaks the env-policy contract (observation layout, action scaling, dynamics), fails here.

use mavtrack::config::Config;
use mavtrack::eval::{cell_config, run_cell, Controller};
use mavtrack::sac::policy::Policy;

fn load(file: &str) -> Policy {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("policies")
        .join(file);
    Policy::load(&p).unwrap_or_else(|e| panic!("policies/{file} must load: {e:#}"))
}

fn shipped() -> Policy {
    load("default.safetensors")
}

/// `policies/<file>`, checked against the contract of `config` and its actor's layer sizes.
fn load_fitting(file: &str, config: &Config, actor_sizes: &[usize]) -> Policy {
    let p = load(file);
    p.check_compatible(&mavtrack::env::SimParams::from_config(config))
        .unwrap();
    assert_eq!(p.meta.actor_sizes, actor_sizes, "{file}");
    p
}

#[test]
fn shipped_policy_fits_the_default_config() {
    let c = Config::default();
    shipped()
        .check_compatible(&mavtrack::env::SimParams::from_config(&c))
        .unwrap();
    let hidden: Vec<usize> = c
        .sac
        .actor_hidden
        .iter()
        .map(|h| h * c.train.members)
        .collect();
    assert_eq!(
        shipped().meta.actor_sizes,
        [&[45 + 3 + 6 + 5][..], &hidden, &[8]].concat(),
        "the default recipe's actor: its members side by side"
    );
    assert_eq!(
        shipped().meta.provenance["members"],
        c.train.members.to_string()
    );
    assert!(
        shipped().observes_command() && shipped().observes_attitude() && shipped().observes_filter(),
        "trained with task.observe_command, task.observe_attitude and task.observe_filter, the default"
    );
    assert_eq!(
        shipped().meta.thrust_washout_gain,
        mavtrack::env::SimParams::from_config(&c).thrust_washout_gain,
        "and the default washout"
    );
    assert_eq!(
        shipped().meta.action_scale,
        c.sac.action_scale.map(|x| x as f32),
        "trained with the config's action scale"
    );
    assert!(
        shipped().meta.action_trim.iter().any(|&t| t != 0.0),
        "shipped trimmed"
    );
    let mapping = mavtrack::env::SimParams::from_config(&c).thrust_rate_mapping;
    assert_eq!(
        mapping,
        mavtrack::env::params::thrust_rate_mapping::RELATIVE_ABOVE_HOVER
    );
    assert_eq!(
        shipped().thrust_rate_mapping(),
        Some(mapping),
        "and the default thrust-rate mapping"
    );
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

/// The equilibrium action (zero error history, no last command) depends on the thrust for a
/// policy that reads the absolute thrust, and not for one that reads the history alone; `act`
/// and `equilibrium_action` agree on the observation they build.
#[test]
fn equilibrium_action_reads_the_thrust_only_when_the_policy_observes_it() {
    let mut c = Config::default();
    c.task.thrust_washout = 0.0; // the absolute thrust
    c.task.thrust_rate_mapping = mavtrack::config::ThrustRateMapping::Absolute;
    let sim = mavtrack::env::SimParams::from_config(&c);
    let mut rng = mavtrack::rng::CounterRng::new(3, 1);
    let mut random_policy = |sim: &mavtrack::env::SimParams| {
        let actor = mavtrack::nn::Mlp::new(&[sim.actor_obs_dim(), 32, 8], &mut || rng.uniform());
        Policy::new(actor, sim, [1.0; 4], Default::default())
    };
    let (light, heavy) = (
        c.dynamics.hover_thrust(0.6) as f32,
        c.dynamics.hover_thrust(1.4) as f32,
    );
    let mut j = random_policy(&sim);
    assert_ne!(
        j.equilibrium_action(&sim, light),
        j.equilibrium_action(&sim, heavy)
    );
    // The default observation: the history (45), the level attitude (0, 0, 1), the filter's
    // estimates (zero at rest), the thrust.
    let mut obs = vec![0.0f32; 59];
    obs[47] = 1.0;
    obs[54] = light / 9.8 - 1.0;
    let mut a = [0.0f32; 4];
    j.act(&obs, &mut a);
    let u = j.equilibrium_action(&sim, light);
    assert!((u[3] - a[3] * 20.0).abs() < 1e-5 && (u[0] - a[0] * 4.0).abs() < 1e-6);
    let mut history_only = c.clone();
    history_only.task.observe_command = false;
    history_only.sac.critic_observes_command = false;
    let sim_h = mavtrack::env::SimParams::from_config(&history_only);
    let mut i = random_policy(&sim_h);
    assert_eq!(
        i.equilibrium_action(&sim_h, light),
        i.equilibrium_action(&sim_h, heavy)
    );
}

/// 4 seeded runs of 40 s in each cell of `bounds`: no run diverges and the mean is below the bound.
fn tracks_within(policy: Policy, bounds: &[(f64, f64, f64)]) {
    let mut c = Config::default();
    c.eval.runs = 4;
    c.eval.duration = 40.0;
    let policy = Controller::Policy(Box::new(policy));
    for &(alpha, delay, bound_cm) in bounds {
        let (r, _) = run_cell(&cell_config(&c, alpha, delay), &policy, c.eval.runs, None).unwrap();
        eprintln!(
            "alpha {alpha}, delay {delay}: {:.2} cm (bound {bound_cm})",
            r.mean_cm
        );
        assert!(
            r.mean_cm < bound_cm,
            "alpha {alpha}, delay {delay}: mean error {:.2} cm exceeds {bound_cm} cm",
            r.mean_cm
        );
        assert_eq!(r.diverged, 0);
    }
}

#[test]
fn shipped_policy_tracks_within_its_documented_error() {
    tracks_within(shipped(), &BOUNDS);
}

/// (alpha, delay, bound in cm) for 4 runs of 40 s: the nominal cell, the light corner at no
/// delay, (0.8, 50 ms), the worst corner (0.6, 50 ms), and from the stress suite alpha 1.0
/// under 80 ms and alpha 1.5 under 50 ms. The full tables (20 runs, docs/eval_default) have
/// 1.6, 2.9, 2.0, 3.8, 1.9 and 3.8 cm there; these 4 runs measured 2.52, 4.01, 3.10, 4.90,
/// 2.76 and 4.37 cm. About 25% margin; a broken contract (the filter's estimates among it, or
/// the ensemble's members mixed) sends the error to metres.
const BOUNDS: [(f64, f64, f64); 6] = [
    (1.0, 0.0, 3.2),
    (0.6, 0.0, 5.0),
    (0.8, 0.05, 3.9),
    (0.6, 0.05, 6.1),
    (1.0, 0.08, 3.5),
    (1.5, 0.05, 5.5),
];

/// The hour recipe's policy (`policies/hour.safetensors`, 3 x 256, 200 k updates) fits the
/// default config's contract without the attitude (it reads the history and the command
/// state) and tracks as docs/RESULTS.md says: (alpha, delay, bound) as for the shipped policy;
/// its full table has 2.4, 4.9, 4.2 and 7.1 cm there, these 4 runs measured 3.93, 6.68, 5.97
/// and 9.25 cm.
#[test]
fn hour_recipe_policy_tracks_within_its_documented_error() {
    let mut c = Config::default();
    (c.task.observe_attitude, c.task.observe_filter) = (false, false);
    let p = load_fitting("hour.safetensors", &c, &[50, 256, 256, 256, 8]);
    tracks_within(p, &HOUR_BOUNDS);
}

const HOUR_BOUNDS: [(f64, f64, f64); 4] = [
    (1.0, 0.0, 4.9),
    (0.6, 0.0, 8.4),
    (0.8, 0.05, 7.5),
    (0.6, 0.05, 11.6),
];

/// The paper recipe's policy (`policies/paper.safetensors`, configs/paper.toml, 200 k updates):
/// it fits the paper's contract (the error history alone, tanh onto the full rate range,
/// untrimmed) and tracks as its 4-run measurement says: 71.3 and 79.5 cm at alpha 1.0 and 0.8
/// without delay, no run diverging (the whole grid: docs/RESULTS.md). A broken contract sends
/// it to metres or divergence.
#[test]
fn paper_recipe_policy_fits_the_paper_config_and_tracks_as_measured() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper.toml");
    let paper = Config::load(&path).unwrap();
    let p = load_fitting("paper.safetensors", &paper, &[45, 256, 256, 256, 8]);
    assert_eq!(p.meta.obs_layout, mavtrack::sac::policy::OBS_LAYOUT);
    assert_eq!(
        (p.meta.action_scale, p.meta.action_trim),
        ([1.0; 4], [0.0; 4])
    );
    let mut c = paper.clone();
    c.eval.runs = 4;
    let policy = Controller::Policy(Box::new(p));
    for (alpha, bound_cm) in [(1.0, 90.0), (0.8, 100.0)] {
        let (r, _) = run_cell(&cell_config(&c, alpha, 0.0), &policy, c.eval.runs, None).unwrap();
        assert!(
            r.mean_cm < bound_cm && r.diverged == 0,
            "alpha {alpha}: {:.1} cm, {} diverged",
            r.mean_cm,
            r.diverged
        );
    }
}
