//! The suites: the stress blocks are the cells outside Table I's box (the paper's training
//! range and the test grid's) that the robustness targets name, the fast block's targets are
//! faster than the test grid's, the far-start blocks start the target metres from the set
//! point, and a run writes every block's tables and the summary.

use mavtrack::config::Config;
use mavtrack::control::LqgDesign;
use mavtrack::env::kernel::reset_env;
use mavtrack::env::SimParams;
use mavtrack::eval::suite::{
    block_config, diverging_runs, far_start_blocks, run_suite, stress_blocks, FAST_PERIOD_FACTOR,
};
use mavtrack::eval::{cell_config, run_cell_acting, Controller};
use mavtrack::nn::Mlp;
use mavtrack::sac::policy::Policy;

#[test]
fn the_stress_blocks_are_the_cells_outside_table_one() {
    let blocks = stress_blocks();
    let cells: Vec<(f64, f64, bool)> = blocks
        .iter()
        .flat_map(|b| {
            b.alphas
                .iter()
                .flat_map(move |&a| b.delays.iter().map(move |&d| (a, d, b.fast_targets)))
        })
        .collect();
    assert_eq!(cells.len(), 4 * 4 + 3 * 3 + 3 * 2);
    let c = Config::default();
    let paper =
        Config::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper.toml"))
            .unwrap();
    let (lo, hi) = (paper.domain.alpha, paper.domain.delay);
    for &(a, d, fast) in &cells {
        // Each cell is outside Table I's box in mass, delay or target speed.
        assert!(
            fast || a < lo[0] || a > lo[1] || d > hi[1],
            "({a}, {d}) is inside Table I's box"
        );
    }
    let fast = block_config(&c, blocks.iter().find(|b| b.fast_targets).unwrap());
    let peak = |k: f64| std::f64::consts::TAU / k; // per-axis peak speed of a sinusoid, m/s
    assert!(
        (peak(fast.eval.period_factor[0]) - 3.0).abs() < 1e-9
            && fast.eval.period_factor == FAST_PERIOD_FACTOR
    );
    assert!(
        peak(fast.eval.period_factor[0]) > peak(paper.target.period_factor[0]) * 2.0,
        "faster than any target of Table I and of the test grid"
    );
    assert_eq!(c.eval.period_factor, paper.target.period_factor);
    assert!(fast.eval.ramp_speed[1] == 3.0 && fast.validate().is_ok());
    // The fast block's runs fly its targets: the cell config carries them to the episodes.
    let cell = mavtrack::eval::cell_config(&fast, 1.0, 0.0);
    assert_eq!(cell.target.period_factor, FAST_PERIOD_FACTOR);
}

#[test]
fn the_far_start_blocks_move_only_the_targets_spawn() {
    let c = Config::default();
    let blocks = far_start_blocks();
    assert_eq!(blocks.len(), 3);
    let mut last_mean = 0.0;
    for b in &blocks {
        let std = b.spawn_std.unwrap();
        let bc = block_config(&c, b);
        assert!(bc.validate().is_ok());
        // The block's config is the test grid's but for its cells and the spawn noise.
        let mut back = bc.clone();
        back.eval.spawn_std = c.eval.spawn_std;
        back.eval.alphas.clone_from(&c.eval.alphas);
        back.eval.delays.clone_from(&c.eval.delays);
        assert_eq!(back, c, "{}", b.name);
        // Its episodes start the target about 1.6 sigma_s from the set point (the mean of a
        // 3-D normal's norm), far beyond the test grid's 0.1 m.
        let cell = cell_config(&bc, 1.0, 0.0);
        assert_eq!(cell.task.spawn_std, std);
        let sim = SimParams::from_config(&cell);
        let n = 400;
        let mean = (0..n)
            .map(|run| {
                let (state, ep) = reset_env(&sim, run, 0);
                let rel: Vec<f32> = (0..3).map(|i| ep.target_p0[i] - state.p[i]).collect();
                let set = [c.task.set_point[0] as f32, 0.0, 0.0];
                let d: f32 = (0..3).map(|i| (rel[i] - set[i]).powi(2)).sum();
                f64::from(d.sqrt())
            })
            .sum::<f64>()
            / f64::from(n);
        assert!(
            (mean / std - 1.6).abs() < 0.25 && mean > last_mean,
            "{}: mean start offset {mean:.3} m",
            b.name
        );
        last_mean = mean;
    }
    assert!(last_mean > 20.0 * c.eval.spawn_std);
}

