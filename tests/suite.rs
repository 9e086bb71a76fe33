//! The stress suite: its blocks are the cells outside the training box that the robustness
//! targets name, the fast block's targets are faster than any trained one, and a run writes
//! every block's tables and the summary.

use mavtrack::config::Config;
use mavtrack::control::LqgDesign;
use mavtrack::env::SimParams;
use mavtrack::eval::suite::{block_config, run_suite, stress_blocks, FAST_PERIOD_FACTOR};
use mavtrack::eval::Controller;

#[test]
fn the_stress_blocks_are_the_cells_outside_the_training_box() {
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
    let (lo, hi) = (c.domain.alpha, c.domain.delay);
    for &(a, d, fast) in &cells {
        // Each cell is outside the training box in mass, delay or target speed.
        assert!(
            fast || a < lo[0] || a > lo[1] || d > hi[1],
            "({a}, {d}) is inside the training box"
        );
    }
    let fast = block_config(&c, blocks.iter().find(|b| b.fast_targets).unwrap());
    let peak = |k: f64| std::f64::consts::TAU / k; // per-axis peak speed of a sinusoid, m/s
    assert!(
        (peak(fast.target.period_factor[0]) - 3.0).abs() < 1e-9
            && fast.target.period_factor == FAST_PERIOD_FACTOR
    );
    assert!(
        peak(fast.target.period_factor[0]) > peak(c.target.period_factor[0]) * 2.0,
        "faster than any trained target"
    );
    assert!(fast.target.ramp_speed[1] == 3.0 && fast.validate().is_ok());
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
    let summary = run_suite(&c, &[lqg], &out, false).unwrap();
    let rows: Vec<&str> = summary.lines().skip(2).collect();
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
