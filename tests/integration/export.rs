//! The exported policy equals the policy file: the C99 export compiled with the system C
//! compiler and loaded through FFI, and the ONNX export run by tract, give the actions of
//! `Policy::act` (saturated) on recorded observations; the C policy flies the validation
//! model's nominal and worst-corner cells to the Rust policy's tracking error; `mavtrack act`
//! reads the contract's CSV columns.

use crate::common::OneEnv;
use mavtrack::config::Config;
use mavtrack::env::{BatchedEnv, CpuEnv, StepOut, ACT_DIM};
use mavtrack::eval::{cell_config, run_cell, run_cell_acting, Controller};
use mavtrack::export::c::Native;
use mavtrack::export::{self, contract, vehicle_action};
use mavtrack::sac::policy::Policy;
use std::path::{Path, PathBuf};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mavtrack-export-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn shipped() -> Policy {
    Policy::load(Path::new("policies/default.safetensors")).unwrap()
}

/// Observations the policy meets when it flies: 16 training environments for 200 steps under
/// its own actions, then the same scaled by 4 (errors to the lost distance, saturating actions).
fn recorded_observations(policy: &mut Policy) -> Vec<f32> {
    let config = Config::default();
    let n = 16;
    let mut env = CpuEnv::new(&config, n, Some(1)).unwrap();
    let mut out = StepOut::new(n, env.sim());
    env.reset(5, &mut out).unwrap();
    let mut obs = Vec::new();
    let mut actions = vec![0.0f32; n * ACT_DIM];
    for _ in 0..200 {
        obs.extend_from_slice(&out.actor_obs);
        policy.act(&out.actor_obs, &mut actions);
        env.step(&actions, &mut out).unwrap();
    }
    let far: Vec<f32> = obs.iter().map(|x| 4.0 * x).collect();
    obs.extend(far);
    obs
}