#[test]
fn a_suite_run_writes_every_block_and_a_summary() {
    let mut c = Config::default();
    c.eval.runs = 2;
    c.eval.duration = 4.0;
    let lqg = Controller::Lqg(Box::new(
        LqgDesign::new(&c.lqg, &SimParams::from_config(&c)).unwrap(),
    ));
    let out = std::env::temp_dir().join(format!("mavtrack-suite-{}", std::process::id()));
    let summary = run_suite(&c, &stress_blocks(), &[lqg], &out, false).unwrap();
    let rows: Vec<&str> = summary
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .collect();
    assert_eq!(rows.len(), 3, "{summary}");
    for (row, b) in rows.iter().zip(stress_blocks()) {
        assert!(
            row.starts_with(&format!(
                "| {} | {} |",
                b.name,
                b.alphas.len() * b.delays.len()
            )),
            "{row}"
        );
        assert!(
            row.contains("| 0 / "),
            "the baseline never diverges in the suite (0 of 620 runs at 20 x 40 s): {row}"
        );
        assert!(out.join(b.name).join("table.md").exists());
    }
    assert_eq!(
        std::fs::read_to_string(out.join("summary.md")).unwrap(),
        summary
    );
}

#[test]
fn the_report_names_each_diverging_run() {
    // Runs 1 and 3 command the full thrust rate up (the vehicle climbs past 1 km within 15 s),
    // the others a zero action (it holds its start thrust, hovering at alpha 1).
    let c = Config::default();
    let sim = SimParams::from_config(&c);
    let actor = Mlp::new(&[sim.actor_obs_dim(), 8, 8], &mut || 0.5);
    let policy = Policy::new(actor, &sim, [0.25, 0.25, 0.25, 1.0], Default::default());
    let mut cell = cell_config(&c, 1.0, 0.0);
    cell.eval.duration = 20.0;
    let mut climb = |_: &[f32], a: &mut [f32]| {
        for (r, row) in a.chunks_exact_mut(4).enumerate() {
            row.copy_from_slice(&[0.0, 0.0, 0.0, if r % 2 == 1 { 1.0 } else { 0.0 }]);
        }
    };
    let r = run_cell_acting(&cell, &policy, 4, &mut climb).unwrap();
    assert_eq!((r.diverged, r.diverged_runs.clone()), (2, vec![1, 3]));
    // Beyond the lost distance every step earns the lost-target reward, -10.
    assert!(r.mean_reward < 0.0, "{}", r.mean_reward);
    let mut w = csv::Writer::from_writer(vec![]);
    w.serialize(&r).unwrap();
    let csv = String::from_utf8(w.into_inner().unwrap()).unwrap();
    assert!(
        csv.lines().next().unwrap().ends_with(",diverged_runs"),
        "{csv}"
    );
    assert!(csv.lines().nth(1).unwrap().ends_with(",1 3"), "{csv}");
    assert_eq!(
        diverging_runs(Some("mass"), std::slice::from_ref(&r)),
        "- mass, RL at alpha 1, 0 ms: runs 1, 3 (`mavtrack plot episode --block mass --alpha 1 --delay 0 --run 1`)\n"
    );
    assert!(diverging_runs(None, &[r])
        .starts_with("- RL at alpha 1, 0 ms: runs 1, 3 (`mavtrack plot episode --alpha 1"));
}

/// Our LQG designed for the default config.
fn default_lqg() -> Controller {
    let c = Config::default();
    Controller::Lqg(Box::new(
        LqgDesign::new(&c.lqg, &SimParams::from_config(&c)).unwrap(),
    ))
}

