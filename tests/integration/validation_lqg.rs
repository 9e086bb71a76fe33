//! The validation model (rate loop), the LQG baseline, and the Monte Carlo evaluation.

use crate::common::*;
use mavtrack::config::{Config, ModelVariant, StartThrust, ThrustRateMapping};
use mavtrack::control::LqgDesign;
use mavtrack::env::kernel::step_env;
use mavtrack::env::SimParams;
use mavtrack::eval::{cell_config, report, run_cell, run_grid, Controller};

fn validation_sim() -> SimParams {
    let mut c = Config::default();
    c.dynamics.model = ModelVariant::Validation;
    SimParams::from_config(&c)
}

#[test]
fn rate_loop_step_response_matches_the_first_order_closed_form() {
    let sim = validation_sim();
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.0, 0.0);
    let mut s = hover_state(&sim);
    // 0.25 x 4 = 1 rad/s about body x; one axis, so the gyroscopic term vanishes.
    for k in 1..=4 {
        s = step_env(&sim, &s, &ep, [0.25, 0.0, 0.0, 0.0]).0;
        let t = 0.05 * k as f64;
        let want = 1.0 - (-t * 0.163 / 4.9e-3).exp();
        assert!(
            (s.w_s[0] as f64 - want).abs() < 1e-4,
            "t = {t}: w_s {} vs {want}",
            s.w_s[0]
        );
        assert_eq!(s.w_s[1], 0.0);
    }
}

#[test]
fn validation_model_hovers_and_approaches_the_training_model_for_a_stiff_rate_loop() {
    let sim = validation_sim();
    let ep = fixed_episode([0.75, 0.0, 0.0], 1.0, 0.02);
    let mut s = hover_state(&sim);
    for _ in 0..200 {
        s = step_env(&sim, &s, &ep, [0.0; 4]).0;
    }
    assert_eq!(s.p, [0.0; 3]);
    // A rate loop 100x stiffer (time constant 0.3 ms) tracks the commanded rate almost at once.
    let mut stiff = sim;
    stiff.rate_gain *= 100.0;
    stiff.validation_substeps = 200;
    let train = SimParams::from_config(&Config::default());
    let acts = wobble_actions(20, 0.5);
    let (mut a, mut b) = (hover_state(&sim), hover_state(&sim));
    for act in &acts {
        a = step_env(&stiff, &a, &ep, *act).0;
        b = step_env(&train, &b, &ep, *act).0;
    }
    assert!(max_diff(&a.q, &b.q) < 2e-3, "{:?} vs {:?}", a.q, b.q);
    assert!(max_diff(&a.p, &b.p) < 2e-3);
    // With the default loop they differ: the validation model is not the training model.
    let mut c = hover_state(&sim);
    for act in &acts {
        c = step_env(&sim, &c, &ep, *act).0;
    }
    assert!(max_diff(&c.q, &b.q) > 1e-2);
}

/// Regression: the validation model once drew whole-step delays like the authors' model,
/// so every eval cell below 50 ms ran with no delay at all.
#[test]
fn evaluation_cells_get_exactly_their_continuous_delay() {
    let c = Config::default();
    for d in [0.0, 0.01, 0.02, 0.03, 0.04, 0.05] {
        let cell = cell_config(&c, 0.8, d);
        let sim = SimParams::from_config(&cell);
        for env in 0..5 {
            let (_, ep) = mavtrack::env::kernel::reset_env(&sim, env, 0);
            assert!(
                (ep.delay as f64 - d).abs() < 1e-7,
                "cell delay {d}: drew {}",
                ep.delay
            );
            assert!((ep.alpha as f64 - 0.8).abs() < 1e-7);
        }
    }
}

/// Evaluation runs start at 9.8 N in every cell (`fixed`, the authors' start) or in hover for
/// the cell's mass (`hover`).
#[test]
fn evaluation_runs_start_at_the_fixed_or_the_hover_thrust() {
    let mut c = Config::default();
    for alpha in [0.6, 1.0, 1.4] {
        for (start, want) in [(StartThrust::Fixed, 9.8), (StartThrust::Hover, alpha * 9.8)] {
            c.eval.start_thrust = start;
            let sim = SimParams::from_config(&cell_config(&c, alpha, 0.0));
            for env in 0..20 {
                let (s, _) = mavtrack::env::kernel::reset_env(&sim, env, 0);
                assert!(
                    (s.thrust as f64 - want).abs() < 1e-5,
                    "{start:?} at alpha {alpha}: {}",
                    s.thrust
                );
            }
        }
    }
    // Hover for a cell outside the thrust range is refused, naming the field.
    c.eval.alphas = vec![1.0, 2.5];
    let e = c.validate().unwrap_err().to_string();
    assert!(
        e.contains("eval.alphas") && e.contains("2.5") && e.contains("hover"),
        "{e}"
    );
}