/// The Rust reference: `Policy::act` saturated, row by row.
fn reference_actions(policy: &mut Policy, obs: &[f32]) -> Vec<f32> {
    let mut a = vec![0.0f32; obs.len() / policy.actor.input_dim() * ACT_DIM];
    vehicle_action(policy, obs, &mut a);
    a
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The C export of `policy`, compiled and loaded.
fn compile_c(policy: &Policy, name: &str) -> Native {
    Native::compile(policy, &dir(name)).unwrap()
}

#[test]
fn the_c_export_gives_the_policy_files_actions() {
    let mut p = shipped();
    let obs = recorded_observations(&mut p);
    let rows = obs.len() / p.actor.input_dim();
    assert!(rows >= 3000);
    let want = reference_actions(&mut p, &obs);
    let c = compile_c(&p, "c-equal");
    let mut got = vec![0.0f32; want.len()];
    c.act(&obs, &mut got);
    let diff = max_abs_diff(&got, &want);
    assert!(diff <= 1e-5, "C export differs by {diff}");
    let saturated = want.iter().filter(|a| a.abs() == 1.0).count();
    assert!(saturated > 0, "the far observations reach the saturation");

    // The command mapping equals the environment's, above and below hover.
    let sim = p
        .fitted_sim(&Config::default())
        .expect("the shipped policy fits the default config");
    for (k, a) in want.chunks_exact(ACT_DIM).take(500).enumerate() {
        let thrust = 4.0 + 0.03 * k as f32; // 4 to 19 N
        let a: [f32; 4] = a.try_into().unwrap();
        let rust = mavtrack::env::dynamics::action_to_command(&sim, a, thrust);
        let d = max_abs_diff(&c.command(a, thrust), &rust);
        assert!(d <= 1e-5, "command at {thrust} N differs by {d}");
    }
}

/// The header states what the vehicle must feed: one documented line per observation and
/// action entry, the dimension macros, the noise and sampling time, no allocation.
#[test]
fn the_c_header_documents_the_contract() {
    let p = shipped();
    let h = export::c::header(&p);
    let d = p.actor.input_dim();
    assert!(h.contains(&format!("#define MAVTRACK_POLICY_OBS_DIM {d}\n")));
    assert!(h.contains("#define MAVTRACK_POLICY_ACT_DIM 4\n"));
    assert!(h.contains("void mavtrack_policy_act(const float *obs, float *action);"));
    for (i, e) in contract::observation(&p).iter().enumerate() {
        assert!(
            h.contains(&format!("obs[{i:>3}] {}", e.name)),
            "obs entry {i} undocumented"
        );
    }
    assert_eq!(contract::observation(&p).len(), d);
    for (i, name) in contract::ACTION_NAMES.iter().enumerate() {
        assert!(h.contains(&format!("act[{i}] {name}")));
    }
    assert!(h.contains("measurement noise std 0.003 m") && h.contains("every 0.05 s"));
    let s = export::c::source(&p);
    assert!(!s.contains("malloc") && s.contains("tanhf("));
    // The error clip: a macro, and a contract line only where there is one.
    let clip = p.meta.error_clip;
    assert!(h.contains(&format!("#define MAVTRACK_POLICY_ERROR_CLIP_M {clip:?}f\n")));
    let mut clipped = p.clone();
    clipped.meta.error_clip = 2.5;
    let hc = export::c::header(&clipped);
    assert!(hc.contains("#define MAVTRACK_POLICY_ERROR_CLIP_M 2.5f\n"));
    assert!(hc.contains("longer than 2.5 m is scaled down to that norm"));
    assert_eq!(h.contains("is scaled down to that norm"), clip > 0.0);
}

#[test]
fn the_onnx_export_gives_the_policy_files_actions() {
    use tract_onnx::prelude::*;
    let mut p = shipped();
    let obs = recorded_observations(&mut p);
    let d = p.actor.input_dim();
    let rows = obs.len() / d;
    let want = reference_actions(&mut p, &obs);
    let path = dir("onnx").join("policy.onnx");
    export::onnx::export_onnx(&p, &path).unwrap();
    let model = tract_onnx::onnx()
        .model_for_path(&path)
        .unwrap()
        .with_input_fact(0, f32::fact([rows, d]).into())
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let input = Tensor::from_shape(&[rows, d], &obs).unwrap();
    let out = model.run(tvec!(input.into())).unwrap();
    let got: Vec<f32> = out[0]
        .to_array_view::<f32>()
        .unwrap()
        .iter()
        .copied()
        .collect();
    let diff = max_abs_diff(&got, &want);
    assert!(diff <= 1e-5, "ONNX export differs by {diff}");
}

/// The C policy, through FFI, flies the nominal cell and the worst corner of the validation
/// model to the Rust policy's tracking error, collisions and divergences.
#[test]
fn the_c_policy_flies_like_the_rust_policy() {
    let p = shipped();
    let c = compile_c(&p, "c-closed-loop");
    let base = Config::default();
    for (alpha, delay) in [(1.0, 0.0), (0.6, 0.05)] {
        let cfg = cell_config(&base, alpha, delay);
        let rust = run_cell(&cfg, &Controller::Policy(Box::new(p.clone())), 8, None)
            .unwrap()
            .0;
        let ported =
            run_cell_acting(&cfg, &p, 8, &mut |o: &[f32], a: &mut [f32]| c.act(o, a)).unwrap();
        assert!(
            (ported.mean_cm - rust.mean_cm).abs() <= 1e-3 * rust.mean_cm,
            "({alpha}, {delay}): C {} cm, Rust {} cm",
            ported.mean_cm,
            rust.mean_cm
        );
        assert_eq!(
            (ported.collisions, ported.diverged, ported.steps),
            (rust.collisions, rust.diverged, rust.steps)
        );
    }
}

/// `mavtrack act` reads the contract's columns in any order, writes the saturated actions, and
/// refuses a missing column or a bad value by name.
#[test]
fn act_reads_the_contract_columns_and_refuses_bad_rows() {
    let mut p = shipped();
    let d = dir("act");
    let names: Vec<String> = contract::observation(&p)
        .into_iter()
        .map(|e| e.name)
        .collect();
    let obs = recorded_observations(&mut p);
    let dim = names.len();
    let rows = 50;
    // Columns written in reverse order.
    let mut text = names.iter().rev().cloned().collect::<Vec<_>>().join(",") + "\n";
    for r in 0..rows {
        let row: Vec<String> = (0..dim)
            .rev()
            .map(|j| format!("{:?}", obs[r * dim + j]))
            .collect();
        text += &(row.join(",") + "\n");
    }
    let input = d.join("obs.csv");
    std::fs::write(&input, &text).unwrap();
    let output = d.join("actions.csv");
    assert_eq!(export::act_csv(&mut p, &input, &output).unwrap(), rows);
    let mut rdr = csv::Reader::from_path(&output).unwrap();
    assert_eq!(
        rdr.headers().unwrap().iter().collect::<Vec<_>>(),
        contract::ACTION_NAMES
    );
    let got: Vec<f32> = rdr
        .records()
        .flat_map(|r| {
            r.unwrap()
                .iter()
                .map(|x| x.parse::<f32>().unwrap())
                .collect::<Vec<_>>()
        })
        .collect();
    assert_eq!(got, reference_actions(&mut p, &obs[..rows * dim]));

    let missing = text.replacen(",e_x[k-14]", "", 1);
    std::fs::write(&input, missing).unwrap();
    let err = format!(
        "{:#}",
        export::act_csv(&mut p, &input, &output).unwrap_err()
    );
    assert!(err.contains("e_x[k-14]"), "{err}");
    let bad = text.replacen(&format!("\n{:?},", obs[dim - 1]), "\nabc,", 1);
    std::fs::write(&input, bad).unwrap();
    let err = format!(
        "{:#}",
        export::act_csv(&mut p, &input, &output).unwrap_err()
    );
    assert!(err.contains("row 1") && err.contains("\"abc\""), "{err}");
}

/// The exported filter (`mavtrack_policy_filter`) fed what a vehicle has (the unclipped
/// measurement, the attitude, the commanded thrust) gives the six estimates the environment
/// put in the observation, step after step over flown episodes, from the first measurement on.
#[test]
fn the_c_filter_gives_the_environments_estimates() {
    c_filter_gives_the_environments_estimates([0.0, 0.0]);
}

/// The same with a prior (`task.filter_prior`): the C code's time-varying gains.
#[test]
fn the_c_filter_with_a_prior_gives_the_environments_estimates() {
    c_filter_gives_the_environments_estimates([0.5, 10.0]);
}

fn c_filter_gives_the_environments_estimates(prior: [f64; 2]) {
    use mavtrack::env::SimParams;
    use mavtrack::export::c::FILTER_STATE;
    let mut config = Config::default();
    (config.task.observe_filter, config.task.filter_prior) = (true, prior);
    let sim = SimParams::from_config(&config);
    let mut rng = mavtrack::rng::CounterRng::new(5, 5);
    let actor = mavtrack::nn::Mlp::new(&[sim.actor_obs_dim(), 16, 8], &mut || rng.uniform());
    let policy = Policy::new(actor, &sim, [0.25, 0.25, 0.25, 1.0], Default::default());
    let c = compile_c(&policy, &format!("c-filter-{}", prior[0]));
    let at = sim.history_dim() + 3;
    let mut worst = 0.0f32;
    let mut p = policy.clone();
    for env in 0..8u32 {
        let mut one = OneEnv::reset(&sim, env);
        let mut fs = [0.0f32; FILTER_STATE];
        let mut actions = [0.0f32; 4];
        for k in 0..200 {
            let (q, thrust) = (one.state.q, one.state.thrust);
            let got = c.filter(&mut fs, k == 0, one.reading, q, thrust).unwrap();
            let want = &one.obs[at..at + 6];
            for (g, w) in got.iter().zip(want) {
                let r = (g - w).abs() / w.abs().max(1.0);
                assert!(r <= 1e-5, "env {env} step {k}: C {got:?}, kernel {want:?}");
                worst = worst.max(r);
            }
            p.act(&one.obs, &mut actions);
            let stepped = one.step(&sim, actions);
            if stepped.terms.flags & mavtrack::env::flags::TERMINATED != 0 {
                break;
            }
        }
    }
    eprintln!("worst relative difference {worst:.2e}");
}
