//! Ensembles of policies as one policy file: the members side by side in one actor
//! (`Mlp::mean_of`, `Policy::mean_of`, `mavtrack ensemble`) output the members' mean, keep the
//! shared contract, refuse members that do not share it, and trim like any policy.

use mavtrack::config::Config;
use mavtrack::env::SimParams;
use mavtrack::nn::{Activations, Mlp};
use mavtrack::rng::CounterRng;
use mavtrack::sac::policy::Policy;
use std::path::PathBuf;
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mavtrack-ensemble-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn random_mlp(sizes: &[usize], seed: u32) -> Mlp {
    let mut rng = CounterRng::new(seed, 5);
    Mlp::new(sizes, &mut || rng.uniform())
}

fn member_policy(sim: &SimParams, seed: u32) -> Policy {
    let actor = random_mlp(&[sim.actor_obs_dim(), 16, 12, 8], seed);
    let provenance = [("seed".to_string(), seed.to_string())].into();
    Policy::new(actor, sim, [0.25, 0.25, 0.25, 1.0], provenance)
}

#[test]
fn an_mlp_of_members_side_by_side_outputs_their_mean() {
    let sizes = [7, 5, 6, 3];
    let members: Vec<Mlp> = (0..3).map(|k| random_mlp(&sizes, 10 + k)).collect();
    let e = Mlp::mean_of(&members).unwrap();
    assert_eq!(e.sizes, vec![7, 15, 18, 3]);
    let mut rng = CounterRng::new(3, 9);
    let x: Vec<f32> = (0..4 * 7).map(|_| 4.0 * rng.uniform() - 2.0).collect();
    let mut want = vec![0.0f32; 4 * 3];
    for m in &members {
        let mut ws = Activations::default();
        let y = m.forward(&x, 4, &mut ws);
        want.iter_mut().zip(y).for_each(|(w, y)| *w += y / 3.0);
    }
    let mut ws = Activations::default();
    let got = e.forward(&x, 4, &mut ws).to_vec();
    let worst = got
        .iter()
        .zip(&want)
        .map(|(g, w)| (g - w).abs())
        .fold(0.0f32, f32::max);
    assert!(
        worst < 1e-5,
        "ensemble output differs from the members' mean by {worst}"
    );
    // One member is that member.
    let one = Mlp::mean_of(&members[..1]).unwrap();
    assert_eq!(one, members[0]);
}

#[test]
fn an_mlp_ensemble_refuses_mixed_shapes_normalised_layers_and_no_members() {
    let a = random_mlp(&[4, 6, 2], 1);
    let b = random_mlp(&[4, 7, 2], 2);
    let e = Mlp::mean_of(&[a.clone(), b]).unwrap_err();
    assert!(e.contains("member 1") && e.contains("[4, 7, 2]"), "{e}");
    let n = a.clone().with_layer_norm(true);
    let e = Mlp::mean_of(&[a, n]).unwrap_err();
    assert!(e.contains("member 1") && e.contains("normalises"), "{e}");
    assert!(Mlp::mean_of(&[]).is_err());
}

#[test]
fn a_policy_ensemble_acts_as_tanh_of_the_members_mean_and_trims_to_zero() {
    let sim = SimParams::from_config(&Config::default());
    let members: Vec<Policy> = (0..2).map(|k| member_policy(&sim, 20 + k)).collect();
    let e = Policy::mean_of(&members).unwrap();
    assert_eq!(e.meta.actor_sizes, vec![sim.actor_obs_dim(), 32, 24, 8]);
    assert_eq!(e.meta.provenance["members"], "2");
    assert_eq!(e.meta.provenance["member1_seed"], "21");
    // The deterministic action: s tanh of the members' mean mu.
    let obs = e.equilibrium_observation(&sim, 1.3 * sim.nominal_hover_thrust());
    let mut want = [0.0f32; 8];
    for m in &members {
        let mut ws = Activations::default();
        let head = m.actor.forward(&obs, 1, &mut ws);
        want.iter_mut().zip(head).for_each(|(w, h)| *w += h / 2.0);
    }
    let mut got = [0.0f32; 4];
    e.clone().act(&obs, &mut got);
    for j in 0..4 {
        let w = e.meta.action_scale[j] * want[j].tanh();
        assert!(
            (got[j] - w).abs() < 1e-5,
            "action {j}: {} against {w}",
            got[j]
        );
    }
    // Trimmed, the ensemble holds zero action at its equilibrium observation.
    let mut t = e.trimmed(&sim).unwrap();
    assert!(t.is_trimmed());
    let eq = t.equilibrium_observation(&sim, sim.nominal_hover_thrust());
    let mut u = [1.0f32; 4];
    t.act(&eq, &mut u);
    assert!(u.iter().all(|a| a.abs() < 1e-6), "{u:?}");
}

#[test]
fn a_policy_ensemble_refuses_members_with_another_contract_naming_the_field() {
    let sim = SimParams::from_config(&Config::default());
    let a = member_policy(&sim, 1);
    let mut b = member_policy(&sim, 2);
    b.meta.action_scale[3] = 0.5;
    let e = Policy::mean_of(&[a, b]).unwrap_err().to_string();
    assert!(e.contains("member 1") && e.contains("action_scale"), "{e}");
    assert!(Policy::mean_of(&[]).is_err());
}

#[test]
fn the_ensemble_command_writes_a_policy_that_loads_and_keeps_the_trim() {
    let c = Config::default();
    let sim = SimParams::from_config(&c);
    let paths: Vec<PathBuf> = (0..2)
        .map(|k| {
            let p = member_policy(&sim, 30 + k).trimmed(&sim).unwrap();
            let path = tmp(&format!("member{k}.safetensors"));
            p.save(&path).unwrap();
            path
        })
        .collect();
    let out = tmp("ensemble.safetensors");
    let status = Command::new(env!("CARGO_BIN_EXE_mavtrack"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["ensemble", "--policy"])
        .args(&paths)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(status.status.success(), "{status:?}");
    let e = Policy::load(&out).unwrap();
    assert!(e.is_trimmed());
    assert_eq!(e.meta.actor_sizes[1], 32);
    e.fitted_sim(&c).unwrap();
}