/// The baseline commands the thrust rate in N/s: `task.thrust_rate_mapping` (a policy's action
/// mapping) leaves its runs exactly as they were, at a mass where the mappings differ.
#[test]
fn lqg_runs_do_not_depend_on_the_policy_thrust_mapping() {
    let mut c = Config::default();
    c.eval.duration = 3.0;
    c.task.thrust_rate_mapping = ThrustRateMapping::Absolute;
    let lqg = Controller::Lqg(Box::new(
        LqgDesign::new(&c.lqg, &SimParams::from_config(&c)).unwrap(),
    ));
    let mean_cm = |c: &Config, alpha| {
        run_cell(&cell_config(c, alpha, 0.02), &lqg, 2, Some(0))
            .unwrap()
            .0
            .mean_cm
    };
    let absolute = [mean_cm(&c, 0.6), mean_cm(&c, 1.4)];
    c.task.thrust_rate_mapping = ThrustRateMapping::RelativeAboveHover;
    assert_eq!([mean_cm(&c, 0.6), mean_cm(&c, 1.4)], absolute);
    assert!(absolute[0] > 0.0);
}

fn lqg_error(family: &str, duration: f64) -> f64 {
    let mut c = Config::default();
    c.task.noise_std = 0.0;
    c.eval.model = ModelVariant::Paper;
    c.eval.duration = duration;
    c.eval.weights.sinusoid = if family == "sinusoid" { 1.0 } else { 0.0 };
    c.eval.weights.ramp = 0.0;
    c.eval.weights.fixed = if family == "fixed" { 1.0 } else { 0.0 };
    // Slow sinusoids: the largest amplitudes and periods.
    c.eval.amplitude_xy = [20.0, 30.0];
    c.eval.amplitude_z = [20.0, 30.0];
    c.eval.period_factor = [10.0, 15.0];
    let cell = cell_config(&c, 1.0, 0.0);
    let sim = SimParams::from_config(&cell);
    let (r, _) = run_cell(
        &cell,
        &Controller::Lqg(Box::new(LqgDesign::new(&c.lqg, &sim).unwrap())),
        8,
        None,
    )
    .unwrap();
    assert_eq!(r.collisions + r.lost + r.diverged, 0);
    r.mean_cm
}

#[test]
fn lqg_tracks_fixed_and_slow_sinusoidal_targets_on_the_nominal_model() {
    let fixed = lqg_error("fixed", 20.0);
    let sinus = lqg_error("sinusoid", 40.0);
    eprintln!("LQG nominal, no noise: fixed {fixed:.2} cm, slow sinusoid {sinus:.2} cm");
    // The mean includes the initial transient from the 10 cm spawn noise; a filter that
    // mispredicts the own acceleration or starts slowly exceeds 1 cm here.
    assert!(fixed < 1.0, "fixed target: {fixed} cm");
    assert!(sinus < 1.0, "slow sinusoid: {sinus} cm");
}

fn tiny_grid() -> Config {
    let mut c = Config::default();
    c.eval.alphas = vec![0.6, 1.0];
    c.eval.delays = vec![0.0, 0.05];
    c.eval.runs = 3;
    c.eval.duration = 4.0;
    c
}

#[test]
fn tiny_grid_is_deterministic_and_the_table_marks_the_smaller_mean() {
    let c = tiny_grid();
    let sim = SimParams::from_config(&c);
    let lqg = Controller::Lqg(Box::new(LqgDesign::new(&c.lqg, &sim).unwrap()));
    // A second "method": the LQG with a sluggish design, so the table has two rows per delay.
    let mut slow = c.lqg.clone();
    slow.r_jerk = 10.0;
    let a = run_grid(&c, std::slice::from_ref(&lqg), false).unwrap();
    let b = run_grid(&c, std::slice::from_ref(&lqg), false).unwrap();
    assert_eq!(a, b, "same seed, same numbers");
    assert_eq!(a.len(), 4);
    let mut rs = a.clone();
    let mut other = run_grid(
        &c,
        &[Controller::Lqg(Box::new(
            LqgDesign::new(&slow, &sim).unwrap(),
        ))],
        false,
    )
    .unwrap();
    other.iter_mut().for_each(|r| r.method = "slow".into());
    rs.extend(other.clone());
    let table = report::markdown(&rs, &c.eval.alphas, &c.eval.delays, &["LQ", "slow"]);
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 2 + 2 * 2, "header, rule, delays x methods");
    assert_eq!(lines[0].matches("mu").count(), 2);
    for (k, line) in lines[2..].iter().enumerate() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        let (d, m) = (c.eval.delays[k / 2], if k % 2 == 0 { "LQ" } else { "slow" });
        for (j, &alpha) in c.eval.alphas.iter().enumerate() {
            let mu = cells[3 + 2 * j];
            let mine = rs
                .iter()
                .find(|r| r.method == m && r.alpha == alpha && r.delay == d)
                .unwrap()
                .mean_cm;
            let theirs = rs
                .iter()
                .find(|r| r.method != m && r.alpha == alpha && r.delay == d)
                .unwrap()
                .mean_cm;
            assert_eq!(
                mu.starts_with("**"),
                mine <= theirs,
                "row {k}, alpha {alpha}: {mu} vs other {theirs}"
            );
            assert!((mu.trim_matches('*').parse::<f64>().unwrap() - mine).abs() < 0.051);
        }
    }
    // Every controller sees the same trajectories: the cells' run 0 starts identically.
    let cell = cell_config(&c, 1.0, 0.0);
    let (_, t1) = run_cell(&cell, &lqg, 1, Some(0)).unwrap();
    let (_, t2) = run_cell(
        &cell,
        &Controller::Lqg(Box::new(LqgDesign::new(&slow, &sim).unwrap())),
        1,
        Some(0),
    )
    .unwrap();
    assert_eq!(t1.unwrap().target, t2.unwrap().target);
    // The median of per-run means: one run's own mean; for three runs, the middle one.
    let (one, _) = run_cell(&cell, &lqg, 1, None).unwrap();
    assert!((one.median_run_cm - one.mean_cm).abs() < 1e-9);
    let means: Vec<f64> = (0..3)
        .map(|r| {
            run_cell(&cell, &lqg, 3, Some(r))
                .unwrap()
                .1
                .unwrap()
                .err
                .iter()
                .map(|&e| e as f64)
                .sum::<f64>()
                / 80.0
                * 100.0
        })
        .collect();
    let (three, _) = run_cell(&cell, &lqg, 3, None).unwrap();
    let mut sorted = means.clone();
    sorted.sort_by(f64::total_cmp);
    assert!(
        (three.median_run_cm - sorted[1]).abs() < 1e-3,
        "{} vs {means:?}",
        three.median_run_cm
    );
}