/// `lqg` on 4 runs of 10 s (episodes of 10 s) of the default config's cell (alpha, delay).
fn cell_10s(lqg: &Controller, alpha: f64, delay: f64) -> mavtrack::eval::CellResult {
    let mut cell = cell_config(&Config::default(), alpha, delay);
    cell.eval.duration = 10.0;
    cell.task.episode_duration = 10.0;
    mavtrack::eval::run_cell(&cell, lqg, 4, None).unwrap().0
}

#[test]
fn the_per_axis_errors_split_the_cells_mean_square() {
    let r = cell_10s(&default_lqg(), 1.4, 0.05);
    assert_eq!(r.diverged, 0);
    // Over the same steps, x^2 + y^2 + z^2 of the per-axis RMS is the mean of |e|^2, mean^2 + std^2.
    let axes = r.rms_x_cm.powi(2) + r.rms_y_cm.powi(2) + r.rms_z_cm.powi(2);
    let total = r.mean_cm.powi(2) + r.std_cm.powi(2);
    assert!((axes - total).abs() < 1e-6 * total, "{axes} vs {total}");
    // A heavy vehicle from the fixed 9.8 N start sinks first: the vertical axis carries the most.
    assert!(
        r.rms_z_cm > r.rms_x_cm && r.rms_z_cm > r.rms_y_cm,
        "x {} y {} z {}",
        r.rms_x_cm,
        r.rms_y_cm,
        r.rms_z_cm
    );
    // The columns reach the CSV, between the standard deviation and the run count.
    let mut w = csv::Writer::from_writer(vec![]);
    w.serialize(&r).unwrap();
    let csv = String::from_utf8(w.into_inner().unwrap()).unwrap();
    assert!(
        csv.lines()
            .next()
            .unwrap()
            .contains(",std_cm,rms_x_cm,rms_y_cm,rms_z_cm,runs,"),
        "{csv}"
    );
}

#[test]
fn the_approach_bins_average_to_the_cell_mean_and_show_the_lqg_settle() {
    let lqg = default_lqg();
    let r = cell_10s(&lqg, 1.0, 0.0);
    assert_eq!(r.diverged, 0);
    let bins = &r.mean_cm_by_second;
    assert_eq!(bins.len(), 10, "one bin per second of 10 s");
    // No run diverged, so every bin counts the same steps: their mean is the cell's.
    let avg = bins.iter().sum::<f64>() / bins.len() as f64;
    assert!(
        (avg - r.mean_cm).abs() < 1e-9 * r.mean_cm,
        "{avg} vs {}",
        r.mean_cm
    );
    // The runs start 0.1 m (spawn noise) off the set point with the target moving: the first
    // second's error is several times the settled one's.
    assert!(bins[0] > 3.0 * bins[9], "{bins:?}");
    // Tracking within centimetres, no collision: eq. 11 near its maximum of 1 per step.
    assert!(
        r.mean_reward > 0.9 && r.mean_reward < 1.0,
        "{}",
        r.mean_reward
    );

    // The report writes every cell's bins and draws the approach of the nominal cell and the
    // light, delayed corner.
    let mut g = Config::default();
    (g.eval.alphas, g.eval.delays) = (vec![0.6, 1.0], vec![0.0, 0.05]);
    (g.eval.runs, g.eval.duration) = (2, 3.0);
    let dir = std::env::temp_dir().join(format!("mavtrack-approach-{}", std::process::id()));
    let (results, _) = mavtrack::eval::report::grid_and_report(&g, &[lqg], &dir, false).unwrap();
    let csv = std::fs::read_to_string(dir.join("approach.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + results.len() * 3, "{csv}");
    assert!(csv.starts_with("method,alpha,delay,t_start_s,t_end_s,mean_cm\n"));
    assert!(dir.join("approach.png").exists() && dir.join("approach.svg").exists());
    assert_eq!(
        mavtrack::eval::report::approach_cells(&g.eval.alphas, &g.eval.delays),
        vec![(1.0, 0.0), (0.6, 0.05)]
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