#[test]
fn eval_and_plot_commands_write_tables_and_valid_pngs() {
    let out = std::env::temp_dir().join(format!("mavtrack-eval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let bin = env!("CARGO_BIN_EXE_mavtrack");
    let dir = env!("CARGO_MANIFEST_DIR");
    let st = std::process::Command::new(bin)
        .current_dir(dir)
        .args([
            "eval",
            "--baseline",
            "lqg",
            "--runs",
            "2",
            "--duration",
            "2",
            "--alphas",
            "0.8,1.2",
            "--delays",
            "0,0.02",
            "--quiet",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(table.contains("| 20 ms | LQ |") && table.contains("mean and standard deviation"));
    assert!(
        table.contains("2 runs x 2 s, seed 2023; validation model")
            && table.contains("sinusoid and ramp targets, start thrust 9.8 N"),
        "{table}"
    );
    // The training distribution under another seed: a validation set that is not the test grid.
    let st = std::process::Command::new(bin)
        .current_dir(dir)
        .args([
            "eval",
            "--baseline",
            "lqg",
            "--runs",
            "2",
            "--duration",
            "2",
            "--alphas",
            "1.0",
            "--delays",
            "0",
            "--quiet",
        ])
        .args(["--training-distribution", "--seed", "7", "--out"])
        .arg(out.join("train_dist"))
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let t = std::fs::read_to_string(out.join("train_dist/table.md")).unwrap();
    assert!(
        t.contains("seed 7; paper model")
            && t.contains("sinusoid targets (a stop with probability 1)"),
        "{t}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(json.as_array().unwrap().len(), 4);
    let st = std::process::Command::new(bin)
        .current_dir(dir)
        .args([
            "plot",
            "episode",
            "--baseline",
            "lqg",
            "--alpha",
            "1.0",
            "--delay",
            "0.0",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    // The episode's trace as CSV: header, one row per step of the 40 s run, e consistent with |e|.
    let trace = std::fs::read_to_string(out.join("tracking_LQ_a1.0_d0ms.csv")).unwrap();
    let rows: Vec<Vec<f64>> = trace
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert!(
        trace.starts_with("t,p_x,p_y,p_z,target_x,target_y,target_z,e_x,e_y,e_z,e_norm,dist,u_wx")
    );
    assert_eq!(rows.len(), 800);
    for r in &rows {
        assert!(((r[7] * r[7] + r[8] * r[8] + r[9] * r[9]).sqrt() - r[10]).abs() < 1e-5);
        assert!(r[12..16].iter().all(|u| u.abs() <= 1.0));
    }
    for f in [
        "heatmap_LQ.png",
        "trajectory_a1.0_d0ms.png",
        "tracking_LQ_a1.0_d0ms.png",
    ] {
        let bytes = std::fs::read(out.join(f)).unwrap();
        assert!(
            bytes.len() > 1000 && bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
            "{f} is not a PNG"
        );
        assert!(out.join(f.replace(".png", ".svg")).exists());
    }
    let err = std::process::Command::new(bin)
        .current_dir(dir)
        .args(["eval", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        !err.status.success() && String::from_utf8_lossy(&err.stderr).contains("--baseline lqg")
    );
}
